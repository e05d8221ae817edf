"""Active B-REX on PointBot: every acquisition against random, over 3 seeds.

Runs the active rounds of ``broil pipeline --active`` (``broil.app.active_pointbot``) for
each acquisition and seed at its defaults, and, for information gain and random, with
B-REX's confidence in the answers at 1 as well as the default 10. Writes
``OUT/active_pointbot.json`` (one record per run: per round the queries, the mass on the
straight route and each lam's regret) and ``OUT/active_pointbot.png`` (the regret summed
over the lams and the mass against the queries: the median over seeds and their range). Resumable: a
finished run's folder under ``--work`` is reused.

    python paper_figures/active_pointbot.py --out docs/active      # about 4 minutes
    python paper_figures/active_pointbot.py --report docs/active   # the table, from the file
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from broil.active import ACQUISITIONS
from broil.app.active_pointbot import ROUNDS, arena_demonstrations, run_active
from broil.app.pipeline import ACTIVE_REGRET_TOL
from broil.app.pipeline_settings import PipelineConfig
from broil.io import read_json, write_json
from broil.plots import save_figure, subplots

RESULTS = "active_pointbot.json"
FIGURE = "active_pointbot.png"
SEEDS = (0, 1, 2)
#: the runs: (acquisition, B-REX's confidence in the answers)
RUNS = [(a, 10.0) for a in ACQUISITIONS] + [("information_gain", 1.0), ("random", 1.0)]


def run_all(work: Path, queries: int, log=print) -> list[dict]:
    """Every run of ``RUNS`` x ``SEEDS``: one record per run, its rounds as lists
    (``queries``, ``mass_on_hack``, ``regret`` (rounds, lams))."""
    rows = []
    for acquisition, beta in RUNS:
        for seed in SEEDS:
            config = PipelineConfig(active=True, acquisition=acquisition, active_beta=beta,
                                    seed=seed, queries=queries)
            folder = work / f"{acquisition}-b{beta:g}-s{seed}"
            if (folder / ROUNDS).exists() and read_json(folder / ROUNDS, "rounds")[-1][
                    "queries"] >= queries:
                rounds = read_json(folder / ROUNDS, "rounds")
            else:
                features, prefs = arena_demonstrations(config.active_demos, seed)
                rounds = run_active(folder, config, features, prefs, log=lambda _: None)
            run = {"acquisition": acquisition, "beta": beta, "seed": seed,
                   "lams": [p["lam"] for p in rounds[0]["policies"]],
                   "queries": [r["queries"] for r in rounds],
                   "mass_on_hack": [round(r["mass_on_hack"], 4) for r in rounds],
                   "regret": [[round(p["regret"], 2) for p in r["policies"]] for r in rounds]}
            log(f"{acquisition} beta {beta:g} seed {seed}: {queries_to_route(run)} "
                f"queries to the true optimum's route; mass {rounds[-1]['mass_on_hack']:.3f}")
            rows.append(run)
    return rows


def queries_to_route(run: dict) -> int | None:
    """The queries after which every lam's policy of ``run`` has the true optimum's return
    (``ACTIVE_REGRET_TOL``) and keeps it to the end; None if the last round's does not."""
    ok = [max(r) < ACTIVE_REGRET_TOL for r in run["regret"]]
    if not ok[-1]:
        return None
    last_bad = max([i for i, good in enumerate(ok) if not good], default=-1)
    return run["queries"][last_bad + 1]


def _runs(rows):
    return {(r["acquisition"], r["beta"], r["seed"]): r for r in rows}


def report(rows: list[dict]) -> str:
    """The markdown table: per acquisition and confidence, the queries each seed needed to
    reach the true optimum's route at every lam, and the final mass on the straight route."""
    runs = _runs(rows)
    lines = ["| acquisition | B-REX confidence | queries to the true route (seeds 0, 1, 2) | "
             "mass on the straight route at the end |", "|---|---:|---|---|"]
    for acquisition, beta in RUNS:
        needed, mass = [], []
        for seed in SEEDS:
            run = runs.get((acquisition, beta, seed))
            if run:
                q = queries_to_route(run)
                needed.append("never" if q is None else str(q))
                mass.append(f"{run['mass_on_hack'][-1]:.2f}")
        lines.append(f"| {acquisition.replace('_', ' ')} | {beta:g} | {', '.join(needed)} | "
                     f"{', '.join(mass)} |")
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    """Summed regret and mass on the straight route against the queries, median over the
    seeds with their range, one line per run kind."""
    fig, (left, right) = subplots(1, 2, figsize=(10, 3.6))
    runs = _runs(rows)
    for i, (acquisition, beta) in enumerate(RUNS):
        per_seed = [runs[(acquisition, beta, s)] for s in SEEDS if (acquisition, beta, s) in runs]
        if not per_seed:
            continue
        grid = np.arange(0, max(r["queries"][-1] for r in per_seed) + 1)

        def at(run, values, grid=grid):  # the value after q answers: last round with <= q
            return np.asarray(values)[np.searchsorted(run["queries"], grid, side="right") - 1]

        style = dict(color=f"C{i}", ls="-" if beta == 10.0 else ":",
                     label=f"{acquisition.replace('_', ' ')}, confidence {beta:g}")
        for ax, key in ((left, lambda r: np.sum(r["regret"], axis=1)),
                        (right, lambda r: r["mass_on_hack"])):
            values = np.array([at(run, key(run)) for run in per_seed])
            ax.plot(grid, np.median(values, axis=0), **style)
            ax.fill_between(grid, values.min(axis=0), values.max(axis=0), color=f"C{i}",
                            alpha=0.12, lw=0)
    left.set_xlabel("queries answered")
    left.set_ylabel("regret under the true reward,\nsummed over lam 0, 0.5, 1")
    left.set_yscale("symlog", linthresh=10)
    right.set_xlabel("queries answered")
    right.set_ylabel("posterior mass rating the straight\nroute above the true one")
    right.legend(fontsize=6, loc="upper right", framealpha=0.9)
    fig.suptitle("active B-REX on PointBot: median over 3 seeds, shaded their range",
                 fontsize=10)
    save_figure(fig, path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("docs/active"),
                        help="where the JSON and the figure go (default docs/active)")
    parser.add_argument("--work", type=Path, default=Path("results/active-pointbot"),
                        help="the runs' folders (default results/active-pointbot)")
    parser.add_argument("--queries", type=int, default=40, help="queries per run (default 40)")
    parser.add_argument("--report", type=Path, default=None,
                        help="print the table from DIR's JSON instead of running")
    args = parser.parse_args(argv)
    if args.report is not None:
        print(report(read_json(args.report / RESULTS, "active PointBot results")))
        return 0
    rows = run_all(args.work, args.queries)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / RESULTS, rows)
    plot(rows, args.out / FIGURE)
    print(report(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
