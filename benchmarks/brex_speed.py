"""B-REX sampler speed: Metropolis-Hastings steps per second.

Grid: k in {2, 16} features, {45, 1000} preference pairs, {1, 16} chains; each run is the
paper's chain (200,000 steps, burn-in 5,000, thinning 20) on random feature counts. The
kernel is compiled (or loaded from numba's cache) by a warm-up run first, which is timed
separately. Targets (2-core machine): 2 features and 45 pairs, 200,000 steps in at most
1 s for one chain and 2 s for 16 chains.

    python benchmarks/brex_speed.py [--steps 200000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from broil.brex import sample_posterior


def problem(k: int, n_pairs: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    n_demos = 10
    while n_demos * (n_demos - 1) // 2 < n_pairs:
        n_demos += 1
    features = rng.normal(size=(n_demos, k)) * 3
    pairs = [(i, j) for i in range(n_demos) for j in range(i + 1, n_demos)][:n_pairs]
    return features, pairs


def step_size(k: int, n_pairs: int) -> float:
    """A proposal width that keeps acceptance in a useful range as the posterior narrows."""
    return 0.5 / max(1.0, np.sqrt(k * n_pairs / 90))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=200_000)
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    sample_posterior(*problem(2, 45), n_steps=1000, burn_in=0, thin=1)
    print(f"warm-up (compile or load the kernel): {time.perf_counter() - t0:.2f} s\n")
    print("| features | pairs | chains | seconds | steps/s (all chains) | acceptance |")
    print("|---:|---:|---:|---:|---:|---:|")
    for k in (2, 16):
        for n_pairs in (45, 1000):
            for chains in (1, 16):
                feats, prefs = problem(k, n_pairs)
                res = sample_posterior(feats, prefs, n_steps=args.steps, burn_in=5_000,
                                       thin=20, chains=chains, step_size=step_size(k, n_pairs))
                rate = args.steps * chains / res.seconds
                print(f"| {k} | {n_pairs} | {chains} | {res.seconds:.2f} | {rate:,.0f} | "
                      f"{res.accept_rate:.2f} |", flush=True)


if __name__ == "__main__":
    main()
