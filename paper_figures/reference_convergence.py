"""The exact references' convergence tables: each continuous task's approximating chain
solved at increasing resolutions (and, for PointBot, finer action sets), every
reference's policy rolled out on the continuous system by Monte Carlo, and an
extrapolated limit.

    python paper_figures/reference_convergence.py --task pointbot [--max-resolution 4]
    python paper_figures/reference_convergence.py --report      # the tables, as markdown
    python paper_figures/reference_convergence.py --task pointbot --base-levels 5 \
        --out results/pointbot-base5     # level 5 refining the resting positions instead

One compact file per task, ``docs/references/TASK.json``; a (resolution, levels) already
in it is not solved again, so a killed run resumes where it stopped.

PointBot's levels beyond its uniform ones are refined locally (``broil.chain.FiberGrid``):
level r is level r - 1's grid with the speeds halved at the resting positions, and over
the speeds, where level r - 1's optima (every lam of the table) go, from the uniform
level 3 on; or, at a task's ``base_levels``, with the resting positions halved around
the base nodes where those optima meet a jump of the features or the end
(``FiberGrid.refine_base``, ``jump_nodes``: the cells that the interpolation smooths
over). Their grids are committed in ``docs/references/TASK-grids.npz`` (each one is
built from the solve before it, which a rerun then need not repeat).
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from broil.chain import jump_nodes, read_grids, save_grids
from broil.envs import pointbot_geometry as geo
from broil.io import read_json, write_json
from lp.reference import solve_references

OUT = Path("docs/references")
#: Figure 9's (and 10-11's) lams; Figures 1-2's
POINTBOT_LAMS = (0.0, 0.04, 0.08, 0.12, 0.16, 0.2, 0.3, 0.4, 0.6, 1.0)
CARTPOLE_LAMS = (0.0, 0.1, 0.5, 0.9, 1.0)
TASKS = {
    "cartpole": dict(env="CartPole-v1", lams=CARTPOLE_LAMS, runs=[(r, None) for r in
                                                                  (1, 2, 3, 4, 5, 6)]),
    "pointbot": dict(env="PointBot-v0", lams=POINTBOT_LAMS,
                     runs=[(1, 3), (2, 3), (3, 3), (1, 5), (2, 5), (1, 9), (4, 3)],
                     local=dict(start=3, levels=3, threshold=1e-4)),
    "pointbot-two-obstacles": dict(env="PointBotTwoObstacles-v0", lams=POINTBOT_LAMS,
                                   runs=[(1, 3), (2, 3), (3, 3), (4, 3)],
                                   local=dict(start=3, levels=3, threshold=1e-4)),
}
#: how fine a resolution is, for the extrapolation (error C fineness^-p): CartPole's
#: nodes grow with r; each PointBot level halves a spacing
FINENESS = {"cartpole": lambda r: r, "pointbot": lambda r: 2.0 ** (r - 1),
            "pointbot-two-obstacles": lambda r: 2.0 ** (r - 1)}
ALPHA, GAMMA = 0.95, 0.99
#: a resolution whose solve of one lam took longer than this is the last one refined
SOLVE_LIMIT = 600.0
#: PointBot's grid coordinates (zx, vx, zy, vy): the fibers are the speeds
BASE_DIMS = (0, 2)
#: the features whose jumps ``--base-levels`` refines around: PointBot's "inside"
JUMP_FEATURES = (1,)


def monte_carlo(reference, episodes: int, seed: int = 0) -> dict:
    """The reference's policy on the continuous system: its Monte Carlo summary, the
    discounted time in the obstacle and (PointBot) the routes."""
    from broil.envs.continuous import get_model

    model = get_model(reference.env)
    pointbot = reference.env.startswith("PointBot")
    routes = geo.Routes(model.obstacles) if pointbot else None
    out = reference.check(episodes, seed, observe=routes)
    features = out.pop("mc_feature_means")
    if pointbot:
        out["mc_time_in_obstacle"] = features[1]
        out["mc_routes"] = routes.fractions(episodes)
    else:
        out["mc_time_left"] = features[0]
    return out


def run(task: str, max_resolution: int, episodes: int, spec: dict | None = None) -> None:
    """Solve and score ``task``'s missing rows (``spec``: default ``TASKS[task]``)."""
    spec = spec or TASKS[task]
    path = OUT / f"{task}.json"
    data = read_json(path, "the convergence table") if path.exists() else {
        "task": task, "env": spec["env"], "alpha": ALPHA, "gamma": GAMMA,
        "lams": list(spec["lams"]), "rows": []}
    # rows of a chain built another way (the noise integrated exactly, or its moments
    # matched: ``ContinuousModel.noise_moments``) are not this chain's: solved again
    scheme = noise_scheme(spec["env"])
    data["rows"] = [r for r in data["rows"] if r.get("noise", "exact") == scheme]
    if task.startswith("pointbot") and "arena" not in data:
        data["arena"] = arena_rows(task, spec["lams"])
        write_json(path, data)
    for resolution, levels in spec["runs"]:
        if resolution > max_resolution:
            continue
        if any(r["resolution"] == resolution and r["levels"] == levels for r in data["rows"]):
            continue
        slow = [r for r in data["rows"] if r["levels"] == levels
                and r["resolution"] < resolution and r["solve_seconds"] > SOLVE_LIMIT]
        if slow:
            print(f"{task}: resolution {resolution} skipped (resolution "
                  f"{slow[0]['resolution']} took {slow[0]['solve_seconds']:.0f} s a lam)")
            continue
        start = time.perf_counter()
        refs = solve_references(spec["env"], ALPHA, spec["lams"], resolution, GAMMA, levels,
                                progress=lambda text: print(text, flush=True))
        save_rows(refs, episodes, data, path, {"noise": scheme})
        print(f"{task} resolution {resolution} levels {levels}: "
              f"{time.perf_counter() - start:.0f} s in all; wrote {path}", flush=True)
    if "local" in spec:
        run_local(task, spec, data, path, max_resolution, episodes)


def noise_scheme(env: str) -> str:
    """How the chain of ``env`` takes the noise: "moments" (matched) or "exact"."""
    from broil.envs.continuous import get_model

    return "moments" if get_model(env).noise_moments else "exact"


def grids_path(task: str) -> Path:
    return OUT / f"{task}-grids.npz"


def local_grids(task: str) -> dict:
    """The committed locally refined grids of ``task``, {resolution: FiberGrid}."""
    path = grids_path(task)
    return read_grids(path) if path.exists() else {}


def run_local(task: str, spec: dict, data: dict, path: Path, max_resolution: int,
              episodes: int) -> None:
    """The locally refined levels start + 1 .. ``max_resolution`` (module docstring): each
    level's rows, and from its solve's occupancy the next level's grid."""
    from broil.envs.continuous import get_model

    local = spec["local"]
    start, threshold = local["start"], local["threshold"]
    scheme = noise_scheme(spec["env"])
    model = get_model(spec["env"])
    grids = drop_stale_levels(task, spec, data, path, local_grids(task))
    for resolution in range(start, max_resolution + 1):
        rows_done = resolution == start or any(
            r.get("refined") and r["resolution"] == resolution for r in data["rows"])
        next_done = resolution == max_resolution or resolution + 1 in grids
        if rows_done and next_done:
            continue
        grid = start_grid(spec) if resolution == start else grids[resolution]
        slow = [r for r in data["rows"] if r.get("refined") and r["resolution"] < resolution
                and r["solve_seconds"] > SOLVE_LIMIT]
        if slow:
            print(f"{task}: local resolution {resolution} skipped (resolution "
                  f"{slow[0]['resolution']} took {slow[0]['solve_seconds']:.0f} s a lam)")
            return
        begin = time.perf_counter()
        print(f"{task}: local resolution {resolution}, {grid.n_nodes:,} nodes "
              f"({np.count_nonzero(grid.fiber_of != np.bincount(grid.fiber_of).argmax()):,} "
              f"of {grid.base.n_nodes:,} base nodes refined)", flush=True)
        refs = solve_references(spec["env"], ALPHA, spec["lams"], resolution, GAMMA,
                                local.get("levels"),
                                progress=lambda text: print(text, flush=True), grid=grid,
                                occupancy=not next_done)
        if not next_done:
            occupancy = np.max([ref.occupancy for ref in refs], axis=0)
            if refines(spec, resolution + 1) == "base":
                marked = jump_nodes(model, grid, occupancy, threshold,
                                    local["jump_features"])
                grids[resolution + 1] = grid.refine_base(marked)
                print(f"  the resting positions refined around {marked.size:,} of "
                      f"{grid.base.n_nodes:,} base nodes", flush=True)
            else:
                grids[resolution + 1] = grid.refine(occupancy, threshold)
            save_grids(grids_path(task), grids)
            print(f"  resolution {resolution + 1}'s grid: {grids[resolution + 1].n_nodes:,} "
                  f"nodes; wrote {grids_path(task)}", flush=True)
        if not rows_done:
            save_rows(refs, episodes, data, path, {"refined": True, "noise": scheme,
                                                   "refines": refines(spec, resolution)})
        print(f"{task} local resolution {resolution}: {time.perf_counter() - begin:.0f} s in "
              f"all; wrote {path}", flush=True)


def refines(spec: dict, level: int) -> str:
    """What local ``level`` halves: "base" (the resting positions, around the jumps the
    routes meet: ``broil.chain.jump_nodes``) or "fibers" (the speeds where they go)."""
    return "base" if level in spec["local"].get("base_levels", ()) else "fibers"


def start_grid(spec: dict):
    from broil.chain import FiberGrid
    from broil.envs.continuous import get_model

    return FiberGrid.from_grid(get_model(spec["env"]).grid(spec["local"]["start"]),
                               BASE_DIMS)


def drop_stale_levels(task: str, spec: dict, data: dict, path: Path, grids: dict) -> dict:
    """``grids`` without the local levels (and their rows) that refine another thing
    than ``spec`` now says (``refines``), from the first such level on."""
    previous = start_grid(spec)
    for level in sorted(grids):
        refined_base = grids[level].base.n_nodes > previous.base.n_nodes
        if refined_base != (refines(spec, level) == "base"):
            print(f"{task}: local levels from {level} refine another thing now: solved "
                  "again", flush=True)
            grids = {r: g for r, g in grids.items() if r < level}
            data["rows"] = [r for r in data["rows"] if not (r.get("refined")
                                                            and r["resolution"] >= level)]
            save_grids(grids_path(task), grids)
            write_json(path, data)
            break
        previous = grids[level]
    return grids


def save_rows(refs, episodes: int, data: dict, path: Path, tags: dict) -> None:
    """Each reference's record, its policy's Monte Carlo check and ``tags`` as a row of
    ``data``, written to ``path``."""
    for ref in refs:
        row = ref.record() | monte_carlo(ref, episodes) | tags
        row.pop("returns")
        print(f"    lam {ref.lam:g}: Monte Carlo {row['mc_objective']:.2f} +- "
              f"{row['mc_half_width']:.2f}", flush=True)
        data["rows"].append(row)
    data["rows"].sort(key=row_order)
    write_json(path, data)


def row_order(row: dict) -> tuple:
    return (row["levels"] or 0, bool(row.get("refined")), row["resolution"], row["lam"])


def arena_rows(task: str, lams) -> list[dict]:
    """The discretised arena's exact answer (``pointbot-grid``, its own discount) at the
    same lams: its time in the obstacle, for the route comparison."""
    from broil.app.pipeline import lp_switch_lam
    from broil.envs.posteriors import POINTBOT

    obstacles = (geo.OBSTACLE, geo.SECOND_OBSTACLE) if "two" in task else (geo.OBSTACLE,)
    _, rows, _ = lp_switch_lam(POINTBOT.posterior, ALPHA, lams=lams, obstacles=obstacles)
    return [{"lam": r["lam"], "objective": r["objective"],
             "time_in_obstacle": r["time_in_obstacle"]} for r in rows]


# ----------------------------------------------------------------- the report
def extrapolate(resolutions, values) -> tuple[float, float, float]:
    """Richardson's limit of the last three values, ``(limit, error bar, order p)``, for
    an error ``C r^-p``: p from the three (clamped to [0.5, 3]; 1 when they do not
    converge monotonically), the error bar Roache's grid convergence index, 1.25 times
    the extrapolation's step (3 grids' safety factor)."""
    r1, r2, r3 = resolutions[-3:]
    f1, f2, f3 = values[-3:]
    p = 1.0
    if (f3 - f2) * (f2 - f1) > 0 and abs(f3 - f2) > 0:
        def residual(q):
            return (f2 - f1) / (r1 ** -q - r2 ** -q) - (f3 - f2) / (r2 ** -q - r3 ** -q)
        lo, hi = 0.5, 3.0
        if residual(lo) * residual(hi) < 0:
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if residual(lo) * residual(mid) > 0 else (lo, mid)
            p = 0.5 * (lo + hi)
        else:
            p = lo if abs(residual(lo)) < abs(residual(hi)) else hi
    limit = f3 + (f3 - f2) / ((r3 / r2) ** p - 1.0)
    return limit, 1.25 * abs(limit - f3), p


def refinement_path(rows) -> tuple[list, list]:
    """The rows of the main action set along the refinement (the uniform resolutions, then
    the local ones beyond them), and the local rows at a uniform resolution (the check
    that refining locally reaches what refining everywhere does)."""
    main_levels = min(r["levels"] or 0 for r in rows)
    rows = [r for r in rows if (r["levels"] or 0) == main_levels]
    top = max(r["resolution"] for r in rows if not r.get("refined"))
    return ([r for r in rows if not r.get("refined") or r["resolution"] > top],
            [r for r in rows if r.get("refined") and r["resolution"] <= top])


def report(task: str) -> str:
    data = read_json(OUT / f"{task}.json", "the convergence table")
    rows = data["rows"]
    lines = [f"### {task}: {data['env']}, alpha {data['alpha']:g}, gamma {data['gamma']:g}",
             ""]
    levels_used = sorted({r["levels"] or 0 for r in rows})
    main_levels = min(levels_used)
    main, local_check = refinement_path(rows)
    resolutions = sorted({r["resolution"] for r in main})
    refined = {r["resolution"] for r in main if r.get("refined")}
    objectives = {lam: [next(r["objective"] for r in main if r["resolution"] == res
                             and r["lam"] == lam) for res in resolutions]
                  for lam in data["lams"]}
    finest_values = [v[-1] for v in objectives.values()]
    span = max(finest_values) - min(finest_values)
    head = ("| lam | " + " | ".join(f"r = {res}" + (" (local)" if res in refined else "")
                                    for res in resolutions)
            + " | last change (% of range) | limit +- error | Monte Carlo at finest |")
    lines += [head, "|" + "---|" * (len(resolutions) + 4)]
    for lam in data["lams"]:
        values = objectives[lam]
        change = abs(values[-1] - values[-2]) / span * 100 if len(values) > 1 else math.nan
        if len(values) >= 3:
            limit, err, _ = extrapolate([FINENESS[task](r) for r in resolutions], values)
            lim = f"{limit:.1f} +- {err:.1f}"
        else:
            lim = "-"
        finest = next(r for r in main if r["resolution"] == resolutions[-1]
                      and r["lam"] == lam)
        lines.append(f"| {lam:g} | " + " | ".join(f"{v:.1f}" for v in values)
                     + f" | {change:.2f} | {lim} | {finest['mc_objective']:.1f} +- "
                       f"{finest['mc_half_width']:.1f} |")
    if "arena" in data:
        lines += ["", f"Routes at the finest resolution ({resolutions[-1]}), from "
                  f"{finest['mc_episodes']} Monte Carlo episodes (where each first crosses "
                  "x = -50), beside the discretised arena's exact policy (pointbot-grid):",
                  "", "| lam | above | through | below | " + (
                      "through 2nd | under 2nd | " if "two" in task else "")
                  + "time in obstacle | arena's time in obstacle |",
                  "|---|---|---|---|" + ("---|---|" if "two" in task else "") + "---|---|"]
        for lam in data["lams"]:
            row = next(r for r in main if r["resolution"] == resolutions[-1]
                       and r["lam"] == lam)
            arena = next(a for a in data["arena"] if a["lam"] == lam)
            keys = ["above", "through", "below"] + (
                ["through_second", "under_second"] if "two" in task else [])
            lines.append(f"| {lam:g} | " + " | ".join(f"{row['mc_routes'][k]:.2f}"
                                                     for k in keys)
                         + f" | {row['mc_time_in_obstacle']:.2f} | "
                           f"{arena['time_in_obstacle']:.2f} |")
    if local_check:
        res = local_check[0]["resolution"]
        uniform = [r for r in main if r["resolution"] == res]
        lines += ["", f"Resolution {res} refined locally ({local_check[0]['states']:,} states) "
                  f"against uniformly ({uniform[0]['states']:,} states): objective, and its "
                  "policy's Monte Carlo objective:", "",
                  "| lam | uniform | local | Monte Carlo, uniform | Monte Carlo, local |",
                  "|---|---|---|---|---|"]
        for lam in data["lams"]:
            u = next(r for r in uniform if r["lam"] == lam)
            c = next(r for r in local_check if r["lam"] == lam)
            lines.append(f"| {lam:g} | {u['objective']:.1f} | {c['objective']:.1f} | "
                         f"{u['mc_objective']:.1f} +- {u['mc_half_width']:.1f} | "
                         f"{c['mc_objective']:.1f} +- {c['mc_half_width']:.1f} |")
    others = sorted({(r["resolution"], r["levels"]) for r in rows
                     if (r["levels"] or 0) != main_levels})
    if others:
        pairs = sorted({(res, main_levels) for res, _ in others} | set(others))
        lines += ["", "The action set refined (forces per axis, their product the actions), "
                  "objective:", "",
                  "| lam | " + " | ".join(f"r {res}, {lev}^2" for res, lev in pairs) + " |",
                  "|---|" + "---|" * len(pairs)]
        for lam in data["lams"]:
            cells = [next((f"{r['objective']:.1f}" for r in rows if r["resolution"] == res
                           and (r["levels"] or 0) == lev and r["lam"] == lam), "-")
                     for res, lev in pairs]
            lines.append(f"| {lam:g} | " + " | ".join(cells) + " |")
    lines += ["", f"Objective range over the lams at the finest resolution: {span:.1f}. "
              "States and solve time "
              "(seconds, all lams, warm-started):", ""]
    lines += ["| resolution | levels | states | actions | build s | solve s (all lams) |",
              "|---|---|---|---|---|---|"]
    for (lev, local, res) in sorted({(r["levels"] or 0, bool(r.get("refined")),
                                      r["resolution"]) for r in rows}):
        group = [r for r in rows if r["resolution"] == res and (r["levels"] or 0) == lev
                 and bool(r.get("refined")) == local]
        lines.append(f"| {res}{' (local)' if local else ''} | {lev or '-'} | "
                     f"{group[0]['states']:,} | "
                     f"{group[0]['actions']} | {group[0]['build_seconds']:.1f} | "
                     f"{sum(r['solve_seconds'] for r in group):.0f} |")
    return "\n".join(lines)


def plot(tasks, path) -> Path:
    """The chain's objective at a few lams against its states (solid), and its policy's
    Monte Carlo objective on the continuous system (dashed, 95% intervals), one panel per
    task."""
    from matplotlib.ticker import NullFormatter

    from broil.plots import save_figure, subplots

    fig, axes = subplots(1, len(tasks), figsize=(5 * len(tasks), 4))
    for ax, task in zip(np.atleast_1d(axes), tasks, strict=True):
        data = read_json(OUT / f"{task}.json", "the convergence table")
        main, _ = refinement_path(data["rows"])
        lams = data["lams"] if len(data["lams"]) <= 5 else [0.0, 0.2, 0.4, 0.6, 1.0]
        for i, lam in enumerate(lams):
            group = sorted((r for r in main if r["lam"] == lam), key=lambda r: r["states"])
            states = [r["states"] for r in group]
            ax.plot(states, [r["objective"] for r in group], "o-", color=f"C{i}",
                    label=f"lam {lam:g}: chain")
            ax.errorbar(states, [r["mc_objective"] for r in group],
                        [r["mc_half_width"] for r in group], fmt="s--", mfc="none",
                        color=f"C{i}", alpha=0.7, label=f"lam {lam:g}: its policy, Monte Carlo")
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("states of the chain")
        if task == tasks[0]:  # one label for the row: the panels' own ticks need the room
            ax.set_ylabel("BROIL objective")
        ax.set_title(f"{data['env']}, alpha {data['alpha']:g}", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=2)
    return save_figure(fig, path)


def main(argv=None):
    global OUT  # --out moves every table and grid of this run
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", choices=sorted(TASKS) + ["all"], default="all",
                        help="which task (default all)")
    parser.add_argument("--max-resolution", type=int, default=5,
                        help="the finest resolution solved (default 5)")
    parser.add_argument("--episodes", type=int, default=2000,
                        help="Monte Carlo episodes per reference policy (default 2000)")
    parser.add_argument("--report", action="store_true", help="print the tables and stop")
    parser.add_argument("--base-levels", default=None, metavar="LEVELS",
                        help="comma-separated local levels that refine the resting "
                             "positions around the jumps of the obstacle feature instead "
                             "of the speeds (default: the task's own, none); needs --out")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"folder of the tables and grids (default {OUT}); a task's "
                             "missing there start from the committed ones")
    args = parser.parse_args(argv)
    tasks = sorted(TASKS) if args.task == "all" else [args.task]
    specs = {task: TASKS[task] for task in tasks}
    if args.base_levels is not None:
        if args.out is None:
            parser.error("--base-levels needs --out (the committed tables refine the speeds)")
        try:
            levels = tuple(int(x) for x in args.base_levels.split(",") if x.strip())
        except ValueError:
            parser.error(f"--base-levels must be comma-separated integers, got "
                         f"{args.base_levels!r}")
        plain = [task for task in tasks if "local" not in TASKS[task]]
        if plain:
            parser.error(f"--base-levels: {', '.join(plain)} has no local levels")
        specs = {task: spec | {"local": spec["local"] | {"base_levels": levels,
                                                         "jump_features": JUMP_FEATURES}}
                 for task, spec in specs.items()}
    if args.out is not None:
        committed, OUT = OUT, args.out
        OUT.mkdir(parents=True, exist_ok=True)
        for task in tasks:
            for name in (f"{task}.json", f"{task}-grids.npz"):
                if not (OUT / name).exists() and (committed / name).exists():
                    shutil.copy2(committed / name, OUT / name)
    if args.report:
        done = [task for task in tasks if (OUT / f"{task}.json").exists()]
        for task in done:
            print(report(task) + "\n")
        print(f"wrote {plot(done, OUT / 'convergence.png')}")
        return
    for task in tasks:
        run(task, args.max_resolution, args.episodes, specs[task])


if __name__ == "__main__":
    sys.exit(main())
