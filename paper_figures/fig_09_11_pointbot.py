"""Figures 9, 10 and 11 of the paper: BROIL-PPO (9) and BROIL-VPG (10) on PointBot with the
hand-crafted collision-cost posterior (section 6.3.3: cost 20 / 10 / 0 / -10 / -100 with
probabilities 0.4 / 0.3 / 0.2 / 0.05 / 0.05, mean 5.5), alpha = 0.95, over lam; Figure 11:
VPG with a second obstacle. Each: 5 trajectories per lam, and true return / CVaR against
lam. Also the exact answer: the lam at which the LP's optimal policy on the discretised
arena starts to go through the obstacle, against the lam at which PPO and VPG switch.

    python paper_figures/fig_09_11_pointbot.py [--quick] [--figures 9,10,11] [--seeds 0,1,2]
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
    parser.add_argument("--seeds", default="0",
                        help="training seeds, comma-separated (default 0); with several the "
                             "curves are means with 95%% intervals, the switch is per seed")
    parser.add_argument("--out", type=Path, default=Path("results/figures"))
    args = parser.parse_args(argv)
    lams = QUICK_LAMS if args.quick else LAMS
    which = {int(f) for f in args.figures.split(",")}
    seeds = tuple(int(x) for x in args.seeds.split(",") if x.strip())
    common = dict(lams=lams, seeds=seeds, quick=args.quick, out=args.out)

    lp_one, lp_rows, _ = lp_switch_lam(POINTBOT.posterior, 0.95)
    lp_two, _, _ = lp_switch_lam(POINTBOT.posterior, 0.95, obstacles=TWO)
    print(f"exact (LP, discretised arena, alpha 0.95): one obstacle: enters it from lam = "
          f"{lp_one['enters']}, goes through from {lp_one['through']}; two obstacles: "
          f"{lp_two['enters']}, {lp_two['through']}")
    summary = {"lp_switch_lam": lp_one, "lp_switch_lam_two_obstacles": lp_two,
               "lam_grid": list(lams)}
    runs = {9: ("ppo", "handcrafted", {}), 10: ("vpg", "handcrafted", {}),
            11: ("vpg_two_obstacles", "two-obstacles",
                 {"env_id": "PointBotTwoObstacles-v0", "obstacles": TWO})}
    for number, (key, tag, extra) in runs.items():
        if number in which:
            rows = figure(number, tag, POINTBOT, key[:3], **common, **extra)
            summary[f"{key}_switch_lam"] = [switch_lam([r for r in rows if r["seed"] == s])
                                            for s in seeds]
            summary[key] = rows
            print(f"{key}_switch_lam (per seed): {summary[f'{key}_switch_lam']}")
    write_json(args.out / f"fig09_11_switch{'_quick' if args.quick else ''}.json", summary)


if __name__ == "__main__":
    main()
