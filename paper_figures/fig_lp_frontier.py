"""Validation figure (not in the paper): the exact BROIL frontier on the tabular MDPs.

For the discretised PointBot and the lava corridor at alpha = 0.95 it solves the LP over
a grid of lam, plots expected return against CVaR with the baselines (posterior-mean,
MAP and max-min policies; the line through the optima at the grid's lams and at every
vertex of the frontier between them, ``lp.exact_frontier``), and draws the optimal
policy's occupancy at a few lams.

    python paper_figures/fig_lp_frontier.py [--quick] [--out results/figures]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from broil.envs import make_tabular
from broil.plots import plot_frontier, plot_occupancy
from lp import baselines, exact_frontier, frontier


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="5 lams instead of 21")
    parser.add_argument("--alpha", type=float, default=0.95)
    parser.add_argument("--out", type=Path, default=Path("results/figures"))
    args = parser.parse_args(argv)
    lams = np.linspace(0, 1, 5 if args.quick else 21)
    for name in ("pointbot-grid", "lava"):
        env = make_tabular(name)
        front = frontier(env.mdp, env.posterior, args.alpha, lams)
        base = baselines(env.mdp, env.posterior, args.alpha, 0.5)
        exact = exact_frontier(env.mdp, env.posterior, args.alpha, lams, solved=front)
        path = plot_frontier(front, args.out / f"lp_frontier_{name}.png", baselines=base,
                             exact=exact,
                             title=f"{name}: exact BROIL frontier, alpha = {args.alpha}")
        print(f"wrote {path}")
        for sol in (front.solutions[0], front.solutions[len(lams) // 2], front.solutions[-1]):
            path = plot_occupancy(env, sol, args.out / f"lp_policy_{name}_lam{sol.lam:g}.png")
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
