"""``broil frontier``: expected return against CVaR of exact BROIL over a grid of lam."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from broil.app.commands import SUMMARIES
from broil.app.commands.common import (
    LAM_HELP,
    add_exact_solver_flags,
    colgen_note,
    lams_arg,
    print_table,
    risk_note,
    solution_row,
    table_columns,
    tabular_problem,
)
from broil.choices import DEFAULT_LAMS
from broil.io import write_json


def add_parser(subparsers):
    """Add ``broil frontier`` to ``subparsers``; returns its parser."""
    parser = subparsers.add_parser(
        "frontier", help=SUMMARIES["frontier"],
        description="Solve exact BROIL over a grid of lam at one alpha; print the table and "
                    "write the frontier plot.")
    add_exact_solver_flags(parser, lam=False)
    parser.add_argument("--lams", type=lams_arg, default=None,
                        help="comma-separated lam values (default: 0, 0.05, ..., 1). "
                        + LAM_HELP)
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    """``broil frontier``: the exact frontier over lam with the baselines; prints the
    rows, writes the plot. Returns the exit status; ``ValueError`` for a bad ``--lams``."""
    from broil.plots import plot_frontier
    from lp import baselines, exact_frontier, frontier

    env = tabular_problem(args)
    out = args.out or Path("results") / f"frontier-{args.env}"
    lams = DEFAULT_LAMS if args.lams is None else args.lams
    print(f"{env.name}: {env.mdp}, posterior of m={env.posterior.m} rewards, alpha={args.alpha}")
    start = time.perf_counter()

    def progress(i, n, sol):
        print(f"\r  solved {i}/{n} (lam={sol.lam:g})", end="", file=sys.stderr, flush=True)

    front = frontier(env.mdp, env.posterior, args.alpha, lams, solver=args.solver,
                     method=args.method, progress=progress, risk=args.risk, beta=args.beta)
    print(file=sys.stderr)
    rows = [solution_row(env, s) for s in front.solutions]
    print_table(rows, table_columns(rows[0]))
    print(risk_note(env))
    if colgen_note(rows):
        print(colgen_note(rows))
    if args.risk == "erm":
        return _erm_outputs(env, args, out, front, rows, start)
    base = baselines(env.mdp, env.posterior, args.alpha, 0.5, solver=args.solver)
    print("\nbaselines (evaluated exactly; objective at lam = 0.5):")
    print_table([{"policy": name} | ev.summary() for name, ev in base.items()],
                ["policy", "expected_return", "cvar", "var", "objective"])
    print(f"total time {time.perf_counter() - start:.2f} s")
    write_json(out / "frontier.json", {
        "env": env.name, "alpha": args.alpha, "rows": rows,
        "baselines": {name: ev.summary() for name, ev in base.items()},
    })
    exact = exact_frontier(env.mdp, env.posterior, args.alpha, lams, solver=args.solver,
                           method=args.method, solved=front)  # its line: every vertex
    plot = plot_frontier(front, out / "frontier.png", baselines=base, exact=exact,
                         title=f"{env.name}: exact BROIL frontier, alpha = {args.alpha}")
    print(f"wrote {out / 'frontier.json'} and {plot}")
    return 0


def _erm_outputs(env, args, out, front, rows, start) -> int:
    """``--risk erm``: the rows and expected return against the entropic risk (the
    baselines and the vertex line belong to CVaR's piecewise-linear frontier)."""
    from broil.plots import plot_erm_frontier

    print(f"total time {time.perf_counter() - start:.2f} s")
    write_json(out / "frontier.json", {"env": env.name, "alpha": args.alpha, "risk": "erm",
                                       "beta": args.beta, "rows": rows})
    plot = plot_erm_frontier(front, out / "frontier.png",
                             title=f"{env.name}: exact ERM-BROIL frontier, beta = {args.beta:g}")
    print(f"wrote {out / 'frontier.json'} and {plot}")
    return 0
