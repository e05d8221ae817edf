"""Figure 1 of the paper: distribution of the cart position under BROIL-PPO policies,
alpha = 0.95 and lam = 0.1, 0.5, 1 (the cart stays left of x = 0 more as lam decreases).

    python paper_figures/fig_01_cartpole_positions.py [--quick]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from cartpole_runs import train_all

from broil.plots import save_figure, subplots
from pg import evaluate

LAMS = (0.1, 0.5, 1.0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="8 short epochs per run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("results/figures"))
    args = parser.parse_args(argv)
    dirs = train_all([(0.95, lam, args.seed, args.quick) for lam in LAMS])
    fig, ax = subplots(figsize=(7, 4))
    bins = np.linspace(-2.4, 2.4, 49)
    for lam, path in zip(LAMS, dirs, strict=True):
        ev = evaluate(path, episodes=args.episodes, record_obs=True)
        x = ev["observations"][:, 0]
        left = float(np.mean(x < 0))
        ax.hist(x, bins=bins, density=True, histtype="step", lw=2,
                label=f"lam = {lam:g} ({left:.0%} of steps left; "
                      f"E {ev['episode_expected_return']:.0f}, CVaR {ev['episode_cvar']:.0f})")
        print(f"lam={lam:g}: {left:.1%} of steps at x < 0, true return {ev['true_return']:.1f}, "
              f"E {ev['episode_expected_return']:.1f}, CVaR {ev['episode_cvar']:.1f}")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("cart position x (reward 1 left; right 2 w.p. 0.95, -2 w.p. 0.05)")
    ax.set_ylabel("density")
    ax.set_title("Figure 1: cart position under BROIL-PPO, alpha = 0.95")
    ax.legend(fontsize=8)
    suffix = "_quick" if args.quick else ""
    path = save_figure(fig, args.out / f"fig01_cartpole_positions{suffix}.png")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
