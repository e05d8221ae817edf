"""Figure 2 of the paper: expected return and CVaR of BROIL-PPO on CartPole over a grid of
alpha and lam (CVaR is a lower bound of the expected return; higher alpha and lower lam
are safer).

    python paper_figures/fig_02_cartpole_grid.py [--quick] [--seeds 0,1,2]

With several seeds each point is the mean over seeds with its 95% t-interval as an error
bar; the rows per (alpha, lam, seed) are saved beside the figure as JSON.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cartpole_runs import train_all

from broil.evaluation import seed_interval
from broil.io import write_json
from broil.plots import save_figure, subplots
from pg import evaluate

ALPHAS, LAMS = (0.5, 0.9, 0.95, 0.99), (0.0, 0.5, 0.9, 1.0)
QUICK_ALPHAS, QUICK_LAMS = (0.5, 0.95), (0.0, 1.0)
MEASURES = ("episode_expected_return", "episode_cvar", "true_return")


def seed_means(rows, alpha: float, lam: float) -> dict:
    """``seed_interval`` of each measure over the rows of one (alpha, lam)."""
    mine = [r for r in rows if r["alpha"] == alpha and r["lam"] == lam]
    return {key: seed_interval([r[key] for r in mine]) for key in MEASURES}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a 2 x 2 grid of short runs")
    parser.add_argument("--seeds", default="0", help="training seeds (default 0)")
    parser.add_argument("--episodes", type=int, default=20,
                        help="evaluation episodes per run (default 20)")
    parser.add_argument("--out", type=Path, default=Path("results/figures"),
                        help="where the figure and its rows go (default results/figures)")
    args = parser.parse_args(argv)
    seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    if not seeds:
        parser.error("--seeds: give at least one training seed")
    alphas, lams = (QUICK_ALPHAS, QUICK_LAMS) if args.quick else (ALPHAS, LAMS)
    jobs = [(a, lam, seed, args.quick) for a in alphas for lam in lams for seed in seeds]
    dirs = train_all(jobs)
    rows = []
    for (alpha, lam, seed, _), path in zip(jobs, dirs, strict=True):
        ev = evaluate(path, episodes=args.episodes)
        rows.append({"alpha": alpha, "lam": lam, "seed": seed}
                    | {key: ev[key] for key in MEASURES})
    for alpha in alphas:
        for lam in lams:
            m = seed_means(rows, alpha, lam)
            print(f"alpha={alpha:g} lam={lam:g}: E {m['episode_expected_return']['mean']:.1f}, "
                  f"CVaR {m['episode_cvar']['mean']:.1f}, true return "
                  f"{m['true_return']['mean']:.1f} (mean over seeds {args.seeds})")
    fig, axes = subplots(1, 2, figsize=(11, 4), sharey=True)
    for i, alpha in enumerate(alphas):
        style = dict(color=f"C{i}", ls=("-", "--", ":", "-.")[i % 4], ms=9 - 2 * (i % 4),
                     capsize=3, label=f"alpha = {alpha:g}")  # lines that coincide stay visible
        for ax, key, marker in ((axes[0], "episode_expected_return", "o"),
                                (axes[1], "episode_cvar", "s")):
            points = [seed_means(rows, alpha, lam)[key] for lam in lams]
            shifted = [lam + 0.012 * (i - 1.5) for lam in lams]  # error bars apart
            ax.errorbar(shifted, [p["mean"] for p in points], marker=marker, **style,
                        yerr=None if len(seeds) == 1 else [p["ci95"] for p in points])
    axes[0].set_title("posterior expected return")
    axes[1].set_title("CVaR_alpha of the return")
    for ax in axes:
        ax.set_xlabel("lam (1 = risk-neutral)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("undiscounted return (evaluation episodes)")
    spread = "" if len(seeds) == 1 else f", mean and 95% interval over seeds {args.seeds}"
    fig.suptitle(f"Figure 2: BROIL-PPO on CartPole{spread}")
    suffix = ("" if seeds == [0] else "_s" + "-".join(map(str, seeds))) + (
        "_quick" if args.quick else "")
    path = save_figure(fig, args.out / f"fig02_cartpole_grid{suffix}.png")
    write_json(path.with_suffix(".json"), rows, compact=True)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
