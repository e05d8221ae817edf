"""Speed of tabular sampling: the gradient check's vectorised episodes, and the tabular
environments policy-gradient training steps (``TabularVectorEnv`` against gymnasium's
``SyncVectorEnv`` of ``TabularGymEnv``).

    python benchmarks/tabular_sampling.py [--episodes 5000] [--repeats 3]

Prints a markdown table; the figures of docs/gradient-check.md come from it. Times are the best of
``--repeats`` runs on this machine (noisy: compare ratios within one run).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from broil.app.agreement import ENVS
from broil.envs import mdp_and_posterior
from broil.envs.tabular_gym import TabularGymEnv, TabularVectorEnv, tabular_posterior_spec
from broil.envs.wrappers import FeatureReward
from pg import tabular


def best_of(repeats: int, fn) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def env_steps_per_second(make_envs, n_envs: int, steps: int, n_actions: int) -> float:
    envs = make_envs()
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, n_actions, size=(steps, n_envs))
    start = time.perf_counter()
    for t in range(steps):
        envs.step(actions[t])
    return steps * n_envs / (time.perf_counter() - start)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--n-envs", type=int, default=4, help="for the env step rates")
    args = parser.parse_args(argv)
    print(f"| env | S x A | horizon | estimate_gradient (gae), {args.episodes:,} episodes, s | "
          "TabularVectorEnv steps/s | SyncVectorEnv steps/s | ratio |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name in ENVS:
        print(row(name, args), flush=True)


def row(name: str, args) -> str:
    mdp, post = mdp_and_posterior(name)
    logits = np.zeros((mdp.n_states, mdp.n_actions))
    seconds = best_of(args.repeats, lambda: tabular.estimate_gradient(
        mdp, post, 0.9, 0.5, logits, "gae", episodes=args.episodes, seed=0))
    horizon = tabular.default_horizon(mdp.gamma)
    spec = tabular_posterior_spec(post)

    def sync():
        return gym.vector.SyncVectorEnv(
            [lambda: FeatureReward(TabularGymEnv(mdp, horizon), spec.feature_fn)
             for _ in range(args.n_envs)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)

    fast = env_steps_per_second(lambda: TabularVectorEnv(mdp, args.n_envs, horizon),
                                args.n_envs, 2000, mdp.n_actions)
    slow = env_steps_per_second(sync, args.n_envs, 2000, mdp.n_actions)
    return (f"| {name} | {mdp.n_states} x {mdp.n_actions} | {horizon} | {seconds:.2f} | "
            f"{fast:,.0f} | {slow:,.0f} | {fast / slow:.1f} |")

if __name__ == "__main__":
    main()
