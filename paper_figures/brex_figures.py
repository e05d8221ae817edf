"""Shared body of Figures 3-6: B-REX on scripted PointBot demonstrations.

Each figure: ``n_through`` demonstrations go through the obstacle and ``n_around`` around
it, ranked by their true return (collision cost -100, so the demonstrator dislikes the
obstacle); B-REX samples the (inside, outside) weights with the paper's 200,000 steps,
burn-in 5,000 and thinning 20, and the samples are discretised into 50 x 50 boxes.
Left: the MCMC trace; right: the discretised reward distribution.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from broil.brex import sample_posterior
from broil.envs.pointbot_demos import demo_set, rank_by_return
from broil.plots import plot_brex

NAMES = ["inside", "outside"]


def run(figure: int, n_through: int, n_around: int, argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=f"Figure {figure}: B-REX on {n_through + n_around} PointBot demonstrations "
                    f"({n_through} through the obstacle, {n_around} around).")
    parser.add_argument("--quick", action="store_true", help="20,000 steps instead of 200,000")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--chains", type=int, default=4)
    parser.add_argument("--out", type=Path, default=Path("results/figures"))
    args = parser.parse_args(argv)
    steps, burn_in, thin = (20_000, 1_000, 10) if args.quick else (200_000, 5_000, 20)

    demos = demo_set(n_through, n_around, seed=args.seed)
    prefs = rank_by_return(demos)
    res = sample_posterior([d.features for d in demos], prefs, n_steps=steps,
                           burn_in=burn_in, thin=thin, chains=args.chains, seed=args.seed)
    post = res.to_posterior(bins=50)
    stem = args.out / f"fig{figure:02d}_brex_{n_through}through_{n_around}around"
    res.save(stem.with_name(stem.name + "_chain.npz"))
    post.save(stem.with_name(stem.name + "_posterior.npz"))
    title = (f"Figure {figure}: {n_through + n_around} demonstrations, {n_through} through / "
             f"{n_around} around; {len(prefs)} preferences, {steps:,} steps x {args.chains} "
             f"chains; mean w = ({res.mean_weights[0]:.2f}, {res.mean_weights[1]:.2f})")
    path = plot_brex(res, post, stem.with_suffix(".png"), title=title, feature_names=NAMES)
    diag = res.diagnostics()
    print(f"Figure {figure}: acceptance {res.accept_rate:.3f}, R-hat {diag['rhat'].round(4)}, "
          f"ESS {diag['ess'].round(0)}, mean {res.mean_weights.round(3)}, "
          f"{post.m} boxes -> {path}")
