"""Figures 12 and 13 of the paper: BROIL-PPO on HalfCheetah-v5 (12) and Ant-v5 (13) under
the forward / backward reward posterior (``broil.envs.posteriors.LOCOMOTION_WEIGHTS``: the
mean prefers running backwards, CVaR forwards): true return and CVaR across alpha for
each lam, mean and spread over seeds, from a resumable sweep (``pg.sweep``).

    python paper_figures/fig_12_13_mujoco.py [--quick] [--figures 12,13] [--backend ray]
        [--agents-per-process 4] [--env-backend direct-mujoco] [--export DIR]
    python paper_figures/fig_12_13_mujoco.py --figures 12 --from-results DIR

``--export DIR`` copies what is small of each sweep (``sweep.json``, each run's
``result.json`` and ``metrics.csv``; not checkpoints or policies) to ``DIR/fig12`` /
``DIR/fig13``, to commit; ``--from-results DIR`` draws the figures from such a copy (or a
sweep folder) without training.

Full settings are the paper's: PPO, (64, 64), 200 epochs of 4,000 steps, 80 policy and
80 value updates, 3 seeds, alpha in (0, 0.3, 0.5, 0.8, 0.9, 0.95, 0.99), lam in
(0, 0.12, 0.2) for HalfCheetah and (0, 0.2, 0.5) for Ant. ``--quick``: 1 seed, 3 epochs of
2,000 steps, episodes cut at 200 steps (minutes in all).
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np

from broil.io import read_json, write_json
from broil.plots import save_figure, subplots
from pg.config import DIRECT_MUJOCO_ENVS, ENV_BACKENDS
from pg.sweep import AGENTS_PER_PROCESS, SweepSpec, aggregate, sweep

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
    parser.add_argument("--agents-per-process", type=int, default=AGENTS_PER_PROCESS,
                        help="runs trained as one batch per process (pg.train_batch; default "
                             "%(default)s)")
    parser.add_argument("--env-backend", default="gymnasium", choices=ENV_BACKENDS,
                        help="how the environments are stepped (direct-mujoco: the same "
                             "steps of HalfCheetah-v5 and Ant-v5, faster; default "
                             "%(default)s)")
    parser.add_argument("--export", type=Path, default=None,
                        help="copy each sweep's small results to DIR/figN (to commit)")
    parser.add_argument("--from-results", type=Path, default=None,
                        help="draw from DIR/figN (an --export copy or sweep folder), no "
                             "training")
    parser.add_argument("--out", type=Path, default=Path("results/figures"))
    args = parser.parse_args(argv)
    for number in sorted(int(f) for f in args.figures.split(",")):
        if args.from_results is not None:
            from_results(number, args.from_results / f"fig{number}", args.out)
            continue
        seeds = args.seeds or (1 if args.quick else 3)
        env, posterior, lams = FIGURES[number]
        config = dict(QUICK if args.quick else FULL)
        tag = "-quick" if args.quick else ""
        if args.epochs is not None:
            config["epochs"], tag = args.epochs, f"{tag}-e{args.epochs}"
        if args.env_backend != "gymnasium" and env in DIRECT_MUJOCO_ENVS:
            config["env_backend"] = args.env_backend  # the same runs, stepped faster
        spec = SweepSpec(env=env, posterior=posterior, alphas=ALPHAS, lams=lams, seeds=seeds,
                         config=config, eval_episodes=2 if args.quick else 10)
        root = Path("results/sweeps") / f"fig{number}-{posterior}{tag}"
        rows = aggregate(sweep(spec, root, backend=args.backend, address=args.address,
                               agents_per_process=args.agents_per_process))
        plot(number, env, rows, lams, args.out, seeds, config["epochs"],
             tag.replace("-", "_"))
        if args.export is not None:
            export(root, args.export / f"fig{number}")


SMALL_FILES = ("result.json", "metrics.csv")


def export(root: Path, target: Path) -> None:
    """Copy ``sweep.json`` and each finished run's ``SMALL_FILES`` from a sweep folder (a
    sweep still running exports the runs it has finished; call it again later)."""
    target.mkdir(parents=True, exist_ok=True)
    shutil.copy2(root / "sweep.json", target / "sweep.json")
    for run in sorted(p for p in root.iterdir() if p.is_dir()):
        if not (run / "result.json").exists():
            continue
        for name in SMALL_FILES:
            if (run / name).exists():
                (target / run.name).mkdir(exist_ok=True)
                shutil.copy2(run / name, target / run.name / name)
    print(f"exported {root} -> {target}")


def from_results(number: int, folder: Path, out: Path) -> None:
    """Figure ``number`` from the ``result.json`` rows of an exported sweep (or a sweep
    folder); ``ValueError`` when there are none or the settings are unreadable."""
    settings = read_json(folder / "sweep.json", "sweep settings",
                         "export the sweep again (--export)")
    rows = [read_json(path, "sweep result row", "export the sweep again (--export)")
            for path in sorted(folder.glob("*/result.json"))]
    if not rows:
        raise ValueError(f"{folder} holds no */result.json: nothing to draw")
    env, lams = settings["env"], tuple(settings["lams"])
    aggregated = aggregate(rows)
    counts = sorted({r["seeds"] for r in aggregated})  # a sweep exported part way: uneven
    seeds = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    plot(number, env, aggregated, lams, out, seeds, settings["config"]["epochs"],
         f"_e{settings['config']['epochs']}_from_results")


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
                 f"{seeds} seed(s) per setting" + (" (quick)" if "quick" in suffix else ""))
    stem = out / f"fig{number}_{env.split('-')[0].lower()}{suffix}"
    save_figure(fig, stem.with_suffix(".png"))
    write_json(stem.with_suffix(".json"), rows)
    print(f"wrote {stem}.png")


if __name__ == "__main__":
    main()
