"""Where a batched Figure 12 epoch spends its time, and what that bounds (issue 15).

One process trains ``--agents`` HalfCheetah agents of Figure 12's grid as one batch
(``pg.batched.train_batch``, the direct-MuJoCo path, PPO at the paper's settings: (64, 64),
4,000 steps per agent per epoch, 80 + 80 full-batch updates) for ``--epochs`` epochs, with
the roll-out, the environment step and the update timed separately:

* ``update``: ``update_batch``, the PPO and critic steps of all agents;
* ``env step``: the vector environment's ``step`` (MuJoCo and the feature terms);
* ``roll-out, rest``: the networks' forward passes and the bookkeeping of ``collect_batch``.

The bound: a sweep on ``--workers`` cores cannot be faster than its update and physics
alone, so Figure 12's 63 runs x 200 epochs take at least ``(update + env step) per
agent-epoch x 63 x 200 / workers``, printed beside the 35-minute target.

    python benchmarks/sweep_floor.py [--agents 11] [--epochs 2] [--workers 2]

One torch thread (``pg.threads``), as the sweep runs. Run it on an otherwise idle machine;
``--workers`` only scales the projection (one process is measured).
"""

from __future__ import annotations

import argparse
import time

import pg.batched as batched
from pg import Config

ALPHAS = (0.0, 0.3, 0.5, 0.8, 0.9, 0.95, 0.99)
LAMS = (0.0, 0.12, 0.2)
FIGURE_12_AGENT_EPOCHS = 63 * 200  # 21 settings x 3 seeds, 200 epochs each
TARGET_MINUTES = 35


def timed(function, totals: dict, key: str):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            totals[key] = totals.get(key, 0.0) + time.perf_counter() - start
    return wrapper


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=11,
                        help="agents in the batch (default %(default)s: a sweep's share of "
                             "21 on two processes)")
    parser.add_argument("--epochs", type=int, default=2, help="epochs (default %(default)s)")
    parser.add_argument("--workers", type=int, default=2,
                        help="cores the projection assumes (default %(default)s)")
    args = parser.parse_args()
    grid = [(a, lam) for a in ALPHAS for lam in LAMS][:args.agents]
    configs = [Config(env="HalfCheetah-v5", posterior="cheetah", alpha=a, lam=lam, seed=0,
                      epochs=args.epochs, normalize_obs=True, env_backend="direct-mujoco")
               for a, lam in grid]
    totals: dict[str, float] = {}
    make_env = batched.make_batch_env

    def make_timed_env(*a, **kw):
        envs = make_env(*a, **kw)
        envs.step = timed(envs.step, totals, "env step")
        return envs

    batched.make_batch_env = make_timed_env
    batched.collect_batch = timed(batched.collect_batch, totals, "roll-out")
    batched.update_batch = timed(batched.update_batch, totals, "update")
    start = time.perf_counter()
    batched.train_batch(configs, threads=1)
    wall = time.perf_counter() - start
    agent_epochs = len(configs) * args.epochs
    parts = {"update": totals["update"], "env step": totals["env step"],
             "roll-out, rest": totals["roll-out"] - totals["env step"]}
    parts["other"] = wall - sum(parts.values())
    print(f"{len(configs)} agents x {args.epochs} epochs, one process, {wall:.1f} s "
          f"({agent_epochs * 4000 / wall:,.0f} env steps/s)")
    print("| part | s per agent-epoch | share |\n|---|---:|---:|")
    for name, seconds in parts.items():
        print(f"| {name} | {seconds / agent_epochs:.3f} | {seconds / wall:.0%} |")
    floor = (parts["update"] + parts["env step"]) / agent_epochs
    total = wall / agent_epochs
    for label, per in (("as measured", total), ("update + env step only", floor),
                       ("update only", parts["update"] / agent_epochs)):
        minutes = per * FIGURE_12_AGENT_EPOCHS / args.workers / 60
        print(f"Figure 12 on {args.workers} cores, {label}: {minutes:.0f} min "
              f"(target {TARGET_MINUTES})")


if __name__ == "__main__":
    main()
