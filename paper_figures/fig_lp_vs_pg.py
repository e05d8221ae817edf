"""Validation figures (not in the paper): policy-gradient BROIL against the exact LP.

For each tabular environment and method: the LP's expected-return-versus-CVaR frontier
with the PG policies as points on it, and the relative gap over training, as written by
``broil validate`` (results/figures/lp_vs_pg/ENV-METHOD/).

    python paper_figures/fig_lp_vs_pg.py [--quick] [--methods exact,ppo]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from broil.app.cli import main as broil

ENVS = ("lava", "random-mdp", "gridworld", "pointbot-grid")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help="lava and a random MDP, 2 x 2 settings, 8 epochs")
    parser.add_argument("--methods", default="exact,ppo")
    parser.add_argument("--out", type=Path, default=Path("results/figures/lp_vs_pg"))
    args = parser.parse_args(argv)
    envs = ENVS[:2] if args.quick else ENVS
    grid = (["--alphas", "0.5,0.95", "--lams", "0,1", "--epochs", "8"] if args.quick
            else [])
    for env in envs:
        for method in args.methods.split(","):
            broil(["validate", "--env", env, "--method", method, *grid,
                   "--out", str(args.out / f"{env}-{method}")])


if __name__ == "__main__":
    main()
