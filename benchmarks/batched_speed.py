"""Many agents in one process (issue 15): K BROIL-PPO agents batched against K runs in turn.

1. The forward pass of K actors ((64, 64) tanh) on one step's observations (E = 4 each):
   K separate modules, ``torch.func.stack_module_state`` + ``vmap(functional_call)``, and
   ``pg.agents.StackedMLP`` (one ``torch.baddbmm`` per layer), in microseconds per call.
2. Aggregate environment steps per second of K agents (different alpha, lam and seed):
   ``pg.train_batch`` against K ``pg.train`` runs one after another, in the same
   process, wall time of the whole calls (set-up included), on CartPole-v1 and, when
   MuJoCo is importable, HalfCheetah-v5 (observations normalised, as its runs are).

    python benchmarks/batched_speed.py [--epochs 3] [--steps-per-epoch 4000]
        [--agents 1,4,8] [--envs CartPole-v1,HalfCheetah-v5]

One torch thread (``pg.threads``); run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import importlib.util
import time

import torch

from pg import Config, train, train_batch
from pg.agents import StackedMLP
from pg.core import mlp

ALPHAS = (0.0, 0.3, 0.5, 0.8, 0.9, 0.95, 0.99)
LAMS = (0.0, 0.12, 0.2)
POSTERIORS = {"CartPole-v1": ("cartpole", False), "HalfCheetah-v5": ("cheetah", True)}


def forward_microseconds(K: int, obs_dim: int = 17, act_dim: int = 6, E: int = 4,
                         repeats: int = 2000) -> dict:
    from torch.func import functional_call, stack_module_state, vmap

    nets = [mlp([obs_dim, 64, 64, act_dim]) for _ in range(K)]
    x = torch.randn(K, E, obs_dim)
    stacked = StackedMLP(nets)
    params, buffers = stack_module_state(nets)
    base = copy.deepcopy(nets[0]).to("meta")
    vmapped = vmap(lambda p, b, xi: functional_call(base, (p, b), (xi,)))

    def time_it(fn):
        with torch.no_grad():
            fn()  # warm-up
            start = time.perf_counter()
            for _ in range(repeats):
                fn()
        return 1e6 * (time.perf_counter() - start) / repeats

    return {"K": K,
            "separate": time_it(lambda: [net(x[i]) for i, net in enumerate(nets)]),
            "vmap": time_it(lambda: vmapped(params, buffers, x)),
            "baddbmm": time_it(lambda: stacked(x))}


def agent_configs(env: str, K: int, epochs: int, steps_per_epoch: int) -> list[Config]:
    posterior, normalize = POSTERIORS[env]
    base = Config(env=env, posterior=posterior, epochs=epochs, steps_per_epoch=steps_per_epoch,
                  normalize_obs=normalize)
    return [dataclasses.replace(base, alpha=ALPHAS[i % len(ALPHAS)],
                                lam=LAMS[(i // len(ALPHAS)) % len(LAMS)], seed=i)
            for i in range(K)]


def steps_per_second(env: str, K: int, epochs: int, steps_per_epoch: int) -> dict:
    configs = agent_configs(env, K, epochs, steps_per_epoch)
    total = K * epochs * steps_per_epoch
    start = time.perf_counter()
    for config in configs:
        train(config, progress=False)
    sequential = total / (time.perf_counter() - start)
    start = time.perf_counter()
    train_batch(configs)
    batched = total / (time.perf_counter() - start)
    return {"env": env, "K": K, "sequential": sequential, "batched": batched}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--steps-per-epoch", type=int, default=4000)
    parser.add_argument("--agents", default="1,4,8", help="comma-separated K values")
    parser.add_argument("--envs", default="CartPole-v1,HalfCheetah-v5")
    parser.add_argument("--repeats", type=int, default=2000,
                        help="forward passes per timing of part 1")
    args = parser.parse_args(argv)
    agents = [int(k) for k in args.agents.split(",")]
    envs = [env for env in args.envs.split(",")
            if env != "HalfCheetah-v5" or importlib.util.find_spec("mujoco") is not None]
    torch.set_num_threads(1)

    print("\nForward pass of K actors, one step (E = 4 observations each), us per call:\n")
    print("| K | K modules | vmap(functional_call) | StackedMLP (baddbmm) |\n|---:|---:|---:|---:|")
    for K in agents:
        r = forward_microseconds(K, repeats=args.repeats)
        print(f"| {K} | {r['separate']:.0f} | {r['vmap']:.0f} | {r['baddbmm']:.0f} |",
              flush=True)

    print(f"\nAggregate env steps/s, {args.epochs} epochs x {args.steps_per_epoch} steps per "
          "agent:\n")
    train(agent_configs(envs[0], 1, 1, 400)[0], progress=False)  # warm torch up
    print("| env | K | K runs in turn | batched | speed-up |\n|---|---:|---:|---:|---:|")
    for env in envs:
        for K in agents:
            r = steps_per_second(env, K, args.epochs, args.steps_per_epoch)
            print(f"| {env} | {K} | {r['sequential']:,.0f} | {r['batched']:,.0f} | "
                  f"{r['batched'] / r['sequential']:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
