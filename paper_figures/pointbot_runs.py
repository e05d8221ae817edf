"""Shared by Figures 7-11: BROIL policies on the continuous PointBot, one run directory per
(tag, algo, alpha, lam, seed) under results/pointbot/e{epochs}/, trained in parallel processes,
reused when done and resumed from the checkpoint when a run was interrupted; then 5
trajectories of each policy over the arena and its true return / CVaR against lam."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from broil.app.pipeline import plot_trajectories, rollouts, summarize_rollouts, train_pointbot
from broil.envs import pointbot_geometry as geo
from broil.evaluation import seed_interval
from broil.io import write_json
from broil.plots import save_figure
from broil.processes import worker_pool

ROOT = Path("results/pointbot")
#: the full runs' budget per algorithm, in epochs of 4,000 steps (the paper gives none for
#: PointBot): at 60, PPO's runs were still improving their objective and 1-5% of the
#: range from the reference; at 150 the gaps halve and each seed keeps its route at the
#: risk-averse lams (docs/pg-vs-references.md). VPG too: at 60 epochs Figures 10 and 11's
#: runs were within 2% of the reference at 8 and 4 of 30 settings, at 150 at 17 and 15.
EPOCHS = {"ppo": 150, "vpg": 150}


def settings(quick: bool, algo: str) -> dict:
    return dict(epochs=3, steps_per_epoch=1000) if quick else dict(epochs=EPOCHS[algo])


def run_dir(tag, algo, alpha, lam, seed, quick) -> Path:
    """The run's folder; the full runs' folders carry their budget (``EPOCHS``)."""
    return (ROOT / ("quick" if quick else f"e{EPOCHS[algo]}")
            / f"{tag}-{algo}-a{alpha:g}-l{lam:g}-s{seed}")


def _train_one(job) -> str:
    tag, spec, env_id, algo, alpha, lam, seed, quick = job
    out = run_dir(tag, algo, alpha, lam, seed, quick)
    train_pointbot(spec, out, algo, alpha, lam, seed, env_id=env_id,
                   **settings(quick, algo))
    return str(out)


def train_all(jobs, workers: int | None = None) -> None:
    workers = workers or os.cpu_count() or 1
    todo = [j for j in jobs if not (run_dir(j[0], *j[3:]) / "policy.pt").exists()]
    if todo:
        print(f"training {len(todo)} PointBot runs on {workers} processes ...", flush=True)
        with worker_pool(workers) as pool:
            for i, path in enumerate(pool.map(_train_one, todo), 1):
                print(f"  [{i}/{len(todo)}] {path}", flush=True)


def figure(number: int, tag: str, spec, algo: str, lams, alpha: float = 0.95, seeds=(0,),
           quick: bool = False, env_id: str = "PointBot-v0", obstacles=(geo.OBSTACLE,),
           out=Path("results/figures"), episodes: int = 20) -> list[dict]:
    """Train (or reuse) one policy per lam and seed, plot 5 trajectories of the first
    seed's at each lam and the true return / E / CVaR against lam (mean over the seeds,
    with the 95% t-interval where there are several); returns one summary row per (lam,
    seed), also written beside the figure as JSON."""
    seeds = tuple(seeds)
    train_all([(tag, spec, env_id, algo, alpha, lam, seed, quick)
               for seed in seeds for lam in lams])
    rows, trajectories = [], []
    for seed in seeds:
        for lam in lams:
            eps = rollouts(run_dir(tag, algo, alpha, lam, seed, quick), spec, episodes,
                           env_id=env_id)
            rows.append({"lam": lam, "seed": seed}
                        | summarize_rollouts(eps, spec.posterior, alpha, lam))
            if seed == seeds[0]:
                trajectories.append(eps[:5])
            r = rows[-1]
            print(f"Figure {number} {algo} lam={lam:g} seed {seed}: true return "
                  f"{r['true_return']:.0f}, E {r['episode_expected_return']:.0f}, CVaR "
                  f"{r['episode_cvar']:.0f}, {r['through']:.0%} of episodes through the "
                  f"obstacle, {r['steps_inside']:.1f} steps inside", flush=True)
    first = [r for r in rows if r["seed"] == seeds[0]]
    n = len(lams)
    cols = min(n, 4)
    n_rows = int(np.ceil(n / cols)) + 1
    fig = Figure(figsize=(3.4 * cols, 2.5 * n_rows))
    for i, (r, eps) in enumerate(zip(first, trajectories, strict=True)):
        ax = fig.add_subplot(n_rows, cols, i + 1)
        plot_trajectories(ax, eps, obstacles,
                          title=f"lam = {r['lam']:g}: {r['through']:.0%} through, "
                                f"{r['steps_inside']:.1f} steps inside")
    ax = fig.add_subplot(n_rows, 1, n_rows)
    for key, style, label in (("true_return", "o-", "true return (collision cost -100)"),
                              ("episode_expected_return", "^--", "posterior E[return]"),
                              ("episode_cvar", "s-", f"CVaR_{alpha:g}")):
        spread = [seed_interval([r[key] for r in rows if r["lam"] == lam]) for lam in lams]
        ax.errorbar(lams, [s["mean"] for s in spread], fmt=style, capsize=3,
                    yerr=None if len(seeds) < 2 else [s["ci95"] for s in spread],
                    label=label, **({"lw": 4, "alpha": 0.4} if key == "true_return" else {}))
    ax.set_xlabel("lam (1 = risk-neutral)")
    ax.set_ylabel("undiscounted return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    over = (f"mean and 95% interval over seeds {', '.join(map(str, seeds))}" if len(seeds) > 1
            else f"seed {seeds[0]}")
    fig.suptitle(f"Figure {number}: BROIL-{algo.upper()} on {env_id}, posterior "
                 f"{spec.name!r}, alpha = {alpha:g}; {over}", fontsize=10)
    fig.tight_layout()
    seeds_tag = "" if seeds == (0,) else "_s" + "-".join(map(str, seeds))
    stem = out / f"fig{number:02d}_pointbot_{tag}_{algo}{seeds_tag}{'_quick' if quick else ''}"
    save_figure(fig, stem.with_suffix(".png"))
    write_json(stem.with_suffix(".json"), rows, compact=True)
    print(f"wrote {stem}.png")
    return rows


def switch_lam(rows, threshold: float = 0.5):
    """The smallest lam of the grid from which on every policy goes through an obstacle
    in more than half its episodes (None if the largest lam's policy does not); the rows
    of one seed."""
    switch = None
    for r in sorted(rows, key=lambda r: r["lam"], reverse=True):
        if r["through"] <= threshold:
            break
        switch = r["lam"]
    return switch
