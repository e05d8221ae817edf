"""The general policy gradient against the exact references (``lp.reference``): every
policy of Figures 9-11 (PointBot, ``pg.Config``'s general configuration) scored by Monte
Carlo as its reference is scored (the posterior, alpha, lam and discount 0.99, no episode
limit), beside the reference policy and a uniform baseline; and the route each one takes.

    python paper_figures/reference_gaps.py --figure 9 [--seeds 0,1,2] [--resolution 3]
    python paper_figures/reference_gaps.py --report     # tables + docs/references/gaps-figNN.png

The relative gap is ``(reference - policy) / (reference - uniform)`` with ``reference`` the
reference policy's own Monte Carlo objective on the continuous system (a policy known to
reach it: a lower bound on the optimum) and ``uniform`` the policy that draws each step's
force uniformly from the reference's action set, as the tabular agreement table measures
against the uniform policy. Resumable: the references are kept in
``results/reference/ENV-rRESOLUTION/lam-LAM``, the runs in ``results/pointbot`` (Figures
9-11's own), and every score in ``docs/references/gaps-figNN.json`` as it is measured.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from pointbot_runs import run_dir, train_all

from broil.app.agreement import relative_gap
from broil.app.commands.reference import run_gap, uniform_gap
from broil.envs import pointbot_geometry as geo
from broil.envs.continuous import get_model
from broil.envs.posteriors import POINTBOT
from broil.evaluation import seed_interval
from broil.io import read_json, write_json
from broil.plots import save_figure

OUT = Path("docs/references")
REFERENCES = Path("results/reference")
LAMS = (0.0, 0.04, 0.08, 0.12, 0.16, 0.2, 0.3, 0.4, 0.6, 1.0)
ALPHA = 0.95
#: the figures: their run tag, method and environment (paper_figures/fig_09_11_pointbot.py)
FIGURES = {9: ("handcrafted", "ppo", "PointBot-v0"), 10: ("handcrafted", "vpg", "PointBot-v0"),
           11: ("two-obstacles", "vpg", "PointBotTwoObstacles-v0")}
#: the relative gap the issue asks general PPO to reach
TARGET = 0.02
#: Monte Carlo seeds: the reference's check, the scores of runs and baseline
CHECK_SEED, SCORE_SEED = 0, 12345
PATHS_KEPT = 5


def reference_folder(env: str, resolution: int, lam: float) -> Path:
    return REFERENCES / f"{env}-r{resolution}" / f"lam-{lam:g}"


def references(env: str, resolution: int, lams, episodes: int) -> dict:
    """The reference of each lam, solved (``lp.reference.solve_references``, warm across
    the lams) and checked where ``reference_folder`` does not hold it yet; {lam: folder}."""
    from lp.reference import solve_references

    missing = [lam for lam in lams
               if not (reference_folder(env, resolution, lam) / "policy.npz").exists()]
    if missing:
        print(f"solving {env} references at resolution {resolution} for lam "
              f"{', '.join(f'{x:g}' for x in missing)} ...", flush=True)
        for ref in solve_references(env, ALPHA, missing, resolution,
                                    progress=lambda text: print(text, flush=True)):
            ref.save(reference_folder(env, resolution, ref.lam),
                     ref.check(episodes=episodes, seed=CHECK_SEED))
    return {lam: reference_folder(env, resolution, lam) for lam in lams}


def score_reference(folder: Path, episodes: int, obstacles) -> dict:
    """The reference policy's Monte Carlo objective (its own check, ``CHECK_SEED``), the
    chain's exact objective, its routes, and the uniform baseline's objective."""
    from lp.reference import Reference

    ref = Reference.load(folder)
    routes = geo.Routes(obstacles, keep=PATHS_KEPT)
    check = ref.check(episodes=episodes, seed=CHECK_SEED, observe=routes)
    base = uniform_gap(ref, episodes=episodes, seed=SCORE_SEED)
    return {"lam": ref.lam, "states": ref.states, "chain_objective": ref.objective,
            "objective": check["mc_objective"], "half_width": check["mc_half_width"],
            "expected_return": check["mc_expected_return"], "cvar": check["mc_cvar"],
            "routes": routes.fractions(episodes), "route": geo.main_route(
                routes.fractions(episodes)), "paths": [p.round(1).tolist()
                                                       for p in routes.paths()],
            "uniform_objective": base["objective"], "uniform_half_width":
                base["objective_half_width"]}


def score_run(run: Path, folder: Path, ref_row: dict, episodes: int, obstacles) -> dict:
    """A trained run scored against its reference: objective with its 95% interval, gap
    and relative gap (with the interval of both Monte Carlo estimates), routes."""
    routes = geo.Routes(obstacles, keep=PATHS_KEPT)
    gap = run_gap(run, folder, episodes=episodes, seed=SCORE_SEED, observe=routes)
    best, base = ref_row["objective"], ref_row["uniform_objective"]
    half = math.hypot(gap["objective_half_width"], ref_row["half_width"])
    fractions = routes.fractions(episodes)
    return {"objective": gap["objective"], "half_width": gap["objective_half_width"],
            "expected_return": gap["expected_return"], "cvar": gap["cvar"],
            "gap": best - gap["objective"],
            "relative_gap": relative_gap(best, base, gap["objective"]),
            "relative_gap_half_width": half / max(best - base, 1e-12),
            "routes": fractions, "route": geo.main_route(fractions),
            "paths": [p.round(1).tolist() for p in routes.paths()]}


def run(figure: int, seeds, resolution: int, episodes: int) -> Path:
    tag, algo, env = FIGURES[figure]
    obstacles = get_model(env).obstacles
    path = OUT / f"gaps-fig{figure:02d}.json"
    saved = read_json(path, "the gaps file") if path.exists() else {}
    if saved and (saved["resolution"], saved["episodes"]) != (resolution, episodes):
        print(f"{path} holds resolution {saved['resolution']}, {saved['episodes']} episodes: "
              f"starting afresh", flush=True)
        saved = {}
    result = saved or {"figure": figure, "env": env, "algo": algo, "alpha": ALPHA,
                       "gamma": 0.99, "resolution": resolution, "episodes": episodes,
                       "references": [], "runs": []}
    folders = references(env, resolution, LAMS, episodes)
    done = {r["lam"] for r in result["references"]}
    for lam in LAMS:
        if lam not in done:
            result["references"].append(score_reference(folders[lam], episodes, obstacles))
            write_json(path, result)
            r = result["references"][-1]
            print(f"reference lam {lam:g}: {r['objective']:.1f} +- {r['half_width']:.1f} "
                  f"({r['route']}), uniform {r['uniform_objective']:.0f}", flush=True)
    train_all([(tag, POINTBOT, env, algo, ALPHA, lam, seed, False)
               for seed in seeds for lam in LAMS])
    ref_rows = {r["lam"]: r for r in result["references"]}
    done = {(r["lam"], r["seed"]) for r in result["runs"]}
    for seed in seeds:
        for lam in LAMS:
            if (lam, seed) in done:
                continue
            row = {"lam": lam, "seed": seed} | score_run(
                run_dir(tag, algo, ALPHA, lam, seed, False), folders[lam], ref_rows[lam],
                episodes, obstacles)
            result["runs"].append(row)
            write_json(path, result)
            print(f"{algo} lam {lam:g} seed {seed}: {row['objective']:.1f} +- "
                  f"{row['half_width']:.1f}, relative gap {row['relative_gap']:.4f} "
                  f"({row['route']})", flush=True)
    return path


# ----------------------------------------------------------------- the report
def route_change(rows: list[dict]) -> float | None:
    """The smallest lam from which on every lam takes lam = 1's route (None: only lam 1)."""
    rows = sorted(rows, key=lambda r: r["lam"])
    last = rows[-1]["route"]
    change = rows[-1]["lam"]
    for r in reversed(rows[:-1]):
        if r["route"] != last:
            break
        change = r["lam"]
    return change


def report(figure: int) -> str:
    """The markdown table of ``gaps-figNN.json``: per lam the reference, the uniform
    baseline, the runs' objective over seeds and their relative gaps; the route changes."""
    data = read_json(OUT / f"gaps-fig{figure:02d}.json", "the gaps file")
    algo = data["algo"].upper()
    seeds = sorted({r["seed"] for r in data["runs"]})
    lines = [f"Figure {figure} ({algo} on {data['env']}, alpha {data['alpha']:g}): reference "
             f"at resolution {data['resolution']}, {data['episodes']:,} Monte Carlo episodes "
             f"per policy, seeds {', '.join(map(str, seeds))}.", "",
             f"| lam | reference (route) | uniform | {algo} objective, mean +- sd | "
             f"relative gap, mean [95% CI] | worst seed | within {TARGET:g} | {algo} routes |",
             "|---:|---:|---:|---:|---:|---:|---:|---|"]
    for ref in sorted(data["references"], key=lambda r: r["lam"]):
        runs = sorted((r for r in data["runs"] if r["lam"] == ref["lam"]),
                      key=lambda r: r["seed"])
        if not runs:
            continue
        objective = seed_interval([r["objective"] for r in runs])
        gap = seed_interval([r["relative_gap"] for r in runs])
        mean, sd = objective["mean"], objective["sd"] or math.nan
        half = gap["ci95"] or math.nan
        gap = gap["mean"]
        within = sum(r["relative_gap"] < TARGET for r in runs)
        lines.append(
            f"| {ref['lam']:g} | {ref['objective']:.1f} ({ref['route']}) | "
            f"{ref['uniform_objective']:.0f} | {mean:.1f} +- {sd:.1f} | "
            f"{gap:.4f} [{gap - half:.4f}, {gap + half:.4f}] | "
            f"{max(r['relative_gap'] for r in runs):.4f} | {within} / {len(runs)} | "
            f"{', '.join(r['route'] for r in runs)} |")
    lines.append("")
    ref_change = route_change(data["references"])
    run_changes = [route_change([r for r in data["runs"] if r["seed"] == s]) for s in seeds]
    lines.append(f"Route change (the smallest lam from which on every lam takes lam 1's "
                 f"route): reference {ref_change:g}; {algo} "
                 + ", ".join(f"seed {s}: {c:g}" for s, c in zip(seeds, run_changes,
                                                                  strict=True)) + ".")
    half = max(r["half_width"] / max(r["objective"] - r["uniform_objective"], 1e-12)
               for r in data["references"])
    lines.append(f"Largest Monte Carlo half width of a reference, relative to its "
                 f"reference - uniform range: {half:.4f}.")
    return "\n".join(lines)


def plot(figure: int) -> Path:
    """The reference policy's paths (blue) beside seed 0's (orange) at every lam."""
    data = read_json(OUT / f"gaps-fig{figure:02d}.json", "the gaps file")
    obstacles = get_model(data["env"]).obstacles
    refs = sorted(data["references"], key=lambda r: r["lam"])
    cols = 5
    fig = Figure(figsize=(3.0 * cols, 2.3 * math.ceil(len(refs) / cols)))
    seed = min(r["seed"] for r in data["runs"])
    for i, ref in enumerate(refs):
        ax = fig.add_subplot(math.ceil(len(refs) / cols), cols, i + 1)
        for box in obstacles:
            ax.add_patch(_rectangle(box))
        for path in ref["paths"]:
            ax.plot(*np.asarray(path).T, color="tab:blue", lw=0.8, alpha=0.7)
        runs = [r for r in data["runs"] if r["lam"] == ref["lam"] and r["seed"] == seed]
        for r in runs:
            for path in r["paths"]:
                ax.plot(*np.asarray(path).T, color="tab:orange", lw=0.8, alpha=0.7)
        ax.plot(*geo.GOAL, "o", color="green", ms=6, alpha=0.5)
        ax.set_xlim(geo.ARENA[0], geo.ARENA[1])
        ax.set_ylim(geo.ARENA[2], geo.ARENA[3])
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
        gap = f", gap {runs[0]['relative_gap']:.3f}" if runs else ""
        ax.set_title(f"lam {ref['lam']:g}{gap}", fontsize=8)
    fig.suptitle(f"Figure {figure}'s {data['algo'].upper()} (orange, seed {seed}) against the "
                 f"exact reference (blue, resolution {data['resolution']})", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, OUT / f"gaps-fig{figure:02d}.png")


def _rectangle(box):
    from matplotlib.patches import Rectangle

    return Rectangle((box.x_min, box.y_min), box.x_max - box.x_min, box.y_max - box.y_min,
                     color="tab:red", alpha=0.3, lw=0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--figure", type=int, choices=sorted(FIGURES), default=9)
    parser.add_argument("--seeds", default="0,1,2", help="training seeds (default 0,1,2)")
    parser.add_argument("--resolution", type=int, default=3,
                        help="reference resolution (default 3: 203k states, about 1.5 min "
                             "per lam on 2 cores)")
    parser.add_argument("--episodes", type=int, default=4000,
                        help="Monte Carlo episodes per policy (default %(default)s)")
    parser.add_argument("--report", action="store_true",
                        help="print the table and draw the figure from the saved scores")
    args = parser.parse_args(argv)
    if args.report:
        print(report(args.figure))
        print(f"wrote {plot(args.figure)}")
        return 0
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    print(f"wrote {run(args.figure, seeds, args.resolution, args.episodes)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
