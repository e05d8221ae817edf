"""``broil pg``: policy-gradient BROIL (RTG / VPG / PPO) on a gymnasium environment.

Its training flags are the fields of ``pg.Config`` (``broil.app.flags``): their defaults
and help texts live there.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from broil.app.commands import SUMMARIES
from broil.app.commands.common import (
    EVALUATION_COLUMNS,
    add_threads_flag,
    print_table,
    with_erm_columns,
)
from broil.app.flags import add_dataclass_flags, field_names, values
from pg.config import Config

#: every ``pg.Config`` field is a flag
PG_FIELDS = field_names(Config)


def add_parser(subparsers):
    """Add ``broil pg`` to ``subparsers``; returns its parser."""
    parser = subparsers.add_parser(
        "pg", help=SUMMARIES["pg"],
        description="Train a BROIL policy with policy gradients. Writes RUN_DIR with "
                    "config.json, metrics.csv (per epoch), checkpoint.pt and policy.pt.")
    add_dataclass_flags(parser.add_argument_group("training settings (pg.Config)"), Config,
                        PG_FIELDS)
    estimator = parser.add_argument_group("estimator options (pg.Estimator)")
    estimator.add_argument("--average-last", type=float, default=0.0,
                           help="average the policy over this last fraction of the epochs, "
                                "in [0, 1) (default %(default)s)")
    estimator.add_argument("--surrogate-weights", action=argparse.BooleanOptionalAction,
                           default=False,
                           help="PPO: the BROIL weights recomputed before every policy step "
                                "(default %(default)s)")
    estimator.add_argument("--mu-smoothing", type=float, default=0.0, metavar="S",
                           help="blend each batch's estimate of the expected feature sums "
                                "with the last one, moved by the update, at weight S in "
                                "[0, 1) (default %(default)s: the batch's alone)")
    add_threads_flag(parser)
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its last checkpoint")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--out", type=Path, default=None,
                        help="run directory (default results/pg/ENV-POSTERIOR-ALGO-a-l-s)")
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    """``broil pg``: train policy-gradient BROIL (``pg.train``) into a run directory.
    Returns the exit status.
    ``ValueError`` for a bad option (``main`` prints it)."""
    config = Config(**values(args, PG_FIELDS))  # every setting checked before torch loads
    from pg import Estimator, evaluate, train

    out = args.out or Path("results/pg") / (
        f"{args.env}-{args.posterior}-{args.algo}-a{args.alpha:g}-l{args.lam:g}-s{args.seed}")
    if not args.resume and (out / "checkpoint.pt").exists():
        raise ValueError(f"{out} already holds a run: pass --resume to continue it, or --out")
    estimator = Estimator(average_last=args.average_last,
                          surrogate_weights=args.surrogate_weights,
                          mu_smoothing=args.mu_smoothing)
    result = train(config, run_dir=out, progress=not args.no_progress, resume=args.resume,
                   threads=args.threads, estimator=estimator)
    columns = ["epoch", "true_return", "discounted_expected_return", "discounted_cvar",
               "discounted_var", "kl", "entropy", "steps_per_second"]
    print_table([result.history[-1]], with_erm_columns(columns, result.history[-1]))
    ev = evaluate(out, episodes=10, threads=args.threads)
    print("evaluation of the saved policy (broil evaluate's; episode_*: undiscounted "
          "episode sums, discounted_*: the training objective's):")
    print_table([ev], with_erm_columns(EVALUATION_COLUMNS, ev))
    print(f"wrote {out}/ (config.json, metrics.csv, checkpoint.pt, policy.pt)")
    return 0
