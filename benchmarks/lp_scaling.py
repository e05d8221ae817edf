"""How the exact BROIL LP scales with the gridworld size and the posterior size.

For each n x n gridworld (4 actions, k = 8 one-hot cell types, absorbing goal) and each
number of posterior samples m, it builds the LP of Eq. 7 once, solves it at lam = 0.5
(alpha = 0.95), re-solves at lam = 0.25 (the compiled problem is reused, as in a
frontier sweep), and times one policy-iteration solve of the same MDP for the
posterior-mean reward (what lam = 1 costs without the LP).

    python benchmarks/lp_scaling.py                  # the README table (several minutes)
    python benchmarks/lp_scaling.py --sizes 10,60 --ms 200 --slips 0.1

Prints a markdown table; ``--out`` also saves it with the raw numbers as JSON.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

from broil.envs import random_gridworld
from lp import BroilLP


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


COLUMNS = [
    ("grid", lambda r: f"{r['n']}x{r['n']}"), ("m", lambda r: str(r["m"])),
    ("slip", lambda r: f"{r['slip']:g}"),
    ("build s", lambda r: f"{r['build_s']:.3f}"), ("solve s", lambda r: f"{r['solve_s']:.2f}"),
    ("total s", lambda r: f"{r['total_s']:.2f}"), ("re-solve s", lambda r: f"{r['resolve_s']:.2f}"),
    ("IPM iters", lambda r: str(r["ipm_iterations"])),
    ("PI s", lambda r: f"{r['pi_s']:.3f}"), ("LP / PI", lambda r: f"{r['ratio_to_pi']:.0f}"),
    ("exact vs LP", lambda r: f"{r['rel_gap_exact_vs_lp']:.0e}"),
]


def markdown(rows) -> str:
    head = "| " + " | ".join(name for name, _ in COLUMNS) + " |"
    sep = "|" + "|".join("---:" for _ in COLUMNS) + "|"
    body = ["| " + " | ".join(f(r) for _, f in COLUMNS) + " |" for r in rows]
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
    args = parser.parse_args(argv)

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
    table = markdown(rows)
    print(f"\n{platform.processor() or platform.machine()}, {solver_versions()}\n")
    print(table)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "lp_scaling.md").write_text(table + "\n")
        (args.out / "lp_scaling.json").write_text(json.dumps(rows, indent=2))


def solver_versions() -> str:
    import clarabel
    import cvxpy

    return f"cvxpy {cvxpy.__version__}, clarabel {clarabel.__version__}"


if __name__ == "__main__":
    main()
