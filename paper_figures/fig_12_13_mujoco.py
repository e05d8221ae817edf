"""Figures 12 and 13 of the paper: BROIL-PPO on HalfCheetah-v5 (12) and Ant-v5 (13) under
the forward / backward reward posterior (``broil.envs.wrappers.LOCOMOTION_WEIGHTS``: the
mean prefers running backwards, CVaR forwards): true return and CVaR across alpha for
each lam, mean and spread over seeds, from a resumable sweep (``pg.sweep``).

    python paper_figures/fig_12_13_mujoco.py [--quick] [--figures 12,13] [--backend ray]

Full settings are the paper's: PPO, (64, 64), 200 epochs of 4,000 steps, 80 policy and
80 value updates, 3 seeds, alpha in (0, 0.3, 0.5, 0.8, 0.9, 0.95, 0.99), lam in
(0, 0.12, 0.2) for HalfCheetah and (0, 0.2, 0.5) for Ant. ``--quick``: 1 seed, 3 epochs of
2,000 steps, episodes cut at 200 steps (minutes in all).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from broil.io import write_json
from broil.plots import save_figure, subplots
from pg.sweep import SweepSpec, aggregate, sweep

ALPHAS = (0.0, 0.3, 0.5, 0.8, 0.9, 0.95, 0.99)
FIGURES = {12: ("HalfCheetah-v5", "cheetah", (0.0, 0.12, 0.2)),
           13: ("Ant-v5", "ant", (0.0, 0.2, 0.5))}
FULL = {"epochs": 200, "steps_per_epoch": 4000, "normalize_obs": True}
QUICK = {"epochs": 3, "steps_per_epoch": 2000, "normalize_obs": True,
         "max_episode_steps": 200}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny runs, one seed")
    parser.add_argument("--figures", default="12,13")
    parser.add_argument("--seeds", type=int, default=None, help="default 3 (1 with --quick)")
    parser.add_argument("--epochs", type=int, default=None,
                        help="override the full setting's 200 epochs (a shorter study)")
    parser.add_argument("--backend", default="local", choices=["local", "ray"])
    parser.add_argument("--address", default=None, help="Ray cluster address")
    parser.add_argument("--out", type=Path, default=Path("results/figures"))
    args = parser.parse_args(argv)
    seeds = args.seeds or (1 if args.quick else 3)
    for number in sorted(int(f) for f in args.figures.split(",")):
        env, posterior, lams = FIGURES[number]
        config = dict(QUICK if args.quick else FULL)
        tag = "-quick" if args.quick else ""
        if args.epochs is not None:
            config["epochs"], tag = args.epochs, f"{tag}-e{args.epochs}"
        spec = SweepSpec(env=env, posterior=posterior, alphas=ALPHAS, lams=lams, seeds=seeds,
                         config=config, eval_episodes=2 if args.quick else 10)
        root = Path("results/sweeps") / f"fig{number}-{posterior}{tag}"
        rows = aggregate(sweep(spec, root, backend=args.backend, address=args.address))
        plot(number, env, rows, lams, args.out, seeds, config["epochs"],
             tag.replace("-", "_"))


def plot(number, env, rows, lams, out, seeds, epochs, suffix):
    fig, axes = subplots(1, 2, figsize=(11, 4))
    for i, lam in enumerate(lams):
        sel = [r for r in rows if r["lam"] == lam]
        alphas = np.array([r["alpha"] for r in sel])
        for ax, key in zip(axes, ("true_return", "episode_cvar"), strict=True):
            mean = np.array([r[key] for r in sel])
            std = np.array([r[key + "_std"] for r in sel])
            ax.plot(alphas, mean, "o-", color=f"C{i}", label=f"lam = {lam:g}")
            ax.fill_between(alphas, mean - std, mean + std, color=f"C{i}", alpha=0.2)
    axes[0].set_title("true return (environment reward)")
    axes[1].set_title("CVaR_alpha of the posterior return")
    for ax in axes:
        ax.set_xlabel("alpha (higher = more risk-averse)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Figure {number}: BROIL-PPO on {env}, {epochs} epochs, mean +- std over "
                 f"{seeds} seed(s)" + (" (quick)" if "quick" in suffix else ""))
    stem = out / f"fig{number}_{env.split('-')[0].lower()}{suffix}"
    save_figure(fig, stem.with_suffix(".png"))
    write_json(stem.with_suffix(".json"), rows)
    print(f"wrote {stem}.png")


if __name__ == "__main__":
    main()
