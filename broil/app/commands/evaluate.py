"""``broil evaluate RUN``: a trained policy's true return and posterior risk, from its run
directory alone."""

from __future__ import annotations

from pathlib import Path

from broil.app.commands.common import add_threads_flag, print_table
from broil.io import write_json
from pg import evaluate


def add_parser(subparsers):
    """Add ``broil evaluate`` to ``subparsers``; returns its parser."""
    parser = subparsers.add_parser(
        "evaluate", help="evaluate a trained policy from its run directory",
        description="Run a saved policy and report its true return and the posterior's "
                    "expected return, CVaR and VaR.")
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--episodes", type=int, default=20,
                        help="episodes to run (default %(default)s)")
    parser.add_argument("--seed", type=int, default=12345,
                        help="seeds the environments and the actions (default %(default)s)")
    parser.add_argument("--deterministic", action="store_true", help="greedy actions")
    add_threads_flag(parser)
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    """``broil evaluate RUN``: seeded evaluation of any run directory (``pg.evaluate``).
    Returns the exit status."""
    ev = evaluate(args.run_dir, episodes=args.episodes, seed=args.seed,
                  deterministic=args.deterministic, threads=args.threads)
    print_table([ev], ["episodes", "alpha", "lam", "true_return", "true_return_std",
                       "episode_expected_return", "episode_cvar", "episode_var",
                       "discounted_expected_return", "discounted_cvar"])
    write_json(args.run_dir / "evaluation.json", ev)
    return 0
