"""How the exact BROIL LP scales with the gridworld size and the posterior size.

For each n x n gridworld (4 actions, k = 8 one-hot cell types, absorbing goal) and each
number of posterior samples m, it builds the LP of Eq. 7 once, solves it at lam = 0.5
(alpha = 0.95), re-solves at lam = 0.25 (the compiled problem is reused, as in a
frontier sweep), and times one policy-iteration solve of the same MDP for the
posterior-mean reward (what lam = 1 costs without the LP).

    python benchmarks/lp_scaling.py                  # docs/lp-benchmark.md's table (minutes)
    python benchmarks/lp_scaling.py --sizes 10,60 --ms 200 --slips 0.1
    python benchmarks/lp_scaling.py --method colgen  # column generation, up to 1000 x 1000

With ``--method colgen`` each row is one column-generation solve at lam = 0.5 (with its
certified gap), a 21-point lam frontier on one solver (columns reused), one policy
iteration, and the LP on the same instance where the LP is within reach
(``--lp-max-n``), for the ratios.

Prints a markdown table; ``--out`` also saves it with the raw numbers as JSON.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

from broil.envs import random_gridworld
from lp import BroilColumnGeneration, BroilLP


def run_one(n: int, m: int, slip: float, solver: str, seed: int = 0) -> dict:
    t0 = time.perf_counter()
    env = random_gridworld(n, n_features=8, m=m, slip=slip, seed=seed)
    env_time = time.perf_counter() - t0
    problem = BroilLP(env.mdp, env.posterior, alpha=0.95, solver=solver)
    first = problem.solve(0.5)
    iterations = problem.problem.solver_stats.num_iters
    again = problem.solve(0.25)
    t0 = time.perf_counter()
    pi = env.mdp.policy_iteration(env.mdp.reward(env.posterior.mean_weights))
    pi_time = time.perf_counter() - t0
    total = problem.build_time + first.solve_time
    return {
        "n": n, "states": env.mdp.n_states, "m": m, "slip": slip, "solver": solver,
        "env_s": env_time, "build_s": problem.build_time, "solve_s": first.solve_time,
        "total_s": total, "resolve_s": again.solve_time, "ipm_iterations": iterations,
        "pi_s": pi_time, "pi_iterations": pi.iterations, "ratio_to_pi": total / pi_time,
        "rel_gap_exact_vs_lp": abs(first.objective - first.lp_objective)
        / max(1.0, abs(first.lp_objective)),
    }


def run_colgen(n: int, m: int, slip: float, lp_max_n: int, seed: int = 0) -> dict:
    import numpy as np

    env = random_gridworld(n, n_features=8, m=m, slip=slip, seed=seed)
    mdp, post = env.mdp, env.posterior
    t0 = time.perf_counter()
    sol = BroilColumnGeneration(mdp, post, alpha=0.95).solve(0.5)
    cg_s = time.perf_counter() - t0
    solver = BroilColumnGeneration(mdp, post, alpha=0.95)
    t0 = time.perf_counter()
    front = [solver.solve(lam) for lam in np.linspace(0, 1, 21)]
    frontier_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    mdp.policy_iteration(mdp.reward(post.mean_weights))
    pi_s = time.perf_counter() - t0
    lp_s = lp_objective = float("nan")
    if n <= lp_max_n:
        t0 = time.perf_counter()
        problem = BroilLP(mdp, post, alpha=0.95)
        lp_objective = problem.solve(0.5).objective
        lp_s = time.perf_counter() - t0
    return {
        "n": n, "states": mdp.n_states, "m": m, "slip": slip, "colgen_s": cg_s,
        "iterations": sol.iterations, "columns": sol.columns, "gap": sol.certified_gap,
        "objective": sol.objective, "frontier_s": frontier_s,
        "frontier_ratio": frontier_s / cg_s,
        "frontier_max_gap": max(f.certified_gap for f in front), "pi_s": pi_s,
        "ratio_to_pi": cg_s / pi_s, "lp_s": lp_s, "ratio_to_lp": cg_s / lp_s,
        "lp_minus_colgen": (lp_objective - sol.objective) / abs(sol.objective),
    }


COLGEN_COLUMNS = [
    ("grid", lambda r: f"{r['n']}x{r['n']}"), ("m", lambda r: str(r["m"])),
    ("slip", lambda r: f"{r['slip']:g}"), ("colgen s", lambda r: f"{r['colgen_s']:.2f}"),
    ("iters", lambda r: str(r["iterations"])), ("mixed", lambda r: str(r["columns"])),
    ("certified gap", lambda r: f"{r['gap']:.0e}"),
    ("21-lam frontier s", lambda r: f"{r['frontier_s']:.1f}"),
    ("frontier / solve", lambda r: f"{r['frontier_ratio']:.1f}"),
    ("PI s", lambda r: f"{r['pi_s']:.3f}"), ("colgen / PI", lambda r: f"{r['ratio_to_pi']:.0f}"),
    ("LP s", lambda r: "-" if r["lp_s"] != r["lp_s"] else f"{r['lp_s']:.2f}"),
    ("colgen / LP", lambda r: "-" if r["lp_s"] != r["lp_s"] else f"{r['ratio_to_lp']:.2f}"),
    ("(LP - colgen) / |f|", lambda r: "-" if r["lp_s"] != r["lp_s"]
     else f"{r['lp_minus_colgen']:.0e}"),
]


COLUMNS = [
    ("grid", lambda r: f"{r['n']}x{r['n']}"), ("m", lambda r: str(r["m"])),
    ("slip", lambda r: f"{r['slip']:g}"),
    ("build s", lambda r: f"{r['build_s']:.3f}"), ("solve s", lambda r: f"{r['solve_s']:.2f}"),
    ("total s", lambda r: f"{r['total_s']:.2f}"), ("re-solve s", lambda r: f"{r['resolve_s']:.2f}"),
    ("IPM iters", lambda r: str(r["ipm_iterations"])),
    ("PI s", lambda r: f"{r['pi_s']:.3f}"), ("LP / PI", lambda r: f"{r['ratio_to_pi']:.0f}"),
    ("exact vs LP", lambda r: f"{r['rel_gap_exact_vs_lp']:.0e}"),
]


def markdown(rows, columns=None) -> str:
    columns = columns or COLUMNS
    head = "| " + " | ".join(name for name, _ in columns) + " |"
    sep = "|" + "|".join("---:" for _ in columns) + "|"
    body = ["| " + " | ".join(f(r) for _, f in columns) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def _ints(text):
    return [int(v) for v in text.split(",")]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=_ints, default=[10, 20, 40, 60, 80, 100, 150],
                        help="grid side lengths n (default 10,20,40,60,80,100,150)")
    parser.add_argument("--ms", type=_ints, default=[100, 200, 1000, 10000],
                        help="posterior sizes m (default 100,200,1000,10000)")
    parser.add_argument("--slips", default="0,0.1",
                        help="slip probabilities to run (default 0,0.1)")
    parser.add_argument("--solver", default="clarabel", choices=["clarabel", "highs"])
    parser.add_argument("--max-seconds", type=float, default=60.0,
                        help="skip larger m for a size once a solve took longer (default 60)")
    parser.add_argument("--out", type=Path, default=None, help="save table and JSON here")
    parser.add_argument("--method", default="lp", choices=["lp", "colgen"])
    parser.add_argument("--lp-max-n", type=int, default=100,
                        help="colgen: also time the LP up to this grid size (default 100)")
    args = parser.parse_args(argv)
    if args.method == "colgen":
        return main_colgen(args)

    rows = []
    for slip in (float(s) for s in args.slips.split(",")):
        for n in args.sizes:
            for m in args.ms:
                row = run_one(n, m, slip, args.solver)
                rows.append(row)
                print(f"  {n}x{n} m={m} slip={slip}: total {row['total_s']:.2f} s "
                      f"({row['ipm_iterations']} IPM iterations), PI {row['pi_s']:.3f} s",
                      flush=True)
                if row["total_s"] > args.max_seconds:
                    break
    report(rows, COLUMNS, args.out, "lp_scaling")


def report(rows, columns, out, stem) -> None:
    """Print the markdown table (with the machine and solver versions); save it and the
    raw rows under ``out`` when given."""
    table = markdown(rows, columns)
    print(f"\n{platform.processor() or platform.machine()}, {solver_versions()}\n")
    print(table)
    if out:
        out.mkdir(parents=True, exist_ok=True)
        (out / f"{stem}.md").write_text(table + "\n")
        (out / f"{stem}.json").write_text(json.dumps(rows, indent=2))


def main_colgen(args):
    sizes = args.sizes if args.sizes != [10, 20, 40, 60, 80, 100, 150] else [
        20, 100, 300, 1000]
    ms = args.ms if args.ms != [100, 200, 1000, 10000] else [1000, 10000]
    rows = []
    for slip in (float(s) for s in args.slips.split(",")):
        for n in sizes:
            for m in ms:
                row = run_colgen(n, m, slip, args.lp_max_n)
                rows.append(row)
                print(f"  {n}x{n} m={m} slip={slip}: colgen {row['colgen_s']:.2f} s "
                      f"({row['iterations']} iterations, gap {row['gap']:.1e}), frontier "
                      f"{row['frontier_s']:.1f} s, PI {row['pi_s']:.2f} s, LP "
                      f"{row['lp_s']:.2f} s", flush=True)
    report(rows, COLGEN_COLUMNS, args.out, "colgen_scaling")


def solver_versions() -> str:
    import clarabel
    import cvxpy

    return f"cvxpy {cvxpy.__version__}, clarabel {clarabel.__version__}"


if __name__ == "__main__":
    main()
