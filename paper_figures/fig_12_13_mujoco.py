"""Figures 12 and 13 of the paper: BROIL-PPO on HalfCheetah-v5 (12) and Ant-v5 (13) under
the forward / backward reward posterior (``broil.envs.posteriors.LOCOMOTION_WEIGHTS``: the
mean prefers running backwards, CVaR forwards): true return and CVaR across alpha for
each lam, mean and spread over seeds, from a resumable sweep (``pg.sweep``).

    python paper_figures/fig_12_13_mujoco.py [--quick] [--figures 12,13] [--backend ray]
        [--agents-per-process 4] [--env-backend direct-mujoco] [--export DIR]
    python paper_figures/fig_12_13_mujoco.py --figures 12 --from-results DIR
    python paper_figures/fig_12_13_mujoco.py --figures 12,13 --tables paper_figures/sweeps

``--export DIR`` copies what is small of each sweep (``sweep.json``, each run's
``result.json`` and ``metrics.csv``; not checkpoints or policies) to ``DIR/fig12`` /
``DIR/fig13``, to commit; ``--from-results DIR`` draws the figures from such a copy (or a
sweep folder) without training. ``--tables DIR`` prints each figure's tables from such a
copy (true return and CVaR: mean +- sample sd and the 95% t-interval over seeds) and its
claims table (the paper's claim, our number, the verdict), and draws the learning curves
from the runs' ``metrics.csv``: what docs/mujoco.md shows, recomputed.

Full settings are the paper's: PPO, (64, 64), 200 epochs of 4,000 steps, 80 policy and
80 value updates, 3 seeds, alpha in (0, 0.3, 0.5, 0.8, 0.9, 0.95, 0.99), lam in
(0, 0.12, 0.2) for HalfCheetah and (0, 0.2, 0.5) for Ant. ``--quick``: 1 seed, 3 epochs of
2,000 steps, episodes cut at 200 steps (minutes in all).
"""

from __future__ import annotations

import argparse
import csv
import shutil
from pathlib import Path

import numpy as np
from claims import verdict
from scipy import stats

from broil.evaluation import seed_interval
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
    parser.add_argument("--tables", type=Path, default=None, metavar="DIR",
                        help="print the tables and claims of DIR/figN and draw its learning "
                             "curves into --out, no training")
    parser.add_argument("--out", type=Path, default=Path("results/figures"))
    args = parser.parse_args(argv)
    for number in sorted(int(f) for f in args.figures.split(",")):
        if args.tables is not None:
            print(tables(number, args.tables / f"fig{number}"))
            print(f"wrote {learning_curves(number, args.tables / f'fig{number}', args.out)}")
            continue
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


def seed_rows(folder: Path) -> list[dict]:
    """The ``result.json`` rows (one per run) of an exported sweep; ``ValueError`` when
    there are none."""
    rows = [read_json(path, "sweep result row", "export the sweep again (--export)")
            for path in sorted(Path(folder).glob("*/result.json"))]
    if not rows:
        raise ValueError(f"{folder} holds no */result.json: nothing to tabulate")
    return rows


def _cell(values, digits: int = 0) -> str:
    """mean +- sample sd [95% t-interval] (n)."""
    s = seed_interval(values)
    if s["sd"] is None:
        return f"{s['mean']:,.{digits}f} (1)"
    lo, hi = s["mean"] - s["ci95"], s["mean"] + s["ci95"]
    return (f"{s['mean']:,.{digits}f} +- {s['sd']:,.{digits}f} [{lo:,.{digits}f}, "
            f"{hi:,.{digits}f}] ({len(values)})")


def tables(number: int, folder: Path) -> str:
    """Figure ``number``'s tables from the exported runs in ``folder``: true return and
    posterior CVaR per (alpha, lam) over seeds, and the claims table (``claims``)."""
    rows = seed_rows(folder)
    lams = FIGURES[number][2]
    by = {}
    for r in rows:
        by.setdefault((r["alpha"], r["lam"]), []).append(r)
    alphas = sorted({a for a, _ in by})
    lines = []
    for key, title in (("true_return", "True return (10 evaluation episodes per run)"),
                       ("episode_cvar", "Posterior CVaR_alpha (undiscounted episode sums)")):
        lines += [f"{title}: mean +- sample sd [95% t-interval] (seeds):", "",
                  "| alpha \\\\ lam | " + " | ".join(f"{lam:g}" for lam in lams) + " |",
                  "|---|" + "---:|" * len(lams)]
        for alpha in alphas:
            lines.append(f"| {alpha:g} | " + " | ".join(
                _cell([r[key] for r in by[(alpha, lam)]]) if (alpha, lam) in by else "-"
                for lam in lams) + " |")
        lines.append("")
    lines += ["The paper's claims (section 6.4-6.5, qualitative: it gives no numbers) against "
              "these runs; p is Welch's two-sample t-test over seeds:", "",
              "| the paper says | here | verdict |", "|---|---|---|"]
    lines += [f"| {c['claim']} | {c['ours']} | {c['verdict']} |" for c in claims(rows, lams)]
    return "\n".join(lines)


def _true_returns(rows, alpha, lam) -> np.ndarray:
    return np.array([r["true_return"] for r in rows if r["alpha"] == alpha
                     and r["lam"] == lam])


def _welch(a, b) -> float:
    """One-sided p-value of mean(a) > mean(b) (Welch); nan with fewer than 2 seeds."""
    if len(a) < 2 or len(b) < 2:
        return float("nan")
    return float(stats.ttest_ind(a, b, equal_var=False, alternative="greater").pvalue)


def claims(rows: list[dict], lams) -> list[dict]:
    """The paper's four claims on Figures 12-13 (section 6.4-6.5), each checked on the
    runs' true returns: ``{"claim", "ours", "verdict"}``. Low alpha runs backwards (every
    run at alpha <= 0.5 has a negative true return); alpha 0.8 or 0.9 is best at each lam;
    alpha 0.99 is below the best of 0.8-0.95 at each lam (settled where p < 0.05); the
    true return falls with lam at each alpha >= 0.8."""
    out = []
    low = [(a, lam) for a in (0.0, 0.3, 0.5) for lam in lams]
    negative = [(a, lam) for a, lam in low if np.all(_true_returns(rows, a, lam) < 0)]
    out.append({"claim": "low alpha (0-0.5) runs backwards",
                "ours": f"every seed negative at {len(negative)} of {len(low)} (alpha, lam); "
                        + (", ".join(f"not at ({a:g}, {lam:g})" for a, lam in low
                                     if (a, lam) not in negative) or "all"),
                "verdict": verdict(len(negative), len(low))})
    alphas = sorted({r["alpha"] for r in rows})
    best, parts = 0, []
    for lam in lams:
        means = {a: _true_returns(rows, a, lam).mean() for a in alphas}
        top = max(means, key=means.get)
        best += top in (0.8, 0.9)
        parts.append(f"lam {lam:g}: {top:g} ({means[top]:,.0f})")
    out.append({"claim": "alpha 0.8 and 0.9 do well, extreme alphas poorly",
                "ours": "best alpha by mean: " + "; ".join(parts),
                "verdict": verdict(best, len(lams))})
    below, settled, parts = 0, 0, []
    for lam in lams:
        means = {a: _true_returns(rows, a, lam).mean() for a in (0.8, 0.9, 0.95)}
        top = max(means, key=means.get)
        p = _welch(_true_returns(rows, top, lam), _true_returns(rows, 0.99, lam))
        mean = _true_returns(rows, 0.99, lam).mean()
        below += mean < means[top]
        settled += mean < means[top] and p < 0.05
        parts.append(f"lam {lam:g}: {mean:,.0f} against {top:g}'s {means[top]:,.0f} "
                     f"(p = {p:.2f})")
    out.append({"claim": "alpha 0.99 performs poorly",
                "ours": "; ".join(parts) + f": below by mean at {below} of {len(lams)} lams, "
                        f"settled (p < 0.05) at {settled}",
                "verdict": verdict(settled, len(lams))})
    falling, parts = [], []
    for alpha in (0.8, 0.9, 0.95, 0.99):
        means = [_true_returns(rows, alpha, lam).mean() for lam in lams]
        if np.all(np.diff(means) < 0):
            falling.append(f"{alpha:g}")
        parts.append(f"alpha {alpha:g}: " + " / ".join(f"{m:,.0f}" for m in means))
    out.append({"claim": "higher lam is worse (the forward runners, alpha >= 0.8)",
                "ours": "true return at lam " + " / ".join(f"{lam:g}" for lam in lams) + ": "
                        + "; ".join(parts) + ": falls with lam at alpha "
                        + (", ".join(falling) or "none"),
                "verdict": verdict(len(falling), 4)})
    return out


def learning_curves(number: int, folder: Path, out: Path) -> Path:
    """The true return of the last epoch's episodes against the epoch, mean over seeds
    per alpha, one panel per lam, from the runs' ``metrics.csv``."""
    lams = FIGURES[number][2]
    curves: dict = {}
    for result in sorted(Path(folder).glob("*/result.json")):
        row = read_json(result, "sweep result row")
        with open(result.parent / "metrics.csv", newline="") as fh:
            returns = [float(r["true_return"]) for r in csv.DictReader(fh)]
        curves.setdefault((row["alpha"], row["lam"]), []).append(returns)
    fig, axes = subplots(1, len(lams), figsize=(4.2 * len(lams), 3.4), squeeze=False,
                         sharey=True)
    for ax, lam in zip(axes[0], lams, strict=True):
        for i, alpha in enumerate(sorted({a for a, _ in curves})):
            runs = curves.get((alpha, lam), [])
            if runs:
                length = min(map(len, runs))
                mean = np.mean([r[:length] for r in runs], axis=0)
                ax.plot(np.arange(1, length + 1), mean, color=f"C{i}", lw=1,
                        label=f"alpha {alpha:g} ({len(runs)})")
        ax.set_title(f"lam = {lam:g}", fontsize=9)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("true return (epoch's episodes)")
    axes[0][-1].legend(fontsize=7)
    fig.suptitle(f"Figure {number}: learning curves, mean over seeds", fontsize=10)
    fig.tight_layout()
    env = FIGURES[number][0]
    return save_figure(fig, out / f"fig{number}_{env.split('-')[0].lower()}_curves.png")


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
    fig.suptitle(f"Figure {number}: BROIL-PPO on {env}, {epochs} epochs, mean +- sample sd over "
                 f"{seeds} seed(s) per setting" + (" (quick)" if "quick" in suffix else ""))
    stem = out / f"fig{number}_{env.split('-')[0].lower()}{suffix}"
    save_figure(fig, stem.with_suffix(".png"))
    write_json(stem.with_suffix(".json"), rows, compact=True)
    print(f"wrote {stem}.png")


if __name__ == "__main__":
    main()
