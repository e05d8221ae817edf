"""Figure 2 of the paper: expected return and CVaR of BROIL-PPO on CartPole over a grid of
alpha and lam (CVaR is a lower bound of the expected return; higher alpha and lower lam
are safer).

    python paper_figures/fig_02_cartpole_grid.py [--quick]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cartpole_runs import train_all

from broil.io import write_json
from broil.plots import save_figure, subplots
from pg import evaluate

ALPHAS, LAMS = (0.5, 0.9, 0.95, 0.99), (0.0, 0.5, 0.9, 1.0)
QUICK_ALPHAS, QUICK_LAMS = (0.5, 0.95), (0.0, 1.0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a 2 x 2 grid of short runs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("results/figures"))
    args = parser.parse_args(argv)
    alphas, lams = (QUICK_ALPHAS, QUICK_LAMS) if args.quick else (ALPHAS, LAMS)
    jobs = [(a, lam, args.seed, args.quick) for a in alphas for lam in lams]
    dirs = train_all(jobs)
    rows = []
    for (alpha, lam, *_), path in zip(jobs, dirs, strict=True):
        ev = evaluate(path, episodes=args.episodes)
        rows.append({"alpha": alpha, "lam": lam, "true_return": ev["true_return"]}
                    | {key: ev[key] for key in ("episode_expected_return", "episode_cvar")})
        print(f"alpha={alpha:g} lam={lam:g}: E {ev['episode_expected_return']:.1f}, "
              f"CVaR {ev['episode_cvar']:.1f}, true return {ev['true_return']:.1f}")
    fig, axes = subplots(1, 2, figsize=(11, 4), sharey=True)
    for i, alpha in enumerate(alphas):
        sel = [r for r in rows if r["alpha"] == alpha]
        style = dict(color=f"C{i}", ls=("-", "--", ":", "-.")[i % 4], ms=9 - 2 * (i % 4),
                     label=f"alpha = {alpha:g}")  # lines that coincide stay visible
        axes[0].plot([r["lam"] for r in sel], [r["episode_expected_return"] for r in sel],
                     marker="o", **style)
        axes[1].plot([r["lam"] for r in sel], [r["episode_cvar"] for r in sel], marker="s", **style)
    axes[0].set_title("posterior expected return")
    axes[1].set_title("CVaR_alpha of the return")
    for ax in axes:
        ax.set_xlabel("lam (1 = risk-neutral)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("undiscounted return (evaluation episodes)")
    fig.suptitle("Figure 2: BROIL-PPO on CartPole")
    suffix = "_quick" if args.quick else ""
    path = save_figure(fig, args.out / f"fig02_cartpole_grid{suffix}.png")
    write_json(args.out / f"fig02_cartpole_grid{suffix}.json", rows)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
