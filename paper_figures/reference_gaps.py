"""The general policy gradient against the exact references (``lp.reference``): every
policy of Figures 1-2 (CartPole, PPO) and 9-11 (PointBot, PPO and VPG), trained in
``pg.Config``'s general configuration, scored by Monte Carlo as its reference is scored
(the posterior, alpha, lam and discount 0.99, no episode limit), beside the reference
policy and a uniform baseline; on PointBot also the route each one takes.

    python paper_figures/reference_gaps.py --figure 9 [--seeds 0,1,2] [--resolution 3]
    python paper_figures/reference_gaps.py --figure 9 --report   # table + gaps-fig09.png

The relative gap is ``(reference - policy) / (reference - uniform)`` with ``reference`` the
reference policy's own Monte Carlo objective on the continuous system (a policy known to
reach it: a lower bound on the optimum) and ``uniform`` the policy that draws each step's
force uniformly from the reference's action set, as the tabular agreement table measures
against the uniform policy. Every policy is scored to a 95% half width of ``PRECISION`` of
that range, and each seed's lam sweep is scored once more as its best policy at every lam
(``best_of_seed_sweeps``). Resumable: the references are kept in
``results/reference/ENV-aALPHA-rRESOLUTION/lam-LAM``, the runs where the figures keep
theirs (``results/cartpole``, ``results/pointbot``: the same runs), and every score in
``docs/references/gaps-figNN.json`` as it is measured.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import cartpole_runs
import numpy as np
import pointbot_runs
from claims import verdict
from matplotlib.figure import Figure

from broil.app.agreement import relative_gap
from broil.app.commands.reference import run_gap, uniform_gap
from broil.envs import pointbot_geometry as geo
from broil.envs.continuous import get_model
from broil.envs.posteriors import CARTPOLE, POINTBOT
from broil.evaluation import seed_interval
from broil.io import read_json, write_json
from broil.plots import save_figure
from broil.risk import same_objective_alpha, tail_weights

OUT = Path("docs/references")
REFERENCES = Path("results/reference")
POINTBOT_LAMS = (0.0, 0.04, 0.08, 0.12, 0.16, 0.2, 0.3, 0.4, 0.6, 1.0)
#: each figure's environment, method and (alpha, lam) settings, as its script trains them
FIGURES = {
    1: ("CartPole-v1", "ppo", [(0.95, lam) for lam in (0.1, 0.5, 1.0)]),
    2: ("CartPole-v1", "ppo", [(a, lam) for a in (0.5, 0.9, 0.95, 0.99)
                               for lam in (0.0, 0.5, 0.9, 1.0)]),
    9: ("PointBot-v0", "ppo", [(0.95, lam) for lam in POINTBOT_LAMS]),
    10: ("PointBot-v0", "vpg", [(0.95, lam) for lam in POINTBOT_LAMS]),
    11: ("PointBotTwoObstacles-v0", "vpg", [(0.95, lam) for lam in POINTBOT_LAMS]),
}
#: Figures 9-11's run tags (paper_figures/fig_09_11_pointbot.py)
POINTBOT_TAGS = {"PointBot-v0": "handcrafted", "PointBotTwoObstacles-v0": "two-obstacles"}
#: Monte Carlo episodes per policy: enough for PointBot's 95% intervals to be a small share
#: of the reference - uniform range; Figure 1's lam 0.1 needs 27,000 for the reference's
#: to be 0.5% of it (CartPole's episodes vary far more)
DEFAULT_EPISODES, EPISODES = 4000, {1: 27000}
#: the relative gap the issue asks general PPO to reach
TARGET = 0.02
#: the 95% half width every scored policy (reference or run) is taken to, as a share of
#: its setting's reference - uniform range: a policy whose first ``episodes`` leave it
#: wider is scored afresh with as many more as the half width says (``precise_episodes``),
#: at most ``MAX_EPISODES`` (a PointBot policy that wanders would need 300,000 episodes of
#: 1,800 steps; the report counts the policies left wider)
PRECISION, PRECISION_MARGIN, MAX_EPISODES = 0.005, 1.2, 100_000
#: Monte Carlo seeds: the reference's check, the scores of runs and baseline, and the
#: episodes on which a lam sweep chooses its policies (apart from those that score them)
CHECK_SEED, SCORE_SEED, SELECT_SEED = 0, 12345, 777
PATHS_KEPT = 3
#: a kept path keeps every PATH_STRIDE-th position (and the last), to the unit, and at
#: most about PATH_POINTS of them (a wandering policy's path is long): a picture
PATH_STRIDE, PATH_POINTS = 2, 100
#: the runs' paths in the figure, by seed (the reference's are blue)
SEED_COLORS = ("tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive")


def reference_folder(env: str, alpha: float, resolution: int, lam: float) -> Path:
    return REFERENCES / f"{env}-a{alpha:g}-r{resolution}" / f"lam-{lam:g}"


def solved_alpha(env: str, alpha: float) -> float:
    """The alpha whose reference answers ``alpha`` on ``env``: the posterior's
    ``broil.risk.same_objective_alpha`` (one objective, one reference)."""
    posterior = (CARTPOLE if env.startswith("CartPole") else POINTBOT).posterior
    return same_objective_alpha(alpha, posterior.probs)


def references(env: str, settings, resolution: int, episodes: int) -> dict:
    """The reference of each (alpha, lam), solved (``lp.reference.solve_references``, warm
    across the lams of an alpha) and checked where ``reference_folder`` does not hold it
    yet; alphas of one objective (``solved_alpha``) share a folder; {(alpha, lam): folder}."""
    from lp.reference import solve_references

    folders = {(a, lam): reference_folder(env, solved_alpha(env, a), resolution, lam)
               for a, lam in settings}
    for alpha in sorted({solved_alpha(env, a) for a, _ in settings}):
        missing = sorted({lam for a, lam in settings if solved_alpha(env, a) == alpha
                          and not (folders[(a, lam)] / "policy.npz").exists()})
        if missing:
            print(f"solving {env} references at alpha {alpha:g}, resolution {resolution} "
                  f"for lam {', '.join(f'{x:g}' for x in missing)} ...", flush=True)
            for ref in solve_references(env, alpha, missing, resolution,
                                        progress=lambda text: print(text, flush=True)):
                ref.save(reference_folder(env, alpha, resolution, ref.lam),
                         ref.check(episodes=episodes, seed=CHECK_SEED))
    return folders


def training_epochs(env: str, algo: str) -> int:
    """The epochs each full ``algo`` run of ``env``'s figures trains for (their scripts'
    budget)."""
    return (cartpole_runs.settings(False) if env.startswith("CartPole")
            else pointbot_runs.settings(False, algo))["epochs"]


def train(env: str, algo: str, settings, seeds, train_missing: bool = True) -> dict:
    """Train (or reuse) the figure's runs as its own script does; {(alpha, lam, seed): run}.
    ``train_missing=False``: only the runs that are trained already."""
    if env.startswith("CartPole"):
        jobs = [(a, lam, seed, False) for seed in seeds for a, lam in settings]
        if train_missing:
            cartpole_runs.train_all(jobs)
        runs = {job[:3]: cartpole_runs.run_dir(*job) for job in jobs}
    else:
        tag = POINTBOT_TAGS[env]
        jobs = [(tag, POINTBOT, env, algo, a, lam, seed, False)
                for seed in seeds for a, lam in settings]
        if train_missing:
            pointbot_runs.train_all(jobs)
        runs = {job[4:7]: pointbot_runs.run_dir(tag, algo, *job[4:7], False) for job in jobs}
    return {key: run for key, run in runs.items() if (run / "policy.pt").exists()}


def _routes(routes, episodes: int) -> dict:
    """The route fields of a row (PointBot; none without ``routes``)."""
    if routes is None:
        return {}
    fractions = routes.fractions(episodes)
    return {"routes": fractions, "route": geo.main_route(fractions),
            "paths": [encode_path(p) for p in routes.paths()]}


def encode_path(path: np.ndarray) -> str:
    """A path (steps, 2) as one short line of the JSON, "x,y x,y ...": every
    ``PATH_STRIDE``-th position (or sparser, to keep about ``PATH_POINTS``) and the last,
    rounded to the unit."""
    stride = max(PATH_STRIDE, math.ceil(len(path) / PATH_POINTS))
    keep = np.r_[np.arange(0, len(path), stride), len(path) - 1]
    return " ".join(f"{x:.0f},{y:.0f}" for x, y in np.asarray(path)[np.unique(keep)])


def decode_path(text: str) -> np.ndarray:
    """``encode_path``'s line back as (points, 2)."""
    return np.array([[float(v) for v in point.split(",")] for point in text.split()])


def precise_episodes(half_width: float, scale: float, episodes: int) -> int:
    """The episodes that take a Monte Carlo estimate whose 95% half width is
    ``half_width`` after ``episodes`` to ``PRECISION * scale`` (half widths shrink as one
    over the root of the episodes; ``PRECISION_MARGIN`` more, at most ``MAX_EPISODES``);
    ``episodes`` itself where it is precise enough."""
    if half_width <= PRECISION * abs(scale):
        return episodes
    ratio = half_width / max(PRECISION * abs(scale), 1e-12)
    return min(MAX_EPISODES, max(episodes + 1,
                                 math.ceil(episodes * ratio ** 2 * PRECISION_MARGIN)))


def precisely(score, episodes: int, obstacles):
    """``score(n, routes)`` -> (result, 95% half width, reference - uniform range), run with
    ``episodes`` and again with as many as ``precise_episodes`` asks until it is precise
    (or at ``MAX_EPISODES``), each time with fresh ``geo.Routes`` (PointBot, where
    ``obstacles`` is not None); returns (result, episodes, routes)."""
    n = episodes
    while True:
        routes = None if obstacles is None else geo.Routes(obstacles, keep=PATHS_KEPT)
        result, half_width, scale = score(n, routes)
        more = precise_episodes(half_width, scale, n)
        if more <= n or n >= MAX_EPISODES:
            return result, n, routes
        n = more


def score_reference(folder: Path, episodes: int, obstacles) -> dict:
    """The reference policy's Monte Carlo objective (its own check, ``CHECK_SEED``, with
    ``episodes`` or as many more as ``PRECISION`` asks), the chain's exact objective, the
    uniform baseline's objective and (PointBot, where ``obstacles`` is not None) the
    routes."""
    from lp.reference import Reference

    ref = Reference.load(folder)
    base = uniform_gap(ref, episodes=episodes, seed=SCORE_SEED)

    def score(n, routes):
        check = ref.check(episodes=n, seed=CHECK_SEED, observe=routes)
        return check, check["mc_half_width"], check["mc_objective"] - base["objective"]

    check, n, routes = precisely(score, episodes, obstacles)
    return {"alpha": ref.alpha, "lam": ref.lam, "states": ref.states,
            "chain_objective": ref.objective, "objective": check["mc_objective"],
            "half_width": check["mc_half_width"], "episodes": n,
            "expected_return": check["mc_expected_return"], "cvar": check["mc_cvar"],
            "uniform_objective": base["objective"],
            "uniform_half_width": base["objective_half_width"]} | _routes(routes, n)


def score_run(run: Path, folder: Path, ref_row: dict, episodes: int, obstacles) -> dict:
    """A trained run scored against its reference (``SCORE_SEED``, with ``episodes`` or
    as many more as ``PRECISION`` asks): objective with its 95% interval, gap and relative
    gap (``relative_gaps``), routes."""
    def score(n, routes):
        gap = run_gap(run, folder, episodes=n, seed=SCORE_SEED, observe=routes)
        return (gap, gap["objective_half_width"],
                ref_row["objective"] - ref_row["uniform_objective"])

    gap, n, routes = precisely(score, episodes, obstacles)
    row = {"objective": gap["objective"], "half_width": gap["objective_half_width"],
           "episodes": n, "expected_return": gap["expected_return"], "cvar": gap["cvar"]}
    return relative_gaps(row, ref_row) | _routes(routes, n)


def relative_gaps(row: dict, ref_row: dict) -> dict:
    """``row`` (a scored policy) with its gap to the reference of ``ref_row``, the relative
    gap and that one's 95% half width (of both Monte Carlo estimates)."""
    best, base = ref_row["objective"], ref_row["uniform_objective"]
    half = math.hypot(row["half_width"], ref_row["half_width"])
    return row | {"gap": best - row["objective"],
                  "relative_gap": relative_gap(best, base, row["objective"]),
                  "relative_gap_half_width": half / max(best - base, 1e-12)}


def run(figure: int, seeds, resolution: int, episodes: int, train_missing: bool = True) -> Path:
    env, algo, settings = FIGURES[figure]
    obstacles = get_model(env).obstacles if env.startswith("PointBot") else None
    path = OUT / f"gaps-fig{figure:02d}.json"
    saved = read_json(path, "the gaps file") if path.exists() else {}
    if saved and (saved["resolution"], saved["episodes"]) != (resolution, episodes):
        print(f"{path} holds resolution {saved['resolution']}, {saved['episodes']} episodes: "
              f"starting afresh", flush=True)
        saved = {}
    result = saved or {"figure": figure, "env": env, "algo": algo, "gamma": 0.99,
                       "resolution": resolution, "episodes": episodes, "references": [],
                       "runs": []}
    epochs = training_epochs(env, algo)
    if result.get("epochs") != epochs:
        if result["runs"]:  # scores of runs with another budget: the references still hold
            print(f"{path} scored runs of {result.get('epochs', 'another number of')} "
                  f"epochs: scoring the {epochs}-epoch runs afresh", flush=True)
        result["epochs"], result["runs"], result["sweep"] = epochs, [], []
    folders = references(env, settings, resolution, episodes)
    # rows scored before PRECISION was asked of every policy, wider than it: afresh
    result["references"] = [r for r in result["references"] if "episodes" in r
                            or r["half_width"] <= PRECISION * (r["objective"]
                                                               - r["uniform_objective"])]
    done = {(r["alpha"], r["lam"]) for r in result["references"]}
    for setting in settings:
        if setting not in done:
            # a setting whose folder another one has scored already: the same row
            twin = next((r for r in result["references"]
                         if folders[(r["alpha"], r["lam"])] == folders[setting]), None)
            row = dict(twin) if twin else score_reference(folders[setting], episodes,
                                                          obstacles)
            result["references"].append(row | {"alpha": setting[0]})
            write_json(path, result, compact=True)
            r = result["references"][-1]
            print(f"reference alpha {r['alpha']:g} lam {r['lam']:g}: {r['objective']:.2f} "
                  f"+- {r['half_width']:.2f} ({r.get('route', '-')}, "
                  f"{r.get('episodes', episodes):,} episodes), uniform "
                  f"{r['uniform_objective']:.1f}", flush=True)
    runs = train(env, algo, settings, seeds, train_missing)
    ref_rows = {(r["alpha"], r["lam"]): r for r in result["references"]}
    scale = {key: r["objective"] - r["uniform_objective"] for key, r in ref_rows.items()}
    result["runs"] = [r for r in result["runs"] if "episodes" in r or r["half_width"]
                      <= PRECISION * scale[(r["alpha"], r["lam"])]]
    for row in result["references"] + result["runs"]:
        row.setdefault("episodes", episodes)
    done = {(r["alpha"], r["lam"], r["seed"]) for r in result["runs"]}
    scored = {(runs[(r["alpha"], r["lam"], r["seed"])], folders[(r["alpha"], r["lam"])]): r
              for r in result["runs"] if (r["alpha"], r["lam"], r["seed"]) in runs}
    for (alpha, lam, seed), run_folder in runs.items():
        if (alpha, lam, seed) in done:
            continue
        # alphas that share a run and a reference (``solved_alpha``) share the score
        key = {"alpha": alpha, "lam": lam, "seed": seed}
        twin = scored.get((run_folder, folders[(alpha, lam)]))
        scores = twin or score_run(run_folder, folders[(alpha, lam)], ref_rows[(alpha, lam)],
                                   episodes, obstacles)
        row = key | {name: value for name, value in scores.items() if name not in key}
        scored[(run_folder, folders[(alpha, lam)])] = row
        result["runs"].append(row)
        write_json(path, result, compact=True)
        print(f"{algo} alpha {alpha:g} lam {lam:g} seed {seed}: {row['objective']:.2f} +- "
              f"{row['half_width']:.2f}, relative gap {row['relative_gap']:.4f} "
              f"({row.get('route', '-')}, {row.get('episodes', episodes):,} episodes)",
              flush=True)
    greedy = {}  # (run, reference folder): the mean action's score, once per pair
    for row in result["runs"]:
        pair = (runs[(row["alpha"], row["lam"], row["seed"])],
                folders[(row["alpha"], row["lam"])])
        if "mean_action_objective" in row:
            greedy.setdefault(pair, row)
            continue
        if pair not in greedy:
            # the same network acting by its mean (or most likely) action: how much of the
            # gap is the policy's own noise rather than its route
            score = run_gap(*pair, episodes=row.get("episodes", episodes), seed=SCORE_SEED,
                            deterministic=True)
            greedy[pair] = {"mean_action_objective": score["objective"],
                            "mean_action_half_width": score["objective_half_width"]}
        row["mean_action_objective"] = greedy[pair]["mean_action_objective"]
        row["mean_action_half_width"] = greedy[pair]["mean_action_half_width"]
        write_json(path, result, compact=True)
    best_of_seed_sweeps(result, runs, folders, ref_rows, episodes, obstacles, path)
    # every gap against the reference rows as they are now (a reference scored afresh)
    for row in result["runs"] + result["sweep"]:
        row.update(relative_gaps(row, ref_rows[(row["alpha"], row["lam"])]))
    write_json(path, result, compact=True)
    return path


def best_of_seed_sweeps(result, runs, folders, ref_rows, episodes, obstacles, path):
    """``result["sweep"]``: at each (alpha, lam, seed) the best policy of that seed's lam
    sweep at alpha (``broil.evaluation.best_of_sweep``), chosen by every run's E and CVaR
    measured on episodes of its own (``SELECT_SEED``; no reference, and not the episodes
    that score it), then scored at lam as a run is (``score_run``). Resumable."""
    from broil.evaluation import best_of_sweep

    measured = {}  # (run, alpha's folder): (E, CVaR), once per pair
    for row in result["runs"]:
        setting = (row["alpha"], row["lam"])
        pair = (runs[setting + (row["seed"],)], folders[setting].parent)
        if "select_expected_return" in row:
            measured.setdefault(pair, (row["select_expected_return"], row["select_cvar"]))
            continue
        if pair not in measured:
            gap = run_gap(pair[0], folders[setting], episodes=episodes, seed=SELECT_SEED)
            measured[pair] = (gap["expected_return"], gap["cvar"])
        row["select_expected_return"], row["select_cvar"] = measured[pair]
        write_json(path, result, compact=True)
    result.setdefault("sweep", [])
    kept = {(r["alpha"], r["lam"], r["seed"]): r for r in result["sweep"]}
    scored = {(runs[(r["alpha"], r["chosen_lam"], r["seed"])],
               folders[(r["alpha"], r["lam"])]): r for r in result["sweep"]}
    groups: dict = {}
    for row in result["runs"]:
        groups.setdefault((row["alpha"], row["seed"]), []).append(row)
    for (alpha, seed), group in sorted(groups.items()):
        group = sorted(group, key=lambda r: r["lam"])
        picks = best_of_sweep([r["select_expected_return"] for r in group],
                              [r["select_cvar"] for r in group], [r["lam"] for r in group])
        for target, pick in zip(group, picks, strict=True):
            chosen, key = group[pick], (alpha, target["lam"], seed)
            if chosen is not target and kept.get(key, {}).get("chosen_lam") == chosen["lam"]:
                continue
            pair = (runs[(alpha, chosen["lam"], seed)], folders[(alpha, target["lam"])])
            if chosen is target:
                scores = target
            else:
                scores = scored.get(pair) or score_run(*pair, ref_rows[(alpha, target["lam"])],
                                                       episodes, obstacles)
            fields = ("objective", "half_width", "episodes", "expected_return", "cvar",
                      "route", "routes")  # the paths drawn are the runs' own
            row = {"alpha": alpha, "lam": target["lam"], "seed": seed,
                   "chosen_lam": chosen["lam"]} | {k: scores[k] for k in fields
                                                   if k in scores}
            row = relative_gaps(row, ref_rows[(alpha, target["lam"])])
            if kept.get(key) == row:
                continue
            scored[pair] = kept[key] = row
            result["sweep"] = sorted(kept.values(), key=lambda r: (r["alpha"], r["lam"],
                                                                   r["seed"]))
            write_json(path, result, compact=True)
            print(f"best of seed {seed}'s sweep at alpha {alpha:g} lam {target['lam']:g}: "
                  f"lam {chosen['lam']:g}'s policy, relative gap {row['relative_gap']:.4f}",
                  flush=True)


# ----------------------------------------------------------------- the report
def route_change(rows: list[dict]) -> float | None:
    """The smallest lam from which on every lam takes lam = 1's route (None without
    routes or without lam 1)."""
    rows = sorted(rows, key=lambda r: r["lam"])
    if not rows or "route" not in rows[-1] or rows[-1]["lam"] != 1.0:
        return None
    change = rows[-1]["lam"]
    for r in reversed(rows[:-1]):
        if r["route"] != rows[-1]["route"]:
            break
        change = r["lam"]
    return change


def report(figure: int) -> str:
    """The markdown table of ``gaps-figNN.json``: per (alpha, lam) the reference, the
    uniform baseline, the runs' objective over seeds and their relative gaps; on PointBot
    the routes and the lam at which they change."""
    data = read_json(OUT / f"gaps-fig{figure:02d}.json", "the gaps file")
    algo = data["algo"].upper()
    seeds = sorted({r["seed"] for r in data["runs"]})
    routes = "route" in (data["references"] or [{}])[0]
    lines = [f"Figure {figure} ({algo} on {data['env']}): reference at resolution "
             f"{data['resolution']}, {data['episodes']:,} Monte Carlo episodes per policy, "
             + (f"{data['epochs']} training epochs, " if "epochs" in data else "")
             + f"seeds {', '.join(map(str, seeds))}; objective = discounted BROIL objective "
             f"(gamma {data['gamma']:g}, no episode limit).", "",
             f"| alpha | lam | reference{' (route)' if routes else ''} | uniform | {algo} "
             f"objective, mean +- sd | relative gap, mean [95% CI] | worst seed | within "
             f"{TARGET:g} | acting by its mean action | best seed by its own objective: "
             f"relative gap |" + (f" {algo} routes |" if routes else ""),
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|" + ("---|" if routes
                                                                     else "")]
    for ref in sorted(data["references"], key=lambda r: (r["alpha"], r["lam"])):
        runs = sorted((r for r in data["runs"] if (r["alpha"], r["lam"]) == (ref["alpha"],
                                                                             ref["lam"])),
                      key=lambda r: r["seed"])
        if not runs:
            continue
        objective = seed_interval([r["objective"] for r in runs])
        gap = seed_interval([r["relative_gap"] for r in runs])
        sd = "" if objective["sd"] is None else f" +- {objective['sd']:.1f}"
        ci = "" if gap["ci95"] is None else (f" [{gap['mean'] - gap['ci95']:.4f}, "
                                             f"{gap['mean'] + gap['ci95']:.4f}]")
        within = sum(r["relative_gap"] < TARGET for r in runs)
        route = f" ({ref['route']})" if routes else ""
        greedy = [r["mean_action_objective"] for r in runs if "mean_action_objective" in r]
        greedy = f"{np.mean(greedy):.1f}" if len(greedy) == len(runs) else "-"
        # restarts, chosen without the reference: the seed whose policy scores best on
        # the objective itself (its Monte Carlo estimate)
        best = max(runs, key=lambda r: r["objective"])
        lines.append(
            f"| {ref['alpha']:g} | {ref['lam']:g} | {ref['objective']:.1f}{route} | "
            f"{ref['uniform_objective']:.0f} | {objective['mean']:.1f}{sd} | "
            f"{gap['mean']:.4f}{ci} | {max(r['relative_gap'] for r in runs):.4f} | "
            f"{within} / {len(runs)} | {greedy} | {best['relative_gap']:.4f} (seed "
            f"{best['seed']}) |"
            + (f" {', '.join(r['route'] for r in runs)} |" if routes else ""))
    lines.append("")
    if routes:
        changes = [route_change([r for r in data["runs"] if r["seed"] == s]) for s in seeds]
        lines.append(f"Route change (the smallest lam from which on every lam takes lam "
                     f"1's route; - until lam 1 is scored): reference "
                     f"{_lam(route_change(data['references']))}; {algo} "
                     + ", ".join(f"seed {s}: {_lam(c)}" for s, c in zip(seeds, changes,
                                                                        strict=True)) + ".")
    scale = {(r["alpha"], r["lam"]): max(r["objective"] - r["uniform_objective"], 1e-12)
             for r in data["references"]}
    half = max(r["half_width"] / scale[(r["alpha"], r["lam"])]
               for r in data["references"] + data["runs"])
    worst = max(r["relative_gap_half_width"] for r in data["runs"])
    scored = data["references"] + data["runs"]
    counts = [r.get("episodes", data["episodes"]) for r in scored]
    wide = [r for r in scored if r["half_width"] > PRECISION * scale[(r["alpha"], r["lam"])]]
    lines.append(f"Monte Carlo precision: every policy's 95% half width (the reference's and "
                 f"each run's) is at most {PRECISION:g} of its reference - uniform range"
                 + (f" ({half:.4f} at most)" if not wide else
                    f" but for {len(wide)} polic{'y' if len(wide) == 1 else 'ies'} that the "
                    f"cap of {MAX_EPISODES:,} episodes leaves at {half:.4f} at most (relative "
                    f"gap " + ", ".join(f"{r['relative_gap']:.2f}" for r in wide
                                        if "seed" in r) + ")")
                 + f", with {min(counts):,} to {max(counts):,} episodes a policy; a run's "
                 f"relative gap is known to +- {worst:.4f} at worst.")
    if data.get("sweep"):
        lines += ["", *sweep_report(data, algo, routes)]
    lines += ["", *CLAIMS[figure](data)]
    return "\n".join(lines)


def sweep_report(data: dict, algo: str, routes: bool) -> list[str]:
    """The table of the best of each seed's lam sweep (``best_of_seed_sweeps``)."""
    seeds = sorted({r["seed"] for r in data["sweep"]})
    lines = [f"The best of each seed's lam sweep: at each lam, the seed's {algo} policy (of "
             f"its runs at every lam of the figure) with the best objective at that lam, by "
             f"its E and CVaR measured on episodes of their own (`broil.evaluation."
             f"best_of_sweep`; no reference), scored as the runs are.", "",
             f"| alpha | lam | lam of the policy chosen, seeds {', '.join(map(str, seeds))} | "
             f"objective, mean +- sd | relative gap, mean [95% CI] | worst seed | within "
             f"{TARGET:g} |" + (" routes |" if routes else ""),
             "|---:|---:|---|---:|---:|---:|---:|" + ("---|" if routes else "")]
    for alpha, lam in sorted({(r["alpha"], r["lam"]) for r in data["sweep"]}):
        rows = sorted((r for r in data["sweep"] if (r["alpha"], r["lam"]) == (alpha, lam)),
                      key=lambda r: r["seed"])
        objective = seed_interval([r["objective"] for r in rows])
        gap = seed_interval([r["relative_gap"] for r in rows])
        sd = "" if objective["sd"] is None else f" +- {objective['sd']:.1f}"
        ci = "" if gap["ci95"] is None else (f" [{gap['mean'] - gap['ci95']:.4f}, "
                                             f"{gap['mean'] + gap['ci95']:.4f}]")
        chosen = ", ".join(f"{r['chosen_lam']:g}" for r in rows)
        lines.append(f"| {alpha:g} | {lam:g} | {chosen} | {objective['mean']:.1f}{sd} | "
                     f"{gap['mean']:.4f}{ci} | "
                     f"{max(r['relative_gap'] for r in rows):.4f} | "
                     f"{sum(r['relative_gap'] < TARGET for r in rows)} / {len(rows)} |"
                     + (f" {', '.join(r['route'] for r in rows)} |" if routes else ""))
    own = sum(r["relative_gap"] < TARGET for r in data["runs"])
    best = sum(r["relative_gap"] < TARGET for r in data["sweep"])
    replaced = sum(r["chosen_lam"] != r["lam"] for r in data["sweep"])
    lines += ["", f"Within {TARGET:g}: {own} of {len(data['runs'])} runs at their own lam; "
                  f"{best} of {len(data['sweep'])} as the best of their seed's sweep, where "
                  f"{replaced} take another lam's policy."]
    return lines


#: the lams below which the paper's Figure 9 PPO stays out of the obstacle (section 6.3.3)
PAPER_RISK_AVERSE_LAMS = (0.0, 0.04, 0.08, 0.12)


def claims_fig9(data: dict) -> list[str]:
    """Figure 9's claims (section 6.3.3, qualitative: the paper gives no numbers) against
    the runs and the reference: where the policy starts to go through the obstacle, and
    that the risk-averse lams keep out of it."""
    seeds = sorted({r["seed"] for r in data["runs"]})
    changes = [route_change([r for r in data["runs"] if r["seed"] == s]) for s in seeds]
    reference_change = route_change(data["references"])
    starts = ", ".join(map(_lam, changes))
    agree = sum(c is not None and 0.12 < c <= 0.16 for c in changes)
    averse = [r for r in data["runs"] if r["lam"] in PAPER_RISK_AVERSE_LAMS]
    out_of_it = sum(r["routes"]["through"] < 0.5 for r in averse)
    through = seed_interval([r["routes"]["through"] for r in averse]) if averse else None
    reference_through = max((r["routes"]["through"] for r in data["references"]
                             if r["lam"] in PAPER_RISK_AVERSE_LAMS), default=float("nan"))
    rows = [
        ("alpha 0.95: from lam about 0.13 on, PPO goes through the obstacle",
         f"PPO's route changes to lam 1's at lam {starts} (seeds {', '.join(map(str, seeds))}); "
         f"the reference's at {_lam(reference_change)}",
         verdict(agree, len(changes)) + " (the reference says the switch belongs at "
         f"{_lam(reference_change)} here)"),
        ("lam < 0.13 is risk-averse: it keeps out of the obstacle",
         f"{out_of_it} of {len(averse)} runs at lam <= 0.12 take another route than through "
         f"(episodes through: {through['mean']:.2f} on average); the reference's "
         f"episodes through at those lams: at most {reference_through:.2f}"
         if averse else "no runs",
         verdict(out_of_it, len(averse))),
    ]
    return _claims(9, "section 6.3.3", rows)



def _claims(figure: int, where: str, rows) -> list[str]:
    return [f"The paper's claims on Figure {figure} ({where}, qualitative: it gives no "
            "numbers) against these runs and the reference:", "",
            "| the paper says | here | verdict |", "|---|---|---|",
            *[f"| {a} | {b} | {c} |" for a, b, c in rows]]


def cartpole_time_left(expected_return: float, cvar: float, alpha: float) -> float:
    """The share of a CartPole policy's discounted time spent left of x = 0, from its
    expected return and CVaR_alpha under section 6.2's posterior (``CARTPOLE``: reward 1
    left; right 2 or -2): the two are linear in the discounted times (left, right), and with
    right >= 0 the -2 hypothesis is the worse, which fixes the CVaR's tail weights."""
    posterior = CARTPOLE.posterior
    worst_last = tail_weights(np.array([1.0, 0.0]), posterior.probs, alpha)  # h2 <= h1
    left, right = np.linalg.solve(np.vstack([posterior.probs, worst_last]) @ posterior.weights,
                                  [expected_return, cvar])
    return float(left / (left + right))


#: how far a quantity may move against a claimed ordering and still count as a tie: the
#: share of time left (Monte Carlo noise of 4,000 episodes is about 0.002), the expected
#: return relative to its size
SHARE_TIE, RETURN_TIE = 0.01, 0.01


def _ordered(values, tie: float) -> bool:
    """Whether ``values`` never rise by more than ``tie`` from one to the next."""
    return all(b <= a + tie for a, b in zip(values, values[1:], strict=False))


def _mean_share(rows, alpha, lam) -> float:
    return float(np.mean([cartpole_time_left(r["expected_return"], r["cvar"], alpha)
                          for r in rows if (r["alpha"], r["lam"]) == (alpha, lam)]))


def claims_fig1(data: dict) -> list[str]:
    """Figure 1 (section 6.2): at alpha 0.95 the cart stays left of the y-axis more as lam
    decreases; per seed and for the reference, the share of discounted time left."""
    lams = sorted({r["lam"] for r in data["runs"]})
    seeds = sorted({r["seed"] for r in data["runs"]})
    alpha = data["runs"][0]["alpha"]
    shares = {s: [_mean_share([r for r in data["runs"] if r["seed"] == s], alpha, lam)
                  for lam in lams] for s in seeds}
    reference = [_mean_share(data["references"], alpha, lam) for lam in lams]
    held = sum(_ordered(v, SHARE_TIE) for v in shares.values())
    lam_text = "/".join(f"{lam:g}" for lam in lams)
    here = (f"share of discounted time left at lam {lam_text}: "
            + "; ".join(f"seed {s} " + "/".join(f"{x:.2f}" for x in v)
                        for s, v in shares.items())
            + f"; the reference {'/'.join(f'{x:.2f}' for x in reference)}")
    note = "" if _ordered(reference, SHARE_TIE) else " (the reference does not order so)"
    return _claims(1, "section 6.2", [
        ("the cart stays to the left of the y-axis more as lam decreases", here,
         verdict(held, len(seeds)) + f" ({held} of {len(seeds)} seeds){note}")])


def claims_fig2(data: dict) -> list[str]:
    """Figure 2 (section 6.2): a higher alpha lowers the expected return; CVaR is a lower
    bound of the expected return; a higher alpha and a lower lam make the policy safer
    (more time left of the y-axis)."""
    runs, refs = data["runs"], data["references"]
    alphas = sorted({r["alpha"] for r in runs})
    lams = sorted({r["lam"] for r in runs})
    seeds = sorted({r["seed"] for r in runs})
    averse = [lam for lam in lams if lam < 1]  # at lam 1 alpha is not in the objective

    def value(rows, alpha, lam, key):
        return float(np.mean([r[key] for r in rows if (r["alpha"], r["lam"]) == (alpha, lam)]))

    def falls_with_alpha(rows, lam):
        returns = [value(rows, a, lam, "expected_return") for a in alphas]
        return _ordered(returns, RETURN_TIE * max(abs(x) for x in returns))

    series = [(s, lam) for s in seeds for lam in averse]
    by_seed = {s: [r for r in runs if r["seed"] == s] for s in seeds}
    held_return = sum(falls_with_alpha(by_seed[s], lam) for s, lam in series)
    ref_return = sum(falls_with_alpha(refs, lam) for lam in averse)
    bound = sum(r["cvar"] <= r["expected_return"] + 1e-9 for r in runs)

    def safer(rows):
        """Neighbouring pairs along alpha (lam < 1) and along lam in which the share of
        time left moves the claimed way (or ties), and their number."""
        share = {(a, lam): _mean_share(rows, a, lam) for a in alphas for lam in lams}
        pairs = [((a, lam), (b, lam)) for lam in averse
                 for a, b in zip(alphas, alphas[1:], strict=False)]
        pairs += [((a, y), (a, x)) for a in alphas
                  for x, y in zip(lams, lams[1:], strict=False)]
        return sum(share[hi] + SHARE_TIE >= share[lo] for lo, hi in pairs), len(pairs)

    held_safe = [safer(by_seed[s]) for s in seeds]
    ref_safe = safer(refs)
    lam_text = ", ".join(f"{lam:g}" for lam in averse)
    return _claims(2, "section 6.2", [
        ("a higher alpha lowers the expected return",
         f"the expected return does not rise with alpha ({', '.join(map(str, alphas))}) in "
         f"{held_return} of {len(series)} (seed, lam) series at lam {lam_text}; the "
         f"reference's in {ref_return} of {len(averse)}",
         verdict(held_return, len(series))),
        ("CVaR is a lower bound of the expected return",
         f"{bound} of {len(runs)} runs", verdict(bound, len(runs)) + " (it holds for every "
         "policy: the CVaR is a mean over the worst part of the posterior)"),
        ("a higher alpha and a lower lam keep the cart left of the y-axis (safer)",
         f"of the neighbouring settings (alpha up at lam < 1, lam down), the share of time "
         f"left does not fall in {sum(h for h, _ in held_safe)} of "
         f"{sum(n for _, n in held_safe)} (3 seeds); the reference's in {ref_safe[0]} of "
         f"{ref_safe[1]}",
         verdict(sum(h for h, _ in held_safe), sum(n for _, n in held_safe))),
    ])


def _leaves(path: np.ndarray) -> bool:
    """Whether a path leaves the figure's bounds or gets farther from the goal than it
    started: the paper's "move in the opposite direction of the goal"."""
    x_min, x_max, y_min, y_max = geo.ARENA
    outside = ((path[:, 0] < x_min) | (path[:, 0] > x_max) | (path[:, 1] < y_min)
               | (path[:, 1] > y_max)).any()
    distance = np.hypot(*(path - np.array(geo.GOAL)).T)
    return bool(outside or distance.max() > distance[0] + geo.GOAL_RADIUS)


def _wanders(rows) -> tuple[int, int]:
    """Kept paths of ``rows`` that leave the bounds or move away from the goal, of all."""
    paths = [decode_path(p) for r in rows for p in r["paths"]]
    return sum(map(_leaves, paths)), len(paths)


def _path_length(row) -> float:
    """The mean length of a row's kept paths (their kept points: a lower bound)."""
    return float(np.mean([np.hypot(*np.diff(decode_path(p), axis=0).T).sum()
                          for p in row["paths"]]))


def claims_fig10(data: dict) -> list[str]:
    """Figure 10 (section 6.3.3): VPG's policies at lam 0 and 0.04 are too risk-averse:
    they move away from the goal, around the obstacle, or out of the figure's bounds."""
    low = [r for r in data["runs"] if r["lam"] in (0.0, 0.04)]
    wander, paths = _wanders(low)
    ref_wander, ref_paths = _wanders([r for r in data["references"]
                                      if r["lam"] in (0.0, 0.04)])
    runs_wandering = sum(_wanders([r])[0] > 0 for r in low)
    return _claims(10, "section 6.3.3", [
        ("at lam 0 and 0.04 the policy moves away from the goal, some paths leaving the "
         "figure's bounds: too risk-averse",
         f"{wander} of {len(low) * PATHS_KEPT} kept paths at lam 0 and 0.04 leave the "
         f"bounds or move away from the goal ({runs_wandering} of {len(low)} runs); the "
         f"reference's: {ref_wander} of {ref_paths}",
         verdict(runs_wandering, len(low)) + (" (the optimum does not: it is the policy "
                                              "gradient, not risk aversion)"
                                              if ref_wander == 0 else "")),
    ])


def claims_fig11(data: dict) -> list[str]:
    """Figure 11 (section 6.3.3): with a second obstacle below, VPG takes no dramatic
    turns and a more direct route to the goal than in Figure 10."""
    other = read_json(OUT / "gaps-fig10.json", "Figure 10's gaps file")
    before = {(r["lam"], r["seed"]): r for r in other["runs"]}
    pairs = [(before[(r["lam"], r["seed"])], r) for r in data["runs"]
             if (r["lam"], r["seed"]) in before]
    shorter = sum(_path_length(b) < _path_length(a) for a, b in pairs)
    wander, paths = _wanders(data["runs"])
    wander_before, paths_before = _wanders([a for a, _ in pairs])
    length = np.mean([_path_length(b) for _, b in pairs])
    length_before = np.mean([_path_length(a) for a, _ in pairs])
    return _claims(11, "section 6.3.3", [
        ("with the second obstacle the policy takes no dramatic turns and a more direct "
         "route to the goal",
         f"kept paths that leave the bounds or move away from the goal: {wander} of "
         f"{paths}, against {wander_before} of {paths_before} in Figure 10; the paths are "
         f"shorter than Figure 10's at the same (lam, seed) in {shorter} of {len(pairs)} "
         f"runs (mean length {length:.0f} against {length_before:.0f})",
         verdict(shorter, len(pairs))),
    ])


CLAIMS = {1: claims_fig1, 2: claims_fig2, 9: claims_fig9, 10: claims_fig10,
          11: claims_fig11}


def _lam(lam) -> str:
    return "-" if lam is None else f"{lam:g}"


def plot(figure: int) -> Path:
    """PointBot: the reference policy's paths (blue) beside each seed's at every lam."""
    data = read_json(OUT / f"gaps-fig{figure:02d}.json", "the gaps file")
    if not data["env"].startswith("PointBot"):
        raise ValueError(f"Figure {figure} is of {data['env']}: only PointBot's have paths")
    obstacles = get_model(data["env"]).obstacles
    refs = sorted(data["references"], key=lambda r: r["lam"])
    cols = 5
    fig = Figure(figsize=(3.0 * cols, 2.3 * math.ceil(len(refs) / cols)))
    for i, ref in enumerate(refs):
        ax = fig.add_subplot(math.ceil(len(refs) / cols), cols, i + 1)
        for box in obstacles:
            ax.add_patch(_rectangle(box))
        for path in ref["paths"]:
            ax.plot(*decode_path(path).T, color="tab:blue", lw=0.8, alpha=0.7)
        runs = sorted((r for r in data["runs"] if r["lam"] == ref["lam"]),
                      key=lambda r: r["seed"])
        for r in runs:
            for path in r["paths"]:
                ax.plot(*decode_path(path).T, color=SEED_COLORS[r["seed"] % len(SEED_COLORS)],
                        lw=0.8, alpha=0.7)
        ax.plot(*geo.GOAL, "o", color="green", ms=6, alpha=0.5)
        ax.set_xlim(geo.ARENA[0], geo.ARENA[1])
        ax.set_ylim(geo.ARENA[2], geo.ARENA[3])
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
        gap = ", ".join(f"{r['relative_gap']:.3f}" for r in runs)
        ax.set_title(f"lam {ref['lam']:g}: gaps {gap}", fontsize=7)
    colors = ", ".join(f"seed {s} {SEED_COLORS[s % len(SEED_COLORS)].split(':')[1]}"
                       for s in sorted({r["seed"] for r in data["runs"]}))
    fig.suptitle(f"Figure {figure}'s {data['algo'].upper()} ({colors}) against the exact "
                 f"reference (blue, resolution {data['resolution']})", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, OUT / f"gaps-fig{figure:02d}.png")


def _rectangle(box):
    from matplotlib.patches import Rectangle

    return Rectangle((box.x_min, box.y_min), box.x_max - box.x_min, box.y_max - box.y_min,
                     color="tab:red", alpha=0.3, lw=0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--figure", type=int, choices=sorted(FIGURES), default=9,
                        help="which figure's policies (default %(default)s)")
    parser.add_argument("--seeds", default="0,1,2", help="training seeds (default 0,1,2)")
    parser.add_argument("--resolution", type=int, default=3,
                        help="reference resolution (default 3: 203k states, about 1.5 min "
                             "per lam on 2 cores)")
    parser.add_argument("--episodes", type=int, default=None,
                        help="Monte Carlo episodes per policy (default: the figure's, "
                             + ", ".join(f"{n:,} for Figure {f}" for f, n in EPISODES.items())
                             + f", else {DEFAULT_EPISODES:,})")
    parser.add_argument("--no-train", action="store_true",
                        help="score only the runs trained already (while they train "
                             "elsewhere)")
    parser.add_argument("--report", action="store_true",
                        help="print the table and draw the figure from the saved scores")
    args = parser.parse_args(argv)
    if args.report:
        print(report(args.figure))
        if FIGURES[args.figure][0].startswith("PointBot"):
            print(f"wrote {plot(args.figure)}")
        return 0
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    if args.episodes is not None and args.episodes < 2:
        parser.error(f"--episodes must be at least 2, got {args.episodes}")
    episodes = args.episodes or EPISODES.get(args.figure, DEFAULT_EPISODES)
    print(f"wrote {run(args.figure, seeds, args.resolution, episodes, not args.no_train)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
