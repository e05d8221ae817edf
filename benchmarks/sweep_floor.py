"""Where a batched Figure 12 epoch spends its time, and what that bounds (issue 15).

One process trains ``--agents`` HalfCheetah agents of Figure 12's grid as one batch
(``pg.train_batch``, the direct-MuJoCo path, PPO at the paper's settings: (64, 64),
4,000 steps per agent per epoch, 80 + 80 full-batch updates) for ``--epochs`` epochs, with
the roll-out, the environment step and the update timed separately:

* ``update``: ``update_batch``, the PPO and critic steps of all agents;
* ``env step``: the vector environment's ``step`` (MuJoCo and the feature terms);
* ``roll-out, rest``: the networks' forward passes and the bookkeeping of ``collect_batch``.

The bound: a sweep on ``--workers`` cores cannot be faster than its update and physics
alone, so Figure 12's 63 runs x 200 epochs take at least ``(update + env step) per
agent-epoch x 63 x 200 / workers``, printed beside the 35-minute target.

The compute bound (``--compute``): the update's arithmetic, counted from the networks'
shapes and the policy steps the agents actually took, at the best rate this core reaches
on it: the stacked critic step eager and under ``torch.compile``, and a large matrix
product (the core's matmul rate, which the update's small products cannot beat). The
update cannot take less than its arithmetic at that rate, whatever the implementation.

    python benchmarks/sweep_floor.py [--agents 11] [--epochs 2] [--workers 2] [--compute]

One torch thread (``pg.threads``), as the sweep runs. Run it on an otherwise idle machine;
``--workers`` only scales the projection (one process is measured).
"""

from __future__ import annotations

import argparse
import time

from timing import timed

import pg.trainer as trainer
from pg import Config

ALPHAS = (0.0, 0.3, 0.5, 0.8, 0.9, 0.95, 0.99)
LAMS = (0.0, 0.12, 0.2)
FIGURE_12_AGENT_EPOCHS = 63 * 200  # 21 settings x 3 seeds, 200 epochs each
TARGET_MINUTES = 35


def mlp_step_flops(dims, rows: int) -> float:
    """Multiply-adds x 2 of one full-batch step (forward, backward to the weights and to
    every hidden layer's input) of an MLP with layer widths ``dims`` on ``rows`` rows."""
    products = sum(a * b for a, b in zip(dims, dims[1:], strict=False))
    return 2.0 * rows * (3 * products - dims[0] * dims[1])


def best_seconds(function, repeats: int = 3, number: int = 10) -> float:
    function()  # warm-up (and compilation)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            function()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def stacked_step_rates(agents: int, rows: int, dims) -> dict:
    """GFLOP/s of one stacked critic step (``StackedMLP``'s baddbmm + tanh layers, squared
    error, backward) for ``agents`` agents, eager and under ``torch.compile``."""
    import torch

    weights = [(0.1 * torch.randn(agents, a, b)).requires_grad_()
               for a, b in zip(dims, dims[1:], strict=False)]
    biases = [torch.zeros(agents, 1, b).requires_grad_() for b in dims[1:]]
    x, target = torch.randn(agents, rows, dims[0]), torch.randn(agents, rows, dims[-1])

    def loss(x, target, weights, biases):
        for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
            x = torch.baddbmm(b, x, w)
            if i < len(weights) - 1:
                x = torch.tanh(x)
        return ((x - target) ** 2).mean((1, 2)).sum()

    def step(fn):
        fn(x, target, weights, biases).backward()
        for p in (*weights, *biases):
            p.grad = None

    flops = agents * mlp_step_flops(dims, rows)
    rates = {"stacked step, eager": flops / best_seconds(lambda: step(loss)) / 1e9}
    start = time.perf_counter()
    compiled = torch.compile(loss)
    step(compiled)
    compile_seconds = time.perf_counter() - start
    rates["stacked step, torch.compile"] = flops / best_seconds(lambda: step(compiled)) / 1e9
    big = torch.randn(2048, 2048)
    rates["2048 x 2048 matmul (the core's rate)"] = (
        2 * 2048 ** 3 / best_seconds(lambda: big @ big, number=3) / 1e9)
    return rates | {"compile seconds": compile_seconds}


def compute_bound(results, configs, agent_epochs: int, parts: dict, workers: int) -> None:
    """Print the update's arithmetic per agent-epoch and Figure 12's time at each rate,
    the update alone and with the roll-out as measured (``parts``: seconds in all)."""
    import torch

    torch.set_num_threads(1)
    config = configs[0]
    obs_dim, act_dim, k = 17, 6, 3  # HalfCheetah-v5; the cheetah posterior's features
    hidden = list(config.hidden)
    pi_steps = sum(row["pi_iters"] for r in results for row in r.history) / agent_epochs
    flops = (pi_steps * mlp_step_flops([obs_dim, *hidden, act_dim], config.steps_per_epoch)
             + config.train_v_iters * mlp_step_flops([obs_dim, *hidden, k],
                                                     config.steps_per_epoch))
    print(f"\nthe update's arithmetic: {pi_steps:.1f} policy + {config.train_v_iters} "
          f"critic steps of {config.steps_per_epoch:,} rows, {flops / 1e9:.1f} GFLOP per "
          f"agent-epoch; measured {flops * agent_epochs / parts['update'] / 1e9:.1f} "
          "GFLOP/s")
    roll_out = (parts["env step"] + parts["roll-out, rest"]) / agent_epochs
    rates = stacked_step_rates(len(configs), config.steps_per_epoch,
                               [obs_dim, *hidden, k])
    print(f"torch.compile of the stacked step took {rates.pop('compile seconds'):.0f} s")
    print("| the update at | GFLOP/s | update, s per agent-epoch | Figure 12, update only, "
          "min | Figure 12 with the roll-out as measured, min |\n|---|---:|---:|---:|---:|")
    for name, rate in rates.items():
        per = flops / (rate * 1e9)
        minutes = [x * FIGURE_12_AGENT_EPOCHS / workers / 60 for x in (per, per + roll_out)]
        print(f"| {name} | {rate:.1f} | {per:.3f} | {minutes[0]:.0f} | {minutes[1]:.0f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=11,
                        help="agents in the batch (default %(default)s: a sweep's share of "
                             "21 on two processes)")
    parser.add_argument("--epochs", type=int, default=2, help="epochs (default %(default)s)")
    parser.add_argument("--workers", type=int, default=2,
                        help="cores the projection assumes (default %(default)s)")
    parser.add_argument("--compute", action="store_true",
                        help="also the update's compute bound (a minute more)")
    args = parser.parse_args()
    grid = [(a, lam) for a in ALPHAS for lam in LAMS][:args.agents]
    configs = [Config(env="HalfCheetah-v5", posterior="cheetah", alpha=a, lam=lam, seed=0,
                      epochs=args.epochs, normalize_obs=True, env_backend="direct-mujoco")
               for a, lam in grid]
    totals: dict[str, float] = {}
    make_env = trainer.make_vector_env

    def make_timed_env(*a, **kw):
        envs = make_env(*a, **kw)
        envs.step = timed(envs.step, totals, "env step")
        return envs

    trainer.make_vector_env = make_timed_env
    trainer.collect = timed(trainer.collect, totals, "roll-out")
    trainer.update = timed(trainer.update, totals, "update")
    start = time.perf_counter()
    results = trainer.train_batch(configs, threads=1)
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
    if args.compute:
        compute_bound(results, configs, agent_epochs, parts, args.workers)


if __name__ == "__main__":
    main()
