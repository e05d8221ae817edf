"""Figure 1 of the paper: distribution of the cart position under BROIL-PPO policies,
alpha = 0.95 and lam = 0.1, 0.5, 1 (the cart stays left of x = 0 more as lam decreases).

    python paper_figures/fig_01_cartpole_positions.py [--quick] [--seeds 0,1,2]

With several seeds the histograms pool every seed's steps and the legend gives the fraction
of steps left of x = 0 as the mean over seeds with its 95% t-interval; the rows per (lam,
seed) are saved beside the figure as JSON.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from cartpole_runs import train_all

from broil.evaluation import seed_interval
from broil.io import write_json
from broil.plots import save_figure, subplots
from pg import evaluate

LAMS = (0.1, 0.5, 1.0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="8 short epochs per run")
    parser.add_argument("--seeds", default="0", help="training seeds (default 0)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("results/figures"))
    args = parser.parse_args(argv)
    seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    jobs = [(0.95, lam, seed, args.quick) for lam in LAMS for seed in seeds]
    dirs = dict(zip(jobs, train_all(jobs), strict=True))
    fig, ax = subplots(figsize=(7, 4))
    bins = np.linspace(-2.4, 2.4, 49)
    rows = []
    for lam in LAMS:
        positions = []
        for seed in seeds:
            ev = evaluate(dirs[(0.95, lam, seed, args.quick)], episodes=args.episodes,
                          record_obs=True)
            positions.append(ev["observations"][:, 0])
            rows.append({"lam": lam, "seed": seed, "left": float(np.mean(positions[-1] < 0)),
                         **{k: ev[k] for k in ("true_return", "episode_expected_return",
                                               "episode_cvar")}})
        mine = [r for r in rows if r["lam"] == lam]
        left = seed_interval([r["left"] for r in mine])
        spread = "" if left["ci95"] is None else f" +- {left['ci95']:.0%}"
        means = {k: np.mean([r[k] for r in mine]) for k in mine[0] if k not in ("lam", "seed")}
        ax.hist(np.concatenate(positions), bins=bins, density=True, histtype="step", lw=2,
                label=f"lam = {lam:g} ({left['mean']:.0%}{spread} of steps left; "
                      f"E {means['episode_expected_return']:.0f}, CVaR "
                      f"{means['episode_cvar']:.0f})")
        print(f"lam={lam:g}: {left['mean']:.1%}{spread} of steps at x < 0, true return "
              f"{means['true_return']:.1f}, E {means['episode_expected_return']:.1f}, CVaR "
              f"{means['episode_cvar']:.1f} (mean over seeds {args.seeds})")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("cart position x (reward 1 left; right 2 w.p. 0.95, -2 w.p. 0.05)")
    ax.set_ylabel("density")
    ax.set_title(f"Figure 1: cart position under BROIL-PPO, alpha = 0.95, seeds {args.seeds}")
    ax.legend(fontsize=8)
    suffix = ("" if seeds == [0] else "_s" + "-".join(map(str, seeds))) + (
        "_quick" if args.quick else "")
    path = save_figure(fig, args.out / f"fig01_cartpole_positions{suffix}.png")
    write_json(path.with_suffix(".json"), rows, compact=True)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
