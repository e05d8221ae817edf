"""``broil sweep``: an alpha x lam x seed grid of policy-gradient BROIL runs, resumable, on a
process pool or Ray (``pg.sweep``).

Its flags are the fields of ``pg.sweep.SweepSpec`` (the grid) and of ``pg.Config`` (the
training settings of every run) through ``broil.app.flags``: their defaults and help texts
live there.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from broil.app.commands import SUMMARIES
from broil.app.commands.common import print_table
from broil.app.flags import add_dataclass_flags, field_names, values
from pg.config import Config
from pg.sweep import AGENTS_PER_PROCESS, SweepSpec, aggregate, sweep

#: the grid's flags (``SweepSpec``) ...
SWEEP_FIELDS = field_names(SweepSpec, exclude=("config",))
#: ... and the training settings of every run (the ``pg.Config`` fields the sweep leaves)
SWEEP_TRAINING_FIELDS = field_names(Config, exclude=SweepSpec.SET_BY_SWEEP)

#: ``SweepSpec().config``, without making a spec (that checks the environment and the
#: posterior, which ``broil sweep --help`` does not need)
SWEEP_CONFIG = next(field for field in dataclasses.fields(SweepSpec)
                    if field.name == "config").default_factory()


def sweep_training_defaults() -> dict:
    """The sweep's training settings by default: ``pg.Config``'s defaults overridden by
    ``SweepSpec().config`` (the paper's MuJoCo settings)."""
    config = Config()
    return {name: getattr(config, name) for name in SWEEP_TRAINING_FIELDS} | SWEEP_CONFIG


def add_parser(subparsers):
    """Add ``broil sweep`` to ``subparsers``; returns its parser."""
    parser = subparsers.add_parser(
        "sweep", help=SUMMARIES["sweep"],
        description="Train one BROIL run per (alpha, lam, seed), each in OUT/a-l-s, and "
                    "collect their evaluations in OUT/results.json; OUT/best.json names, "
                    "at each (alpha, lam, seed), the run of that seed's lam sweep whose "
                    "evaluation scores best at lam (another lam's run where it beats the "
                    "lam's own). Resumable: restarted, it skips finished runs and resumes "
                    "unfinished ones from their checkpoints.")
    add_dataclass_flags(parser.add_argument_group("the grid (pg.sweep.SweepSpec)"), SweepSpec,
                        SWEEP_FIELDS)
    add_dataclass_flags(
        parser.add_argument_group(
            "training settings of every run (pg.Config, defaults overridden by "
            "SweepSpec().config)"),
        Config, SWEEP_TRAINING_FIELDS, defaults=sweep_training_defaults())
    parser.add_argument("--backend", default="local", choices=["local", "ray"],
                        help="local: a process pool; ray: one Ray task per run "
                             "(default %(default)s)")
    parser.add_argument("--workers", type=int, default=None,
                        help="local processes (default: the machine's cores)")
    parser.add_argument("--agents-per-process", type=int, default=AGENTS_PER_PROCESS,
                        help="runs trained as one batch of agents in each process "
                             "(pg.train_batch; 1: one agent per process; default %(default)s)")
    parser.add_argument("--address", default=None,
                        help="Ray cluster address (default: start a local Ray)")
    parser.add_argument("--out", type=Path, default=None,
                        help="sweep folder (default results/sweeps/ENV-POSTERIOR-ALGO)")
    parser.set_defaults(func=run)
    return parser


def sweep_spec(args) -> SweepSpec:
    """The ``SweepSpec`` of parsed ``broil sweep`` arguments: every training flag goes
    into its ``config``."""
    return SweepSpec(**values(args, SWEEP_FIELDS), config=values(args, SWEEP_TRAINING_FIELDS))


def run(args) -> int:
    """``broil sweep``: a resumable alpha x lam x seed sweep (``pg.sweep``). Returns
    the exit status."""
    spec = sweep_spec(args)
    out = args.out or Path("results/sweeps") / f"{args.env}-{args.posterior}-{args.algo}"
    rows = sweep(spec, out, backend=args.backend, workers=args.workers, address=args.address,
                 agents_per_process=args.agents_per_process)
    print_table(aggregate(rows), ["alpha", "lam", "seeds", "true_return", "true_return_std",
                                  "episode_expected_return", "episode_cvar",
                                  "episode_cvar_std"])
    print(f"wrote {out}/results.json and {out}/best.json (at each lam, the run of each "
          f"seed's lam sweep with the best objective there)")
    return 0
