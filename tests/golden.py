"""Golden training histories: a few short runs whose per-epoch metrics and final weights
are stored in ``tests/data/golden.json``, so that a change to the trainer that changes
what it computes is caught (``tests/test_golden.py``).

The cases cover the gymnasium path (CartPole PPO, VPG and reward-to-go; PointBot PPO with
normalised observations) and the tabular path (``pg.tabular.train``'s defaults: the count
model, the all-action gradient, surrogate weights, iterate averaging), each a few epochs.

``python tests/golden.py`` rewrites the file from the code as it is; do that only for a
change that is meant to change the numbers, and say why in its commit.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

PATH = Path(__file__).parent / "data" / "golden.json"

#: gymnasium cases: pg.Config fields
GYM_CASES = {
    "cartpole-ppo": {"env": "CartPole-v1", "posterior": "cartpole", "algo": "ppo",
                     "epochs": 3, "steps_per_epoch": 800, "seed": 1, "alpha": 0.9,
                     "lam": 0.3},
    "cartpole-vpg": {"env": "CartPole-v1", "posterior": "cartpole", "algo": "vpg",
                     "epochs": 3, "steps_per_epoch": 800, "seed": 1, "alpha": 0.9,
                     "lam": 0.3},
    "cartpole-rtg": {"env": "CartPole-v1", "posterior": "cartpole", "algo": "rtg",
                     "epochs": 3, "steps_per_epoch": 800, "seed": 1, "alpha": 0.9,
                     "lam": 0.3},
    "pointbot-ppo": {"env": "PointBot-v0", "posterior": "pointbot", "algo": "ppo",
                     "epochs": 3, "steps_per_epoch": 800, "seed": 2, "alpha": 0.95,
                     "lam": 0.5, "normalize_obs": True},
}
#: tabular cases: pg.tabular.train on the lava corridor, its defaults but fewer epochs
TABULAR_CASES = {
    "lava-ppo": {"method": "ppo", "epochs": 4, "alpha": 0.95, "lam": 0.5, "seed": 0},
    "lava-vpg": {"method": "vpg", "epochs": 30, "alpha": 0.95, "lam": 0.5, "seed": 0},
    "lava-rtg": {"method": "rtg", "epochs": 20, "alpha": 0.95, "lam": 0.5, "seed": 0},
}
#: metrics that measure time, not what was computed
TIMING = ("seconds", "steps_per_second")


def fingerprint(state_dict) -> dict:
    """Per tensor of a state dict: its sum, its sum of squares, an index-weighted sum
    (weights i / n) and the sum of its absolute values (float64; the first three move
    with any weight, the last is their scale), plus a hash of the exact bytes."""
    out = {}
    for name, tensor in state_dict.items():
        x = tensor.detach().double().numpy().ravel()
        out[name] = [float(x.sum()), float((x ** 2).sum()),
                     float((np.arange(1, x.size + 1) * x).sum() / x.size),
                     float(np.abs(x).sum())]
    raw = b"".join(t.detach().numpy().tobytes() for t in state_dict.values())
    return {"tensors": out, "sha256": hashlib.sha256(raw).hexdigest()}


def history_rows(history) -> list[dict]:
    """The history without its timing columns."""
    return [{k: v for k, v in row.items() if k not in TIMING} for row in history]


def gym_case(name: str):
    """The ``pg.Config`` of a gymnasium case."""
    from pg import Config

    return Config(**GYM_CASES[name])


def gym_record(result) -> dict:
    """What the golden file keeps of a ``pg.train`` result."""
    record = {"history": history_rows(result.history),
              "actor": fingerprint(result.actor.state_dict())}
    if result.critic is not None:
        record["critic"] = fingerprint(result.critic.state_dict())
    return record


def tabular_run(name: str) -> dict:
    """Run a tabular case: the policy table and the exact objective after every epoch."""
    from broil.envs import lava_corridor
    from pg import tabular

    env = lava_corridor()
    history: list = []
    policy = tabular.train(env.mdp, env.posterior, history=history, **TABULAR_CASES[name])
    return {"policy": policy.tolist(), "objective": history}


def generate() -> dict:
    """Every case, run with the code as it is."""
    from pg import train

    out = {"gym": {}, "tabular": {}}
    for name in GYM_CASES:
        out["gym"][name] = gym_record(train(gym_case(name), progress=False))
        print(name, "done", file=sys.stderr)
    for name in TABULAR_CASES:
        out["tabular"][name] = tabular_run(name)
        print(name, "done", file=sys.stderr)
    return out


def load() -> dict:
    return json.loads(PATH.read_text())


if __name__ == "__main__":
    PATH.parent.mkdir(exist_ok=True)
    PATH.write_text(json.dumps(generate(), indent=1) + "\n")
    print(f"wrote {PATH}")
