"""``broil pipeline``: ranked demonstrations to a robust policy, end to end: PointBot
(``broil.app.pipeline``) or, with ``--env HalfCheetah-v5``, HalfCheetah with learned
features (``broil.app.learned_pipeline``).

Its flags are the fields of ``PipelineConfig`` and ``LearnedPipelineConfig`` through
``broil.app.flags``: their defaults and help texts live there. ``QUICK`` holds the
``--quick`` budgets of both pipelines.
"""

from __future__ import annotations

from pathlib import Path

from broil.app.commands import SUMMARIES
from broil.app.flags import add_dataclass_flags, field_names, flag_name, values
from broil.app.pipeline_settings import LearnedPipelineConfig, PipelineConfig

#: the environments of ``--env``, each the pipeline of its own
PIPELINE_ENVS = ("PointBot-v0", "HalfCheetah-v5")
#: ``--quick``: each pipeline's tiny budgets (PointBot: seconds; HalfCheetah: every stage in
#: about a minute), enough to check that every stage runs; a flag given explicitly beats them
QUICK = {
    "PointBot-v0": {"brex_steps": 2_000, "brex_chains": 2, "lp_lams": 3, "pg_epochs": 2,
                    "pg_steps_per_epoch": 400, "eval_episodes": 3, "queries": 10,
                    "active_brex_steps": 2_000},
    "HalfCheetah-v5": {"anchor_epochs": 3, "snapshot_epochs": (1, 2), "checkpoint_episodes": 1,
                       "backward_epochs": 2, "steps_per_epoch": 2000, "max_episode_steps": 100,
                       "demo_episodes": 2, "heldout_episodes": 1, "k": 8, "feature_steps": 100,
                       "brex_steps": 5_000, "brex_chains": 2, "posterior_size": 50,
                       "pg_epochs": 2, "eval_episodes": 2, "queries": 6,
                       "queries_per_round": 3, "round_epochs": 1, "segment_steps": 20,
                       "active_brex_steps": 2_000},
}
#: each pipeline's output folder by default (``-quick`` appended with ``--quick``)
DEFAULT_OUT = {"PointBot-v0": "results/pipeline", "HalfCheetah-v5": "results/pipeline-halfcheetah"}

#: the flags of the PointBot pipeline: every ``PipelineConfig`` field ...
PIPELINE_FIELDS = field_names(PipelineConfig)
#: ... and of the HalfCheetah one: the fields of ``LearnedPipelineConfig`` but ``env``
LEARNED_PIPELINE_FIELDS = field_names(LearnedPipelineConfig, exclude=("env",))
#: the active rounds' flags (``--active`` and the PointBot fields after it; HalfCheetah's
#: own ones are among its other flags)
ACTIVE_FIELDS = PIPELINE_FIELDS[PIPELINE_FIELDS.index("active"):]
SHARED_FIELDS = [n for n in PIPELINE_FIELDS
                 if n in LEARNED_PIPELINE_FIELDS and n not in ACTIVE_FIELDS]
POINTBOT_ONLY_FIELDS = [n for n in PIPELINE_FIELDS
                        if n not in LEARNED_PIPELINE_FIELDS and n not in ACTIVE_FIELDS]
LEARNED_ONLY_FIELDS = [n for n in LEARNED_PIPELINE_FIELDS if n not in PIPELINE_FIELDS]

#: the value of a flag that was not given
_UNSET = object()


def add_parser(subparsers):
    """Add ``broil pipeline`` to ``subparsers``; returns its parser."""
    parser = subparsers.add_parser(
        "pipeline", help=SUMMARIES["pipeline"],
        description="The main job. --env PointBot-v0 (default): make and rank "
                    "demonstrations, sample the B-REX posterior, solve the exact BROIL "
                    "frontier on the discretised arena, train BROIL-PPO on the continuous "
                    "one (about 3.5 minutes on 2 idle CPU cores). --env HalfCheetah-v5: "
                    "train a PPO anchor on the true reward, rank its noise-injected "
                    "roll-outs, learn k features (inverse / forward dynamics, temporal "
                    "distance, T-REX ranking), sample B-REX over the last layer, train "
                    "BROIL-PPO on that posterior (about 25 minutes). Both write "
                    "OUT/report.md; each stage saves its output and a second run with the "
                    "same settings reuses it. The defaults shown are PointBot's where the "
                    "two share a flag (HalfCheetah's: docs/cli.md).")
    parser.add_argument("--env", default="PointBot-v0", choices=PIPELINE_ENVS,
                        help="which pipeline (default PointBot-v0)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default results/pipeline, or "
                             "results/pipeline-halfcheetah)")
    parser.add_argument("--quick", action="store_true",
                        help="tiny budgets, under a minute, that flags given override; "
                             "writes results/pipeline-quick (or -halfcheetah-quick)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_dataclass_flags(parser.add_argument_group(
        "both pipelines (the defaults shown are PointBot-v0's)"), PipelineConfig, SHARED_FIELDS)
    add_dataclass_flags(parser.add_argument_group("PointBot-v0 only (the default --env)"),
                        PipelineConfig, POINTBOT_ONLY_FIELDS)
    add_dataclass_flags(parser.add_argument_group(
        "--active: queries on the learner's own behaviour (broil.active; the defaults "
        "shown are PointBot-v0's)"),
        PipelineConfig, ACTIVE_FIELDS)
    add_dataclass_flags(parser.add_argument_group("HalfCheetah-v5 only (--env HalfCheetah-v5)"),
                        LearnedPipelineConfig, LEARNED_ONLY_FIELDS)
    # a flag left out stays _UNSET (its help still shows the config's default), so that
    # --quick's budgets give way to the options given explicitly
    parser.set_defaults(**dict.fromkeys(PIPELINE_FIELDS + LEARNED_ONLY_FIELDS, _UNSET))
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    """``broil pipeline``: the PointBot pipeline (``run_pipeline``) or, with ``--env
    HalfCheetah-v5``, the learned-feature one (``run_learned_pipeline``); ``--quick`` with
    the pipeline's ``QUICK`` budgets unless given explicitly. Returns the exit status;
    ``ValueError`` for a flag of the other pipeline or a bad setting."""
    learned = args.env != "PointBot-v0"
    fields = LEARNED_PIPELINE_FIELDS if learned else PIPELINE_FIELDS
    given = {k: v for k, v in values(args, PIPELINE_FIELDS + LEARNED_ONLY_FIELDS).items()
             if v is not _UNSET}
    foreign = sorted(set(given) - set(fields))
    if foreign:
        raise ValueError(f"{', '.join(flag_name(n) for n in foreign)} do(es) not apply to "
                         f"--env {args.env}")
    settings = (QUICK[args.env] | given) if args.quick else given
    out = args.out or Path(DEFAULT_OUT[args.env] + ("-quick" if args.quick else ""))
    if learned:
        config = LearnedPipelineConfig(env=args.env, **settings)
        from broil.app.learned_pipeline import run_learned_pipeline

        summary = run_learned_pipeline(out, config, progress=not args.no_progress)
        if config.active:
            last = summary["active"][-1]
            print(f"active B-REX: {last['queries']} queries; posterior mass rating the "
                  f"demonstrations-only lam 0 policy above the anchor "
                  f"{last['mass_on_hack']:.3f}; true return "
                  + ", ".join(f"lam {p['lam']:g} {p['true_return']:.0f}"
                              for p in last["policies"]))
        for row in summary["pg"]:
            print(f"{row['run']}: true return {row['true_return']:.1f}, posterior E "
                  f"{row['expected_return']:.2f}, CVaR {row['cvar']:.2f}, distance "
                  f"{row['distance']:.1f}")
        return 0
    config = PipelineConfig(**settings)  # every option checked before the first stage
    from broil.app.pipeline import run_pipeline

    summary = run_pipeline(out, config, progress=not args.no_progress)
    if config.active:
        last = summary["active"][-1]
        print(f"active B-REX: {last['queries']} queries; posterior mass on the straight "
              f"route {last['mass_on_hack']:.3f}; regret under the true reward "
              + ", ".join(f"lam {p['lam']:g} {p['regret']:.1f}" for p in last["policies"]))
    pg = summary["pg"]
    print(f"PPO policy: true return {pg['true_return']:.1f}, posterior E "
          f"{pg['episode_expected_return']:.1f}, CVaR {pg['episode_cvar']:.1f}, "
          f"{pg['through']:.0%} of episodes go through the obstacle")
    return 0
