"""``broil validate``: LP versus policy gradient on tabular MDPs, in three modes.

* one environment and method (the default, ``run_one``): the relative gap to the LP
  optimum at each (alpha, lam);
* ``--all`` (``run_table``): the whole agreement table, every environment x method x
  setting x seed on a process pool, resumable;
* ``--gradient`` (``run_gradient_check``): every estimator's sampled gradient against the
  exact one over the number of episodes, resumable.

Each mode's flags are in an argument group whose title names the modes it applies to.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from broil.app.agreement import ENVS as VALIDATION_ENVS
from broil.app.agreement import (
    GRADIENT_EPISODES,
    GRADIENT_POLICIES,
    GRADIENT_VARIANTS,
    SAMPLED_METHODS,
    TARGETS,
    agreement_table,
    gradient_errors,
    gradient_summary,
    markdown_summary,
    measure,
)
from broil.app.commands import SUMMARIES
from broil.app.commands.common import (
    alpha_arg,
    alphas_arg,
    beta_arg,
    betas_arg,
    lam_arg,
    lams_arg,
    parse_floats,
    print_table,
)
from broil.io import write_json
from broil.risk import RISKS
from pg import tabular_settings
from pg.config import ADVANTAGE_SCALINGS

#: the default mode as the titles of the argument groups name it
MODE_ONE = "one environment and method (default)"


def add_parser(subparsers):
    """Add ``broil validate`` to ``subparsers``: its flags in one argument group per set
    of modes they apply to. Returns its parser."""
    parser = subparsers.add_parser(
        "validate", help=SUMMARIES["validate"],
        description="Train BROIL with a policy-gradient method on a tabular MDP at each "
                    "(alpha, lam), evaluate the policy exactly and compare with the LP: gap = "
                    "(LP - PG) / (LP - uniform policy). Three modes, times on 2 cores: one "
                    "environment and method (the default; 25 settings, a sampled method 4-11 "
                    "minutes, --method exact about 15 s on lava and up to 8 minutes on "
                    "random-mdp: it stops at a certified gap of 5e-4); --all, the whole table "
                    "(41 minutes, resumable); --gradient, the gradient check (0.5-7 minutes "
                    "per environment). Each group of flags names its modes; docs/cli.md has "
                    "the details.")
    mode = parser.add_argument_group("mode (--gradient wins over --all)")
    mode.add_argument("--all", action="store_true", help="run the whole table")
    mode.add_argument("--gradient", action="store_true", help="run the gradient check")
    every = parser.add_argument_group("every mode")
    every.add_argument("--out", type=Path, default=None,
                       help="output folder (default results/validate-ENV-METHOD, "
                            "results/validate, results/validate-gradient-ENV)")
    _add_one_and_gradient_flags(parser.add_argument_group(f"{MODE_ONE} and --gradient"))
    _add_one_flags(parser.add_argument_group(f"{MODE_ONE} only"))
    _add_one_and_table_flags(parser.add_argument_group(f"{MODE_ONE} and --all"))
    both = parser.add_argument_group("--all and --gradient")
    both.add_argument("--risk", choices=RISKS, default="cvar",
                      help="cvar (at alpha) or erm (the entropic risk at a beta given times the "
                           "MDP's return spread: --betas, --beta; default cvar)")
    _add_table_flags(parser.add_argument_group(
        "--all only: every environment x method x (alpha, lam) x seed, resumable"))
    _add_gradient_flags(parser.add_argument_group(
        "--gradient only: each estimator's sampled gradient against the exact one"))
    parser.set_defaults(func=run)
    return parser


def _add_one_and_gradient_flags(group) -> None:
    group.add_argument("--env", default="lava", choices=VALIDATION_ENVS,
                       help="tabular environment (default %(default)s)")


def _add_one_flags(group) -> None:
    group.add_argument("--method", default="ppo", choices=tabular_settings.METHODS,
                       help="exact (natural gradient from exact quantities, no sampling) or a "
                            "sampled method (default %(default)s)")
    group.add_argument("--seed", type=int, default=0,
                       help="training seed; for random-mdp also the seed of the MDP "
                            "(default %(default)s)")


def _add_one_and_table_flags(group) -> None:
    group.add_argument("--configuration", choices=tabular_settings.CONFIGURATIONS,
                       default="tabular",
                       help="tabular (default: linear softmax, count-model returns and "
                            "advantages) or general (pg.Config's defaults, as the figures run)")
    group.add_argument("--alphas", type=alphas_arg, default="0,0.5,0.9,0.95,0.99",
                       help="comma-separated alphas in [0, 1) (default %(default)s)")
    group.add_argument("--lams", type=lams_arg, default="0,0.25,0.5,0.75,1",
                       help="comma-separated lams in [0, 1] (default %(default)s)")
    group.add_argument("--epochs", type=int, default=None,
                       help="epochs per run (default " + ", ".join(
                           f"{method.upper()} {values['epochs']}"
                           for method, values in tabular_settings.SAMPLED_DEFAULTS.items()) + ")")
    group.add_argument("--pi-lr", type=float, default=None,
                       help="policy learning rate (default " + ", ".join(
                           f"{method.upper()} {values['pi_lr']:g}"
                           for method, values in tabular_settings.SAMPLED_DEFAULTS.items()) + ")")
    group.add_argument("--anneal-lr", action=argparse.BooleanOptionalAction, default=None,
                       help="decay the learning rates linearly to 0 over the epochs (default: "
                            "PPO on when tabular, else off)")
    group.add_argument("--advantage-scaling", choices=ADVANTAGE_SCALINGS, default=None,
                       help="how each batch's advantages are scaled (default standardize)")
    group.add_argument("--all-actions", action=argparse.BooleanOptionalAction, default=None,
                       help="VPG, PPO: every action's advantage from the count model (default "
                            "on in the tabular configuration)")
    group.add_argument("--surrogate-weights", action=argparse.BooleanOptionalAction,
                       default=None,
                       help="PPO: the BROIL weights recomputed before every policy step "
                            "(default: tabular on, general off)")
    group.add_argument("--mu-smoothing", type=float, default=None, metavar="S",
                       help="general configuration: blend each batch's estimate of the "
                            "feature sums with the last one, moved by the update, at weight "
                            "S in [0, 1) (pg.Estimator's mu_smoothing; default 0)")
    group.add_argument("--average-last", type=float, default=None, metavar="FRACTION",
                       help="average the policy over this last fraction of the epochs, in "
                            "[0, 1) (default: VPG, RTG 0.2 when tabular, else 0)")


def _add_table_flags(group) -> None:
    group.add_argument("--methods", default=",".join(SAMPLED_METHODS),
                       help="methods of the table (default %(default)s)")
    group.add_argument("--envs", default=",".join(VALIDATION_ENVS),
                       help="environments of the table (default %(default)s)")
    group.add_argument("--table-seeds", default="0",
                       help="training seeds (default %(default)s; the random MDP stays "
                            "seed 0's)")
    group.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    group.add_argument("--betas", type=betas_arg, default="0.1,1,10",
                       help="--risk erm: comma-separated betas x return spread, > 0 "
                            "(default %(default)s)")


def _add_gradient_flags(group) -> None:
    group.add_argument("--alpha", type=alpha_arg, default=0.9,
                       help="CVaR tail level in [0, 1) (default 0.9)")
    group.add_argument("--lam", type=lam_arg, default=0.5, help="lam in [0, 1] (default 0.5)")
    group.add_argument("--beta", type=beta_arg, default=1.0,
                       help="--risk erm: beta x return spread, > 0 (default 1)")
    group.add_argument("--episodes", default=",".join(map(str, GRADIENT_EPISODES)),
                       help="numbers of episodes (default %(default)s)")
    group.add_argument("--seeds", type=int, default=3, help="seeds per point (default 3)")
    group.add_argument("--policies", default=",".join(GRADIENT_POLICIES),
                       help="policies to check the gradient at (default %(default)s)")


def run(args) -> int:
    """``broil validate``: LP versus policy gradient on one environment and method
    (``run_one``), ``--all`` for the whole table (``run_table``), ``--gradient`` for the
    gradient check (``run_gradient_check``; it wins over ``--all``). Returns the exit
    status; ``ValueError`` for a bad option (``main`` prints it)."""
    if args.gradient:
        return run_gradient_check(args)
    if args.all:
        return run_table(args)
    if args.risk != "cvar":
        raise ValueError("--risk erm is for --all (the entropic risk's table) and "
                         "--gradient; one environment and method runs the CVaR settings")
    return run_one(args)


def run_one(args) -> int:
    """``broil validate``: LP versus policy gradient on one environment and method, at
    every (alpha, lam) of ``--alphas`` x ``--lams``. Returns the exit status.
    ``ValueError`` for a bad option, e.g. a sampled method's option with ``--method
    exact`` (``main`` prints it)."""
    from broil.envs import mdp_and_posterior
    from broil.plots import plot_agreement_frontier, plot_gap_history
    from lp import exact_frontier

    alphas, lams = args.alphas, args.lams
    out = args.out or Path("results") / f"validate-{args.env}-{args.method}"
    target = TARGETS[args.method]
    print(f"{args.env}, {args.method}: gap = (LP - PG) / (LP - uniform); target < {target:g}")

    def progress(row):
        print(f"  alpha={row['alpha']:g} lam={row['lam']:g}: gap {row['gap']:.2e} "
              f"({row['seconds']:.1f} s)", file=sys.stderr, flush=True)

    options = _sampled_options(args, [args.method])
    if options and args.method == "exact":
        raise ValueError("--pi-lr, --anneal-lr, --advantage-scaling, --all-actions, "
                         "--surrogate-weights, --mu-smoothing, --average-last and "
                         "--configuration are options of the sampled methods, not of "
                         "--method exact")
    rows = measure(args.env, args.method, alphas, lams, seed=args.seed, epochs=args.epochs,
                   progress=progress, **options)
    print_table([{k: r[k] for k in ("alpha", "lam", "lp_objective", "objective", "gap")}
                 | {"ok": "yes" if r["gap"] < target else "NO"} for r in rows],
                ["alpha", "lam", "lp_objective", "objective", "gap", "ok"])
    n_ok = sum(r["gap"] < target for r in rows)
    print(f"{n_ok} of {len(rows)} settings within the target; worst gap "
          f"{max(r['gap'] for r in rows):.2e}")
    write_json(out / "agreement.json", rows)
    mdp, post = mdp_and_posterior(args.env, args.seed)
    plot_alpha = 0.95 if 0.95 in alphas else alphas[-1]
    front = exact_frontier(mdp, post, plot_alpha, sorted(set(lams) | {0.0, 0.5, 1.0}))
    plot_agreement_frontier(front, rows, out / "frontier.png",
                            title=f"{args.env}: {args.method} on the exact frontier")
    plot_gap_history(rows, out / "gap_history.png",
                     title=f"{args.env}: {args.method}, gap to the LP over training")
    print(f"wrote {out}/agreement.json, frontier.png, gap_history.png")
    return 0


def _sampled_options(args, methods) -> dict:
    """The options of ``pg.tabular.train`` that ``broil validate`` sets over its defaults
    (those given on the command line) for ``methods``; ``ValueError`` for one that a
    method or the configuration does not take."""
    others = sorted(set(methods) - {"ppo"})
    if args.surrogate_weights and others:
        raise ValueError("--surrogate-weights is for ppo (the only method with several "
                         f"policy steps per epoch), not {', '.join(others)}")
    if args.average_last is not None and not 0.0 <= args.average_last < 1.0:
        raise ValueError(f"--average-last must be in [0, 1), got {args.average_last:g}")
    given = {"pi_lr": args.pi_lr, "anneal_lr": args.anneal_lr,
             "advantage_scaling": args.advantage_scaling,
             "all_actions": args.all_actions, "surrogate_weights": args.surrogate_weights,
             "average_last": args.average_last, "mu_smoothing": args.mu_smoothing}
    options = {name: value for name, value in given.items() if value is not None}
    if args.mu_smoothing is not None and not 0.0 <= args.mu_smoothing < 1.0:
        raise ValueError(f"--mu-smoothing must be in [0, 1), got {args.mu_smoothing:g}")
    if args.mu_smoothing is not None and args.configuration != "general":
        raise ValueError("--mu-smoothing is an option of --configuration general (the "
                         "tabular configuration takes the returns from its count model)")
    if args.configuration == "general":
        if args.all_actions is not None:
            raise ValueError("--all-actions is an option of the tabular configuration "
                             "(its count model), not of --configuration general")
        options["configuration"] = "general"
    return options


def run_table(args) -> int:
    """``broil validate --all``: the agreement table over every environment and
    method. Returns the exit status.
    ``ValueError`` for a bad option (``main`` prints it), e.g. ``--all-actions`` with
    reward-to-go among the methods."""
    out = args.out or Path("results/validate")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    if not methods or set(methods) - set(tabular_settings.METHODS):
        raise ValueError(f"--methods must be among {tabular_settings.METHODS}, "
                         f"got {args.methods!r}")
    if not envs or set(envs) - set(VALIDATION_ENVS):
        raise ValueError(f"--envs must be among {VALIDATION_ENVS}, got {args.envs!r}")
    seeds = [int(x) for x in parse_floats(args.table_seeds, "--table-seeds")]
    if args.all_actions and "rtg" in methods:
        raise ValueError("--all-actions is for vpg and ppo (reward-to-go has no critic): "
                         "leave rtg out of --methods")
    start = time.perf_counter()
    folders = agreement_table(out, envs, methods, args.alphas, args.lams, seeds, args.epochs,
                              args.workers, log=lambda line: print(line, flush=True),
                              options=_sampled_options(args, methods), risk=args.risk,
                              betas=args.betas)
    summary = markdown_summary([json.loads((f / "agreement.json").read_text())
                                for f in folders])
    (out / "table.md").write_text(summary + "\n")
    print(summary)
    print(f"wrote {out}/table.md ({(time.perf_counter() - start) / 60:.1f} min in this run)")
    return 0


def run_gradient_check(args) -> int:
    """``broil validate --gradient``: the sampled against the exact gradient.
    Returns the exit status.
    ``ValueError`` for a bad option (``main`` prints it)."""
    from broil.plots import plot_gradient_errors

    out = args.out or Path("results") / f"validate-gradient-{args.env}"
    episodes = [int(n) for n in parse_floats(args.episodes, "--episodes")]
    policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    bad = set(policies) - set(GRADIENT_POLICIES)
    if bad or not policies:
        raise ValueError(f"--policies must be among {GRADIENT_POLICIES}, got {args.policies!r}")
    if args.seeds < 1 or not episodes or min(episodes) < 1:
        raise ValueError("--seeds and every --episodes must be at least 1")
    saved = out / "gradient_rows.json"
    setting = {"env": args.env, "alpha": args.alpha, "lam": args.lam}
    beta = None
    if args.risk == "erm":
        from broil.app.agreement import return_spread

        beta = args.beta / return_spread(args.env)
        setting |= {"risk": "erm", "beta": beta}
    others, rows, done = _saved_estimates(saved, setting)
    measure = (f"alpha={args.alpha:g}" if beta is None
               else f"ERM beta={args.beta:g}/spread={beta:.3g}")
    print(f"{args.env}: gradient check at {measure}, lam={args.lam:g}; "
          f"{len(rows)} estimates kept from an earlier run")

    def progress(new):
        rows.extend(new)
        write_json(saved, others + rows)
        r = new[0]
        print(f"  {r['policy']} N={r['episodes']} seed {r['seed']}: " + ", ".join(
            f"{x['estimator']} {x['rel_error']:.3g}" for x in new) + f" ({r['seconds']:.1f} s)",
            file=sys.stderr, flush=True)

    gradient_errors(args.env, args.alpha, args.lam, policies, episodes,
                    seeds=range(args.seeds), progress=progress, skip=done, risk=args.risk,
                    beta=1.0 if beta is None else beta)
    summary = gradient_summary(rows)
    print_table(summary, ["policy", "estimator", "episodes", "rel_error", "cosine", "slope"])
    write_json(out / "gradient.json", setting | {"rows": rows, "summary": summary})
    plot_gradient_errors(rows, out / "gradient.png",
                         title=f"{args.env}: sampled against exact gradient, {measure}, "
                               f"lam = {args.lam:g}")
    print(f"wrote {out}/gradient.json, gradient.png")
    return 0


def _saved_estimates(saved: Path, setting: dict) -> tuple[list, list, set]:
    """What an earlier gradient check saved in ``saved``: the rows of other settings, the
    rows of ``setting`` ({"env", "alpha", "lam"}) kept, and the (policy, episodes, seed) of
    those. An estimate is kept only with every estimator of today (older runs had fewer)."""
    every = json.loads(saved.read_text()) if saved.exists() else []
    defaults = {"risk": "cvar", "beta": None}  # rows of the CVaR checks carry neither

    def of_setting(r):
        return all(r.get(k, defaults.get(k)) == v for k, v in setting.items())

    others = [r for r in every if not of_setting(r)]
    rows = [r for r in every if of_setting(r)]
    labels = {label for (estimator, _), label in GRADIENT_VARIANTS.items()
              if setting.get("risk", "cvar") == "cvar" or estimator != "paper"}
    have = {}
    for r in rows:
        have.setdefault((r["policy"], r["episodes"], r["seed"]), set()).add(r["estimator"])
    done = {key for key, estimators in have.items() if labels <= estimators}
    return others, [r for r in rows if (r["policy"], r["episodes"], r["seed"]) in done], done
