"""Many BROIL agents in one process: K independent ``pg.train`` runs trained as one batch.

BROIL is used as a grid over alpha x lam x seed. The agents of such a grid share the
environment, the networks' shapes and every hyper-parameter but (alpha, lam, seed), so
``train_batch`` runs K of them together (issue 15):

  * the K x E environments are one gymnasium vector environment (agent i owns copies
    i E .. i E + E - 1, seeded as ``pg.policy_gradient.collect`` seeds them);
  * the K actors and K critics are stacked: layer l of all agents is one (K, in, out)
    weight tensor and one (K, 1, out) bias, and a forward pass is one ``torch.baddbmm``
    per layer for all agents (``StackedMLP``);
  * each epoch's update runs for all agents at once, with the agents' losses summed (the
    parameters are disjoint, so each agent's gradient is its own loss's) and a stacked
    Adam (``StackedAdam``) that steps only the agents still updating: an agent whose PPO
    KL early stopping fired keeps its weights, moments and step count for the rest of
    the epoch, exactly as ``pg.train`` stops its loop.

Agents stay independent: agent i's networks are built right after
``torch.manual_seed(seed_i)`` (the same initial weights as ``pg.train``), its actions are
drawn from its own ``torch.Generator``, started from the global state that ``pg.train``
would be sampling from at that point (so with K = 1 it draws the same actions), its
environments from its own seeds, and nothing of one agent (its losses, its episodes, when
it stops) reaches another's numbers: each slice of a stacked tensor is computed from that
agent's slice only, and every call has the same shape whatever the other agents do.

Checkpoints are ``pg.train``'s, one per agent (``train_batch(..., resume=True)``).
Not yet (issue 15): ``env_fn`` / ``vector_env_fn``, epoch callbacks, ``average_last``.
"""

from __future__ import annotations

import dataclasses
import time
from contextlib import ExitStack
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical, Normal

from broil._validation import check_env_id
from broil.envs.wrappers import PosteriorSpec, get_posterior
from broil.io import exclusive_directory, reading
from pg import runs
from pg.core import (
    CategoricalActor,
    SuccessorCritic,
    broil_step_weights,
    distribution_entropy,
    feature_advantages,
    scale_advantages,
)
from pg.policy_gradient import (
    CHECKPOINT,
    CHECKPOINT_FIX,
    Config,
    TrainResult,
    _tensorboard,
    checkpoint_due,
    entropy_coefficient,
    epoch_row,
    make_actor,
    make_vector_env,
    read_checkpoint,
    save_checkpoint,
    save_policy,
    step_features,
)
from pg.threads import DEFAULT_THREADS, check_threads, torch_threads

#: the Config fields in which the agents of one batch may differ
AGENT_FIELDS = ("alpha", "lam", "seed")


def check_batch(configs) -> list[Config]:
    """``configs`` as a list of Configs that may differ only in ``AGENT_FIELDS``;
    ``ValueError`` naming the first field that differs."""
    if isinstance(configs, Config) or not hasattr(configs, "__iter__"):
        raise ValueError(f"configs must be a list of pg.Config, got {type(configs).__name__}")
    configs = list(configs)
    if not configs:
        raise ValueError("configs must hold at least one pg.Config, got none")
    for i, config in enumerate(configs):
        if not isinstance(config, Config):
            raise ValueError(f"configs[{i}] must be a pg.Config, got {type(config).__name__}")
    first = dataclasses.asdict(configs[0])
    for i, config in enumerate(configs[1:], start=1):
        for name, value in dataclasses.asdict(config).items():
            if name not in AGENT_FIELDS and value != first[name]:
                raise ValueError(
                    f"configs[{i}].{name} is {value!r} but configs[0].{name} is "
                    f"{first[name]!r}: the agents of one batch may differ only in "
                    f"{', '.join(AGENT_FIELDS)}")
    return configs


def check_run_dirs(run_dirs, n_agents: int) -> list[Path | None]:
    """One run directory per agent (or None for none at all), all different.

    ``ValueError`` when ``run_dirs`` is a single path or not a sequence, when it does not
    hold ``n_agents`` entries, or when two of the directories given are the same."""
    if run_dirs is None:
        return [None] * n_agents
    if isinstance(run_dirs, (str, Path)) or not hasattr(run_dirs, "__iter__"):
        raise ValueError(f"run_dirs must be a list of {n_agents} directories (one per "
                         f"agent) or None, got {run_dirs!r}")
    run_dirs = [None if d is None else Path(d) for d in run_dirs]
    if len(run_dirs) != n_agents:
        raise ValueError(f"run_dirs must hold one directory per agent ({n_agents}), got "
                         f"{len(run_dirs)}")
    given = [d.resolve() for d in run_dirs if d is not None]
    if len(set(given)) != len(given):
        raise ValueError(f"run_dirs must all be different, got {[str(d) for d in run_dirs]}")
    return run_dirs


# ----------------------------------------------------------------- stacked networks
class StackedMLP:
    """K copies of one ``pg.core.mlp`` (tanh hidden layers, linear output) as stacked
    leaf tensors: layer l's weights (K, in, out) and biases (K, 1, out).

    ``self(x)`` maps x (K, N, in) to (K, N, out): one ``torch.baddbmm`` per layer, slice i
    computed from agent i's weights and rows only. (``torch.func.stack_module_state`` +
    ``vmap(functional_call)`` computes the same and is slower on CPU: benchmarks/
    batched_speed.py.)

    ``nets`` are the K agents' networks (copied, not shared); ``ValueError`` when one is
    not such an mlp: its activations are not tanh after every hidden layer and the
    identity after the last.
    """

    def __init__(self, nets: list[nn.Sequential]):
        layers = [[m for m in net if isinstance(m, nn.Linear)] for net in nets]
        for net in nets:
            activations = [type(m) for m in net if not isinstance(m, nn.Linear)]
            if activations != [nn.Tanh] * (len(activations) - 1) + [nn.Identity]:
                raise ValueError(f"StackedMLP stacks pg.core.mlp networks (tanh, linear "
                                 f"output), got {net}")
        # stored transposed, (in, out), so a layer is x @ W + b without a transpose
        self.weights = [torch.stack([agent[i].weight.detach().T for agent in layers])
                        .requires_grad_() for i in range(len(layers[0]))]
        self.biases = [torch.stack([agent[i].bias.detach()[None] for agent in layers])
                       .requires_grad_() for i in range(len(layers[0]))]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.tanh(x)
        return x

    def parameters(self) -> list[torch.Tensor]:
        """The stacked leaf tensors: every layer's weights (K, in, out), then every layer's
        biases (K, 1, out) (the order ``slots`` indexes)."""
        return [*self.weights, *self.biases]

    def slots(self, net: nn.Sequential, offset: int = 0) -> dict[int, tuple[int, str]]:
        """Where each parameter of one agent's ``net`` lives: ``id(param)`` -> (index in
        ``parameters()`` + ``offset``, "weight" | "bias"), to move optimiser state
        between an agent's module and the stacks."""
        linears = [m for m in net if isinstance(m, nn.Linear)]
        n = len(linears)
        out = {}
        for layer, lin in enumerate(linears):
            out[id(lin.weight)] = (offset + layer, "weight")
            out[id(lin.bias)] = (offset + n + layer, "bias")
        return out

    def write_to(self, nets: list[nn.Sequential]) -> None:
        """Copy agent i's weights into ``nets[i]``."""
        for agent, net in enumerate(nets):
            linears = [m for m in net if isinstance(m, nn.Linear)]
            with torch.no_grad():
                for lin, w, b in zip(linears, self.weights, self.biases, strict=True):
                    lin.weight.copy_(w[agent].T)
                    lin.bias.copy_(b[agent, 0])


class StackedAgents:
    """The K actors (``CategoricalActor`` or ``GaussianActor``) and critics
    (``SuccessorCritic``, or None for rtg) of a batch, stacked. Observations are
    (K, N, obs_dim): row n of slice i is agent i's. The per-agent modules keep their
    ``ObservationNormalizer`` (updated by ``refresh_normalizers``); the stacked copy of
    its statistics is ``mean``, ``var`` (K, obs_dim)."""

    def __init__(self, actors: list[nn.Module], critics: list[nn.Module] | None):
        self.actors, self.critics = actors, critics
        self.discrete = isinstance(actors[0], CategoricalActor)
        self.pi = StackedMLP([a.logits if self.discrete else a.mu for a in actors])
        self.log_std = None if self.discrete else torch.stack(
            [a.log_std.detach() for a in actors]).requires_grad_()  # (K, act_dim)
        self.vf = None if critics is None else StackedMLP([c.net for c in critics])
        self.normalize = not isinstance(actors[0].obs_norm, nn.Identity)
        self._stack_normalizers()

    def _stack_normalizers(self) -> None:
        if self.normalize:
            self.mean = torch.stack([a.obs_norm.mean for a in self.actors])
            self.var = torch.stack([a.obs_norm.var for a in self.actors])
            self.clip = self.actors[0].obs_norm.clip

    def pi_parameters(self) -> list[torch.Tensor]:
        """The stacked policy parameters: ``pi.parameters()``, then for Gaussian actors
        ``log_std`` (K, act_dim)."""
        return self.pi.parameters() + ([] if self.log_std is None else [self.log_std])

    def observations(self, obs: torch.Tensor) -> torch.Tensor:
        """``ObservationNormalizer.forward`` of each agent on its slice of ``obs``
        (K, N, obs_dim), the same shape back (identity when the observations are not
        normalised)."""
        if not self.normalize:
            return obs
        mean, var = self.mean.to(obs.dtype)[:, None], self.var.to(obs.dtype)[:, None]
        return torch.clamp((obs - mean) / torch.sqrt(var + 1e-8), -self.clip, self.clip)

    def distribution(self, obs: torch.Tensor):
        """The action distribution of every row, batch shape (K, N)."""
        out = self.pi(self.observations(obs))
        if self.discrete:
            return Categorical(logits=out, validate_args=False)
        return Normal(out, torch.exp(self.log_std)[:, None, :], validate_args=False)

    def log_prob(self, dist, act: torch.Tensor) -> torch.Tensor:
        """(K, N), as the actors' ``log_prob``."""
        logp = dist.log_prob(act)
        return logp if self.discrete else logp.sum(-1)

    def entropy(self, dist) -> torch.Tensor:
        """(K,): each agent's mean entropy over its rows."""
        per_row = distribution_entropy(dist)
        return (per_row if self.discrete else per_row.sum(-1)).mean(-1)

    def values(self, obs: torch.Tensor) -> torch.Tensor:
        """psi(s) of every row, (K, N, k)."""
        return self.vf(self.observations(obs))

    def sample(self, dist, generators: list[torch.Generator]) -> torch.Tensor:
        """One action per row, agent i's drawn from ``generators[i]`` exactly as
        ``dist.sample()`` draws them (the same calls, so the same random numbers are used):
        (K, N) for discrete actions, (K, N, act_dim) for continuous ones."""
        if self.discrete:
            probs = dist.probs  # (K, N, n): Categorical.sample's multinomial, per agent
            return torch.stack([torch.multinomial(p, 1, True, generator=g).T.reshape(-1)
                                for p, g in zip(probs, generators, strict=True)])
        loc, scale = dist.loc, dist.scale.expand_as(dist.loc)  # Normal.sample, per agent
        return torch.stack([torch.normal(m, s, generator=g)
                            for m, s, g in zip(loc, scale, generators, strict=True)])

    def refresh_normalizers(self, batch: dict) -> None:
        """``pg.policy_gradient.refresh_normalizer`` for every agent: fold its slice of the
        batch's observations (T, K, E, obs_dim) into its statistics, then recompute the
        batch's log-probabilities under them so PPO's ratio starts at 1."""
        for i, actor in enumerate(self.actors):
            actor.obs_norm.update(batch["obs"][:, i])
        self._stack_normalizers()
        obs, act = agent_major(batch["obs"]), agent_major(batch["act"])
        with torch.no_grad():
            logp = self.log_prob(self.distribution(torch.as_tensor(obs, dtype=torch.float32)),
                                 torch.as_tensor(act))
        T, K, E = batch["done"].shape
        batch["logp"] = logp.numpy().reshape(K, T, E).transpose(1, 0, 2)

    def pi_layout(self, i: int) -> list[tuple[int, str]]:
        """(index in ``pi_parameters()``, kind) of each of ``actors[i].parameters()``."""
        actor = self.actors[i]
        slots = self.pi.slots(actor.logits if self.discrete else actor.mu)
        if self.log_std is not None:
            slots[id(actor.log_std)] = (len(self.pi.parameters()), "vector")
        return [slots[id(p)] for p in actor.parameters()]

    def vf_layout(self, i: int) -> list[tuple[int, str]]:
        """(index in ``vf.parameters()``, kind) of each of ``critics[i].parameters()``."""
        slots = self.vf.slots(self.critics[i].net)
        return [slots[id(p)] for p in self.critics[i].parameters()]

    def write_back(self) -> None:
        """Copy the stacked weights into the per-agent modules (the normalisers are
        theirs already)."""
        self.pi.write_to([a.logits if self.discrete else a.mu for a in self.actors])
        if self.log_std is not None:
            with torch.no_grad():
                for actor, log_std in zip(self.actors, self.log_std, strict=True):
                    actor.log_std.copy_(log_std)
        if self.vf is not None:
            self.vf.write_to([c.net for c in self.critics])


class StackedAdam:
    """``torch.optim.Adam`` (betas (0.9, 0.999), eps 1e-8, no weight decay) over
    parameters whose first axis is the agent, one step count per agent.

    ``step(active)`` updates only the agents where ``active`` (K,) is True: the others
    keep their weights, moments and step count, as if their optimiser had not been
    called. The arithmetic is torch's single-tensor Adam, operation for operation.
    """

    def __init__(self, params: list[torch.Tensor], lr: float, betas=(0.9, 0.999),
                 eps: float = 1e-8):
        self.params, self.lr, self.betas, self.eps = params, lr, betas, eps
        self.exp_avg = [torch.zeros_like(p) for p in params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in params]
        self.steps = np.zeros(len(params[0]), dtype=int)  # (K,)

    def zero_grad(self) -> None:
        """Drop every parameter's gradient (``grad = None``), as ``torch.optim.Adam``."""
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, active: np.ndarray) -> None:
        """One Adam step, from the parameters' ``grad``, of the agents where ``active``
        (K,) bool is True; the others keep their weights, moments and step count."""
        beta1, beta2 = self.betas
        self.steps += active
        steps = np.maximum(self.steps, 1)  # an agent that never stepped is masked anyway
        # torch computes these per step in Python floats; the tensor ops then use them
        # as float32 scalars, as here
        step_size = torch.tensor(self.lr / (1 - beta1 ** steps), dtype=torch.float32)
        bias2_sqrt = torch.tensor((1 - beta2 ** steps) ** 0.5, dtype=torch.float32)
        mask = torch.as_tensor(active)
        for p, m, v in zip(self.params, self.exp_avg, self.exp_avg_sq, strict=True):
            shape = (-1,) + (1,) * (p.dim() - 1)  # broadcast (K,) over an agent's slice
            keep = mask.view(shape)
            m.copy_(torch.where(keep, m.lerp(p.grad, 1 - beta1), m))
            v.copy_(torch.where(keep, (v * beta2).addcmul_(p.grad, p.grad, value=1 - beta2),
                                v))
            denom = (v.sqrt() / bias2_sqrt.view(shape)).add_(self.eps)
            # addcdiv_(m, denom, value=-step_size) computes p + (value * m) / denom
            p.copy_(torch.where(keep, p + (-step_size.view(shape) * m) / denom, p))

    def set_lr(self, lr: float) -> None:
        """The learning rate of the following steps, one for every agent (``anneal_lr``)."""
        self.lr = lr

    def agent_state(self, i: int, module_params: list[torch.Tensor],
                    layout: list[tuple[int, str]]) -> dict:
        """Agent i's optimiser state as the ``state_dict()`` of a ``torch.optim.Adam`` over
        its module's parameters (``layout``: where each lives in the stacks), so that a
        checkpoint of a batch is one of ``pg.train``."""
        state = torch.optim.Adam(module_params, lr=self.lr, betas=self.betas,
                                 eps=self.eps).state_dict()
        if self.steps[i]:  # torch keeps no state for a parameter that never stepped
            state["state"] = {
                index: {"step": torch.tensor(float(self.steps[i])),
                        "exp_avg": to_module(self.exp_avg[j][i], kind),
                        "exp_avg_sq": to_module(self.exp_avg_sq[j][i], kind)}
                for index, (j, kind) in enumerate(layout)}
        return state

    @torch.no_grad()
    def load_agent_state(self, i: int, state: dict, layout: list[tuple[int, str]]) -> None:
        """Agent i's moments and step count from ``agent_state``'s format (a checkpoint of
        ``pg.train`` or of a batch); ``ValueError`` if it does not fit the stacks."""
        try:
            per_param = state["state"]
            if not per_param:
                self.steps[i] = 0
                for j in range(len(self.params)):
                    self.exp_avg[j][i].zero_()
                    self.exp_avg_sq[j][i].zero_()
                return
            steps = {float(per_param[index]["step"]) for index in range(len(layout))}
            if len(steps) != 1:
                raise ValueError(f"the parameters' step counts differ: {sorted(steps)}")
            for index, (j, kind) in enumerate(layout):
                self.exp_avg[j][i].copy_(from_module(per_param[index]["exp_avg"], kind))
                self.exp_avg_sq[j][i].copy_(from_module(per_param[index]["exp_avg_sq"], kind))
            self.steps[i] = int(steps.pop())
        except (KeyError, TypeError, RuntimeError, IndexError) as exc:
            raise ValueError(f"optimiser state does not fit the batch's networks: "
                             f"{exc!r}") from exc


def to_module(x: torch.Tensor, kind: str) -> torch.Tensor:
    """One agent's slice of a stacked tensor in its ``nn.Linear`` layout."""
    if kind == "weight":
        return x.T.clone()  # stacked (in, out), nn.Linear (out, in)
    return (x[0] if kind == "bias" else x).clone()


def from_module(y: torch.Tensor, kind: str) -> torch.Tensor:
    """``to_module``'s inverse."""
    if kind == "weight":
        return y.T
    return y[None] if kind == "bias" else y


def agent_major(x: np.ndarray) -> np.ndarray:
    """(T, K, E, ...) to (K, T * E, ...): agent i's steps in ``pg.train``'s order."""
    x = np.moveaxis(x, 1, 0)
    return x.reshape(x.shape[0], -1, *x.shape[3:])


# ----------------------------------------------------------------- one epoch of experience
def make_batch_env(config: Config, spec: PosteriorSpec, n_agents: int):
    """K x E copies of ``pg.policy_gradient.make_env`` as one vector environment with
    same-step autoreset (``make_vector_env``'s, K times as many; ``config.env_backend``
    picks how they are stepped)."""
    return make_vector_env(config, spec, None, n_agents * config.n_envs)


def collect_batch(envs, agents: StackedAgents, generators, configs: list[Config],
                  epoch: int, k: int) -> dict:
    """``pg.policy_gradient.collect`` for K agents at once. Returns arrays of shape
    (T, K, E, ...) (agent i's slice is what ``collect`` returns for it) and ``episodes``,
    a list of K dicts as ``collect``'s."""
    config = configs[0]
    K, E, T = len(configs), config.n_envs, config.steps_per_epoch // config.n_envs
    seeds = [c.seed * 1_000_003 + epoch * E + e for c in configs for e in range(E)]
    obs, _ = envs.reset(seed=seeds)
    space = envs.single_action_space
    buf = {name: [] for name in ("obs", "act", "logp", "features", "values", "next_values",
                                 "terminated", "done")}
    # the bookkeeping of collect, over all K * E environments (environment j is agent j // E's)
    running_features = np.zeros((K * E, k))
    discount = np.ones(K * E)
    running_true, lengths = np.zeros(K * E), np.zeros(K * E, dtype=int)
    episodes = [{"features": [], "true_return": [], "length": []} for _ in range(K)]

    def stacked(x):  # (K * E, d) to the (K, E, d) float32 tensor the networks take
        return torch.as_tensor(x, dtype=torch.float32).reshape(K, -1, x.shape[-1])

    def psi_of(x):  # (K * E, d) to (K * E, k)
        if agents.vf is None:
            return np.zeros((len(x), k))
        return agents.values(stacked(x)).numpy().reshape(len(x), k)

    with torch.no_grad():
        values = psi_of(obs)
        for _ in range(T):
            dist = agents.distribution(stacked(obs))
            act = agents.sample(dist, generators)
            logp = agents.log_prob(dist, act)
            act_np = act.numpy().reshape(K * E, *act.shape[2:])
            env_act = np.clip(act_np, space.low, space.high) if isinstance(
                space, gym.spaces.Box) else act_np
            next_obs, _, terminated, truncated, info = envs.step(env_act)
            done = terminated | truncated
            phi = step_features(info, done)
            true_r = step_features(info, done, "true_reward")
            final_obs = next_obs.copy()
            if done.any():
                final_obs[done] = np.stack(info["final_obs"][done])
            # psi(s_{t+1}) (after a reset, of the new start) and psi of the true final
            # states in one call of one shape at every step, whatever the other agents'
            # environments did: agent i's numbers never depend on theirs
            both = psi_of(np.concatenate([next_obs.reshape(K, E, -1),
                                          final_obs.reshape(K, E, -1)], axis=1)
                          .reshape(2 * K * E, -1)).reshape(K, 2 * E, k)
            upcoming = both[:, :E].reshape(K * E, k)
            next_values = np.where(done[:, None], both[:, E:].reshape(K * E, k), upcoming)
            for name, value in (("obs", obs), ("act", act_np),
                                ("logp", logp.numpy().reshape(K * E)), ("features", phi),
                                ("values", values), ("next_values", next_values),
                                ("terminated", terminated.astype(float)),
                                ("done", done.astype(float))):
                buf[name].append(value)
            running_features += discount[:, None] * phi
            discount *= config.gamma
            running_true += true_r
            lengths += 1
            for j in np.flatnonzero(done):
                eps = episodes[j // E]
                eps["features"].append(running_features[j].copy())
                eps["true_return"].append(running_true[j])
                eps["length"].append(lengths[j])
                running_features[j] = 0.0
                discount[j], running_true[j], lengths[j] = 1.0, 0.0, 0
            obs, values = next_obs, upcoming
    batch = {name: np.asarray(v).reshape(T, K, E, *np.shape(v[0])[1:])
             for name, v in buf.items()}
    batch["done"][-1] = 1.0  # the segment ends: GAE stops and bootstraps there (collect)
    # the episodes still open at the window's end, as collect counts them
    tail = discount[:, None] * batch["next_values"][-1].reshape(K * E, k)
    for i, eps in enumerate(episodes):
        mine = slice(i * E, (i + 1) * E)
        open_ = lengths[mine] > 0
        if agents.vf is not None:
            eps["features"].extend(running_features[mine][open_] + tail[mine][open_])
        elif not eps["features"]:
            eps["features"] = list(running_features[mine])
    batch["episodes"] = [{name: np.asarray(v) for name, v in eps.items()} for eps in episodes]
    return batch


# ----------------------------------------------------------------- the update
def update_batch(agents: StackedAgents, pi_opt: StackedAdam, vf_opt: StackedAdam | None,
                 batch: dict, stats: list[dict], config: Config, epoch: int) -> list[dict]:
    """``pg.policy_gradient.update`` for K agents at once; ``batch`` as ``collect_batch``
    returns it, ``stats`` agent i's ``broil_step_weights``. Returns each agent's losses."""
    T, K, E = batch["done"].shape
    # the feature advantages of all K * E environments in one pass (feature_gae runs
    # along time, per environment), then broil_advantage's projection on each agent's own
    # w_bar and its standardisation over that agent's steps
    flat = {name: batch[name].reshape(T, K * E, *batch[name].shape[3:])
            for name in ("features", "values", "next_values", "terminated", "done")}
    feature_adv, targets = feature_advantages(
        flat, config.gamma, config.gae_lambda,
        estimator="rtg" if config.algo == "rtg" else "gae")
    feature_adv = feature_adv.reshape(T, K, E, -1)
    adv = np.stack([feature_adv[:, i] @ s["w_bar"] for i, s in enumerate(stats)], axis=1)
    adv = agent_major(adv)  # (K, T * E)
    adv = scale_advantages(adv, config.advantage_scaling, axis=1)

    obs = torch.as_tensor(agent_major(batch["obs"]), dtype=torch.float32)  # (K, N, obs_dim)
    act = torch.as_tensor(agent_major(batch["act"]))
    logp_old = torch.as_tensor(agent_major(batch["logp"]))
    adv_t = torch.as_tensor(adv, dtype=torch.float32)

    ppo = config.algo == "ppo"
    pi_iters = config.train_pi_iters if ppo else 1
    ent_coef = entropy_coefficient(config, epoch)
    active = np.ones(K, dtype=bool)  # the agents whose policy updates go on this epoch
    n_updates = np.zeros(K, dtype=int)
    pi_loss = np.full(K, np.nan)
    for _ in range(pi_iters):
        dist_now = agents.distribution(obs)
        logp = agents.log_prob(dist_now, act)
        if ppo:  # pg.core.ppo_policy_loss of each agent (a row)
            ratio = torch.exp(logp - logp_old)
            clipped = torch.clamp(ratio, 1 - config.clip_ratio, 1 + config.clip_ratio) * adv_t
            loss = -torch.min(ratio * adv_t, clipped).mean(1)
            kl = (logp_old - logp).mean(1).detach().numpy()
        else:
            loss = -(logp * adv_t).mean(1)
        if ent_coef:
            loss = loss - ent_coef * agents.entropy(dist_now)
        # pg.train reports the loss of the last iteration it computed, the stopping one too
        pi_loss[active] = loss.detach().numpy()[active]
        if ppo:
            active &= ~(kl > 1.5 * config.target_kl)  # early stop, agent by agent
            if not active.any():
                break
        _check_finite(loss.detach().numpy(), active, "policy loss", epoch)
        pi_opt.zero_grad()
        loss.sum().backward()  # disjoint parameters: agent i's gradient is its loss's
        pi_opt.step(active)
        n_updates += active
    with torch.no_grad():
        dist = agents.distribution(obs)
        entropy = agents.entropy(dist).numpy()
        kl = (logp_old - agents.log_prob(dist, act)).mean(1).numpy()

    v_loss = np.full(K, np.nan)
    if vf_opt is not None:
        target = torch.as_tensor(agent_major(targets.reshape(T, K, E, -1)),
                                 dtype=torch.float32)  # (K, N, k)
        everyone = np.ones(K, dtype=bool)
        for _ in range(config.train_v_iters):
            loss = ((agents.values(obs) - target) ** 2).mean((1, 2))
            v_loss = loss.detach().numpy()
            _check_finite(v_loss, everyone, "value loss", epoch)
            vf_opt.zero_grad()
            loss.sum().backward()
            vf_opt.step(everyone)
    return [{"pi_loss": float(pi_loss[i]), "v_loss": float(v_loss[i]), "kl": float(kl[i]),
             "entropy": float(entropy[i]), "pi_iters": int(n_updates[i])} for i in range(K)]


def _check_finite(losses: np.ndarray, active: np.ndarray, what: str, epoch: int) -> None:
    bad = np.flatnonzero(active & ~np.isfinite(losses))
    if bad.size:
        raise FloatingPointError(
            f"non-finite {what} of agent(s) {bad.tolist()} at epoch {epoch}: stopping the "
            "batch before it reaches the weights (try a lower learning rate)")


# ----------------------------------------------------------------- the training loop
def train_batch(configs: list[Config], run_dirs=None, spec: PosteriorSpec | None = None,
                progress: bool = False, threads: int | None = DEFAULT_THREADS,
                resume: bool = False) -> list[TrainResult]:
    """Train K BROIL agents as one batch; returns their ``TrainResult``s in order.

    ``configs`` (K) may differ only in alpha, lam and seed (``check_batch``); agent i's
    run is ``pg.train(configs[i])`` up to float32 round-off (some kernels differ: batched
    against plain matrix products). With discrete actions that holds for the whole run;
    with continuous ones for the first epoch, after which chaotic dynamics (MuJoCo's)
    amplify the round-off into other trajectories of the same policy.

    ``run_dirs``: None, or one directory per agent, each written as ``pg.train`` writes
    one (config.json, metrics.csv, checkpoint.pt every ``checkpoint_every`` epochs,
    policy.pt) and held exclusively while training. A checkpoint of a batch is one of
    ``pg.train``: either can resume the other's. ``resume=True``: each agent whose run
    directory holds a checkpoint goes on from it, as if it had not stopped, the others
    start afresh; agents that stopped at different epochs (a kill between two agents'
    checkpoints) are trained as one batch per epoch they resume from. ``ValueError`` for a
    checkpoint written for another config, or a damaged one, and for configs with
    ``average_last``, ``surrogate_weights`` or ``psi_estimator='counts'`` (single-agent
    features, ``pg.train``). ``spec`` overrides the configs' posterior; torch uses
    ``threads`` threads."""
    configs = check_batch(configs)
    run_dirs = check_run_dirs(run_dirs, len(configs))
    check_threads(threads)
    spec = spec or get_posterior(configs[0].posterior)
    check_env_id(configs[0].env)
    if configs[0].tensorboard and None in run_dirs:
        raise ValueError("tensorboard=True needs run_dirs: one directory per agent")
    if configs[0].average_last:
        raise ValueError("average_last must be 0 for a batch (not yet: the batched trainer "
                         "returns the last epoch's policies); train those agents with "
                         "pg.train")
    if configs[0].surrogate_weights:
        raise ValueError("surrogate_weights must be False for a batch (not yet: the batched "
                         "update keeps each epoch's BROIL weights); train those agents "
                         "with pg.train")
    if configs[0].psi_estimator != "episodes":
        raise ValueError("psi_estimator must be 'episodes' for a batch (the batched trainer "
                         "steps MuJoCo environments; 'counts' is for tabular ones): train "
                         "those agents with pg.train")
    with torch_threads(threads), ExitStack() as held:
        for run_dir in run_dirs:
            if run_dir is not None:
                held.enter_context(exclusive_directory(run_dir))
        states = [None] * len(configs)
        if resume:
            for i, (c, run_dir) in enumerate(zip(configs, run_dirs, strict=True)):
                path = None if run_dir is None else run_dir / "checkpoint.pt"
                if path is not None and path.exists():
                    states[i] = (path, read_checkpoint(path, c))
        results = [None] * len(configs)
        starts = [0 if st is None else int(st[1]["epoch"]) for st in states]
        for start in sorted(set(starts)):  # one batch per epoch the agents resume from
            group = [i for i, s in enumerate(starts) if s == start]
            trained = _train_batch([configs[i] for i in group], [run_dirs[i] for i in group],
                                   spec, progress, [states[i] for i in group], start)
            for i, result in zip(group, trained, strict=True):
                results[i] = result
        return results


def _train_batch(configs, run_dirs, spec, progress, states, start_epoch):
    config = configs[0]  # every field but alpha, lam and seed is the same for all agents
    K, posterior, k = len(configs), spec.posterior, spec.posterior.k
    envs = make_batch_env(config, spec, K)
    obs_dim = int(np.prod(envs.single_observation_space.shape))
    actors, critics, generators = [], [], []
    with torch.random.fork_rng(devices=[]):  # the caller's random state stays as it was
        for c in configs:
            torch.manual_seed(c.seed)  # pg.train's order: the actor, then the critic
            actor = make_actor(envs.single_action_space, obs_dim, c.hidden, c.normalize_obs)
            actors.append(actor)
            critics.append(None if c.algo == "rtg" else SuccessorCritic(
                obs_dim, k, c.hidden, actor.obs_norm if c.normalize_obs else None))
            # pg.train samples its actions from the global stream from here on
            generators.append(torch.Generator().set_state(torch.get_rng_state()))
    histories = [[] for _ in range(K)]
    for i, state in enumerate(states):  # the modules first: the stacks copy them
        if state is not None:
            with reading(state[0], CHECKPOINT, CHECKPOINT_FIX):
                actors[i].load_state_dict(state[1]["actor"])
                if critics[i] is not None:
                    critics[i].load_state_dict(state[1]["critic"])
                generators[i].set_state(state[1]["torch_rng"])
                histories[i] = list(state[1]["history"])
    agents = StackedAgents(actors, None if config.algo == "rtg" else critics)
    pi_opt = StackedAdam(agents.pi_parameters(), lr=config.pi_lr)
    vf_opt = None if agents.vf is None else StackedAdam(agents.vf.parameters(), lr=config.vf_lr)
    for i, state in enumerate(states):
        if state is not None:
            with reading(state[0], CHECKPOINT, CHECKPOINT_FIX):
                pi_opt.load_agent_state(i, state[1]["pi_opt"], agents.pi_layout(i))
                if vf_opt is not None:
                    vf_opt.load_agent_state(i, state[1]["vf_opt"], agents.vf_layout(i))
    for c, run_dir in zip(configs, run_dirs, strict=True):
        if run_dir is not None:
            runs.write_config(run_dir, dataclasses.asdict(c) | {"posterior_spec":
                                                                spec.to_record()})
    writers = [_tensorboard(d) for d in run_dirs] if config.tensorboard else [None] * K

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=config.epochs, initial=start_epoch, unit="epoch",
                   desc=f"BROIL-{config.algo.upper()} x {K} agents")
    for epoch in range(start_epoch, config.epochs):
        t0 = time.perf_counter()
        if config.anneal_lr:
            fraction = 1.0 - epoch / config.epochs
            pi_opt.set_lr(fraction * config.pi_lr)
            if vf_opt is not None:
                vf_opt.set_lr(fraction * config.vf_lr)
        batch = collect_batch(envs, agents, generators, configs, epoch, k)
        for i, eps in enumerate(batch["episodes"]):
            if not np.all(np.isfinite(eps["features"])):
                raise FloatingPointError(f"non-finite feature sums of agent {i} at epoch "
                                         f"{epoch}: check the feature function (the "
                                         "weights were not updated)")
        stats = [broil_step_weights(eps["features"], posterior, c.alpha, c.lam)
                 for c, eps in zip(configs, batch["episodes"], strict=True)]
        if config.normalize_obs:
            agents.refresh_normalizers(batch)
        losses = update_batch(agents, pi_opt, vf_opt, batch, stats, config, epoch)
        seconds = time.perf_counter() - t0
        for i, run_dir in enumerate(run_dirs):
            # seconds is the batch's epoch: steps_per_second is this agent's share
            row = epoch_row(config, epoch, batch["episodes"][i], stats[i], losses[i],
                            seconds)
            histories[i].append(row)
            if writers[i] is not None:
                for key, value in row.items():
                    writers[i].add_scalar(key, value, row["steps"])
            if run_dir is not None:
                runs.write_metrics(run_dir / "metrics.csv", histories[i])
        if checkpoint_due(config, epoch) and any(d is not None for d in run_dirs):
            agents.write_back()
            for i, (c, run_dir) in enumerate(zip(configs, run_dirs, strict=True)):
                if run_dir is not None:
                    save_checkpoint(
                        run_dir / "checkpoint.pt", c, epoch + 1, actors[i],
                        pi_opt.agent_state(i, list(actors[i].parameters()),
                                           agents.pi_layout(i)),
                        critics[i] if vf_opt is not None else None,
                        None if vf_opt is None else vf_opt.agent_state(
                            i, list(critics[i].parameters()), agents.vf_layout(i)),
                        generators[i].get_state(), histories[i])
        if bar is not None:
            bar.update(1)
            bar.set_postfix(true_return=" / ".join(f"{h[-1]['true_return']:.0f}"
                                                   for h in histories))
    if bar is not None:
        bar.close()
    envs.close()
    agents.write_back()
    for actor, c, run_dir in zip(actors, configs, run_dirs, strict=True):
        if run_dir is not None:
            save_policy(run_dir / "policy.pt", actor, c, spec, envs)
    return [TrainResult(actors[i], None if agents.vf is None else critics[i], histories[i],
                        run_dirs[i], configs[i]) for i in range(K)]
