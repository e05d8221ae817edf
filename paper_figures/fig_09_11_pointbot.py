"""Figures 9, 10 and 11 of the paper: BROIL-PPO (9) and BROIL-VPG (10) on PointBot with the
hand-crafted collision-cost posterior (section 6.3.3: cost 20 / 10 / 0 / -10 / -100 with
probabilities 0.4 / 0.3 / 0.2 / 0.05 / 0.05, mean 5.5), alpha = 0.95, over lam; Figure 11:
VPG with a second obstacle. Each: 5 trajectories per lam, and true return / CVaR against
lam. Also the exact answer: the lam at which the LP's optimal policy on the discretised
arena starts to go through the obstacle, against the lam at which PPO and VPG switch.

    python paper_figures/fig_09_11_pointbot.py [--quick] [--figures 9,10,11]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pointbot_runs import figure, switch_lam

from broil.app.pipeline import lp_switch_lam
from broil.envs import pointbot_geometry as geo
from broil.envs.posteriors import POINTBOT
from broil.io import write_json

LAMS = (0.0, 0.04, 0.08, 0.12, 0.16, 0.2, 0.3, 0.4, 0.6, 1.0)
QUICK_LAMS = (0.0, 1.0)
TWO = (geo.OBSTACLE, geo.SECOND_OBSTACLE)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 lams, 3 short epochs each")
    parser.add_argument("--figures", default="9,10,11", help="which of 9, 10, 11")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("results/figures"))
    args = parser.parse_args(argv)
    lams = QUICK_LAMS if args.quick else LAMS
    which = {int(f) for f in args.figures.split(",")}
    common = dict(lams=lams, seed=args.seed, quick=args.quick, out=args.out)

    lp_one, lp_rows, _ = lp_switch_lam(POINTBOT.posterior, 0.95)
    lp_two, _, _ = lp_switch_lam(POINTBOT.posterior, 0.95, obstacles=TWO)
    print(f"exact (LP, discretised arena, alpha 0.95): one obstacle: enters it from lam = "
          f"{lp_one['enters']}, goes through from {lp_one['through']}; two obstacles: "
          f"{lp_two['enters']}, {lp_two['through']}")
    summary = {"lp_switch_lam": lp_one, "lp_switch_lam_two_obstacles": lp_two,
               "lam_grid": list(lams)}
    if 9 in which:
        rows = figure(9, "handcrafted", POINTBOT, "ppo", **common)
        summary["ppo_switch_lam"], summary["ppo"] = switch_lam(rows), rows
    if 10 in which:
        rows = figure(10, "handcrafted", POINTBOT, "vpg", **common)
        summary["vpg_switch_lam"], summary["vpg"] = switch_lam(rows), rows
    if 11 in which:
        rows = figure(11, "two-obstacles", POINTBOT, "vpg", env_id="PointBotTwoObstacles-v0",
                      obstacles=TWO, **common)
        summary["vpg_two_obstacles_switch_lam"], summary["vpg_two_obstacles"] = (
            switch_lam(rows), rows)
    for key in ("ppo_switch_lam", "vpg_switch_lam", "vpg_two_obstacles_switch_lam"):
        if key in summary:
            print(f"{key}: {summary[key]}")
    write_json(args.out / f"fig09_11_switch{'_quick' if args.quick else ''}.json", summary)


if __name__ == "__main__":
    main()
