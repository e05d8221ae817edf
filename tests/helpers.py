"""Shared test fixtures that are plain functions (imported as ``from helpers import ...``)."""

from pathlib import Path

import numpy as np

from broil.envs import random_mdp


def random_instance(S, A, k, m, seed, gamma=0.9, concentration=0.7, state_features=False):
    """A random MDP with dense transitions and normal features, and a random posterior
    (``broil.envs.random_mdp``; the LP and column-generation tests use concentration 0.7)."""
    return random_mdp(S, A, k, m, seed, gamma, concentration, state_features)


def random_policy(mdp, seed=0):
    """A random stochastic (S, A) policy."""
    return np.random.default_rng(seed).dirichlet(np.ones(mdp.n_actions), size=mdp.n_states)


def _proc_stat(pid) -> list[str] | None:
    """The fields of /proc/PID/stat after the command's name, or None if it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None


def process_running(pid: int) -> bool:
    """Alive and not a zombie (an orphan's new parent may be slow to reap it)."""
    fields = _proc_stat(pid)
    return fields is not None and fields[0] != "Z"


def group_processes(group: int) -> list[int]:
    """The running (not zombie) processes of process group ``group`` (Linux, /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            fields = _proc_stat(entry.name)
            if fields is not None and fields[0] != "Z" and int(fields[2]) == group:
                out.append(int(entry.name))
    return out


def collect_one(envs, actor, critic, config, epoch: int, k: int) -> dict:
    """``pg.trainer.collect`` of one agent (``actor``, ``critic`` or None) with the agent
    axis taken out: arrays (T, E, ...) and ``episodes`` the agent's dict."""
    import torch

    from pg.agents import StackedAgents
    from pg.trainer import collect

    agents = StackedAgents([actor], None if critic is None else [critic])
    generator = torch.Generator().set_state(torch.get_rng_state())
    batch = collect(envs, agents, [generator], [config], epoch, k)
    episodes = batch.pop("episodes")[0]
    return {name: value[:, 0] for name, value in batch.items()} | {"episodes": episodes}
