"""``broil lp``: exact BROIL (the LP of Eq. 7) for one (alpha, lam) on a tabular environment."""

from __future__ import annotations

from pathlib import Path

from broil.app.commands import SUMMARIES
from broil.app.commands.common import (
    add_exact_solver_flags,
    colgen_note,
    print_table,
    risk_note,
    solution_row,
    table_columns,
    tabular_problem,
)
from broil.io import write_json


def add_parser(subparsers):
    """Add ``broil lp`` to ``subparsers``; returns its parser."""
    parser = subparsers.add_parser(
        "lp", help=SUMMARIES["lp"],
        description="Solve exact BROIL for one (alpha, lam); print the summary and write a "
                    "picture of the policy.")
    add_exact_solver_flags(parser, lam=True)
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    """``broil lp``: exact BROIL on a tabular environment; prints its row, writes the
    policy plot. Returns the exit status."""
    from broil.plots import plot_occupancy
    from lp import solve_broil

    env = tabular_problem(args)
    out = args.out or Path("results") / f"lp-{args.env}"
    sol = solve_broil(env.mdp, env.posterior, alpha=args.alpha, lam=args.lam,
                      risk=args.risk, beta=args.beta,
                      solver=args.solver, method=args.method)
    row = solution_row(env, sol)
    print(f"{env.name}: {env.mdp}, posterior of m={env.posterior.m} rewards")
    print_table([row], table_columns(row))
    print(risk_note(env))
    if colgen_note([row]):
        print(colgen_note([row]))
    write_json(out / "solution.json", row | {"env": env.name, "solver": sol.solver,
                                             "returns": sol.returns, "policy": sol.policy})
    picture = plot_occupancy(env, sol, out / "policy.png")
    print(f"wrote {out / 'solution.json'} and {picture}")
    return 0
