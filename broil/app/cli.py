"""The ``broil`` command line.

    broil lp --env pointbot-grid --alpha 0.95 --lam 0.1
    broil frontier --env pointbot-grid --alpha 0.95

Each command prints a table and writes its results (JSON and PNG) under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from broil._validation import check_int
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
from broil.app.flags import add_dataclass_flags, field_names, flag_name, values
from broil.app.learned_pipeline import QUICK as QUICK_LEARNED_PIPELINE
from broil.app.learned_pipeline import LearnedPipelineConfig, run_learned_pipeline
from broil.app.pipeline import PipelineConfig, run_pipeline
from broil.brex import check_sampler_settings, sample_posterior
from broil.envs import TABULAR_ENVS, make_tabular, mdp_and_posterior
from broil.envs.pointbot_demos import demo_set, rank_by_return
from broil.io import read_npz, reading, write_json
from broil.plots import (
    plot_agreement_frontier,
    plot_distribution,
    plot_frontier,
    plot_gap_history,
    plot_gradient_errors,
    plot_occupancy,
    plot_trace,
    snap,
)
from lp import DEFAULT_LAMS, baselines, exact_frontier, frontier, solve_broil
from pg import Config, Estimator, evaluate, tabular, train
from pg.core import ADVANTAGE_SCALINGS
from pg.sweep import AGENTS_PER_PROCESS, SweepSpec, aggregate, sweep
from pg.threads import DEFAULT_THREADS

ALPHA_HELP = ("CVaR tail level in [0, 1): CVaR averages the worst (1 - alpha) of the posterior; "
              "higher alpha = more risk-averse")
LAM_HELP = ("weight on the expected return in [0, 1]: lam * E + (1 - lam) * CVaR; "
            "lam = 1 is risk-neutral, lower lam = more risk-averse")


# The flags of ``broil pg``, ``sweep`` and ``pipeline`` are the fields of their dataclasses
# (``broil.app.flags``): defaults and help texts live there.
#: ``broil pg``: every ``pg.Config`` field
PG_FIELDS = field_names(Config)
#: ``broil sweep``: the grid (``SweepSpec``) ...
SWEEP_FIELDS = field_names(SweepSpec, exclude=("config",))
#: ... and the training settings of every run (the ``pg.Config`` fields the sweep leaves)
SWEEP_TRAINING_FIELDS = field_names(Config, exclude=SweepSpec.SET_BY_SWEEP)
#: ``broil pipeline``: every ``PipelineConfig`` field (PointBot) ...
PIPELINE_FIELDS = field_names(PipelineConfig)
#: ... and the fields of ``LearnedPipelineConfig`` (HalfCheetah) it lacks
LEARNED_PIPELINE_FIELDS = field_names(LearnedPipelineConfig, exclude=("env",))
LEARNED_ONLY_FIELDS = [n for n in LEARNED_PIPELINE_FIELDS if n not in PIPELINE_FIELDS]
#: the environments of ``broil pipeline --env``
PIPELINE_ENVS = ("PointBot-v0", "HalfCheetah-v5")


def sweep_training_defaults() -> dict:
    """The sweep's training settings by default: ``pg.Config``'s defaults overridden by
    ``SweepSpec().config`` (the paper's MuJoCo settings)."""
    config = Config()
    return {name: getattr(config, name) for name in SWEEP_TRAINING_FIELDS} | SweepSpec().config


#: the value of a ``broil pipeline`` flag that was not given
_UNSET = object()


def _env_names():
    return sorted(TABULAR_ENVS)


def _threads_flag(p) -> None:
    p.add_argument("--threads", type=int, default=DEFAULT_THREADS,
                   help=f"torch threads (default {DEFAULT_THREADS}: small networks gain "
                   "nothing from more, and on a busy machine extra threads spin)")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="broil",
        description="Risk-averse policies under reward uncertainty (B-REX + BROIL). "
                    "BROIL maximises lam * E[return] + (1 - lam) * CVaR_alpha[return].",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(p, lam: bool):
        p.add_argument("--env", default="pointbot-grid", choices=_env_names(),
                       help="tabular environment (default: pointbot-grid)")
        p.add_argument("--alpha", type=float, default=0.95, help=ALPHA_HELP + " (default 0.95)")
        if lam:
            p.add_argument("--lam", type=float, default=0.5, help=LAM_HELP + " (default 0.5)")
        p.add_argument("--solver", default="clarabel", choices=["clarabel", "highs"],
                       help="LP solver (default: clarabel)")
        p.add_argument("--method", default="auto", choices=["auto", "lp", "colgen"],
                       help="lp: Eq. 7; colgen: column generation with a certified gap; "
                            "auto (default): colgen from 10,000 state-action pairs")
        p.add_argument("--out", type=Path, default=None,
                       help="output folder (default: results/<command>-<env>)")

    p_lp = sub.add_parser("lp", help="solve exact BROIL (the LP of Eq. 7) for one (alpha, lam)",
                          description="Solve exact BROIL for one (alpha, lam); print the "
                                      "summary and write a picture of the policy.")
    common(p_lp, lam=True)
    p_lp.set_defaults(func=cmd_lp)

    p_fr = sub.add_parser("frontier", help="expected return vs CVaR of exact BROIL over lam",
                          description="Solve exact BROIL over a grid of lam at one alpha; "
                                      "print the table and write the frontier plot.")
    common(p_fr, lam=False)
    p_fr.add_argument("--lams", default=None,
                      help="comma-separated lam values (default: 0, 0.05, ..., 1). " + LAM_HELP)
    p_fr.set_defaults(func=cmd_frontier)

    p_bx = sub.add_parser(
        "brex", help="B-REX: posterior over reward weights from ranked demonstrations",
        description="Sample reward weights from pairwise preferences over demonstrations "
                    "(Metropolis-Hastings on the unit sphere); write the chain, the "
                    "discretised posterior, a trace plot and a distribution plot.")
    src = p_bx.add_mutually_exclusive_group(required=True)
    src.add_argument("--demos", type=Path,
                     help="trajectory feature counts, one row per demonstration (.npy, .npz "
                          "with key 'features', or .csv)")
    src.add_argument("--pointbot", action="store_true",
                     help="use built-in PointBot demonstrations (features: inside, outside)")
    p_bx.add_argument("--prefs", type=Path,
                      help="preferences: lines 'i,j' (.csv/.txt) or a JSON list of [i, j]; "
                           "(i, j) means demonstration i is worse than j")
    p_bx.add_argument("--through", type=int, default=5,
                      help="PointBot: demos through (default %(default)s)")
    p_bx.add_argument("--around", type=int, default=5,
                      help="PointBot: demos around (default %(default)s)")
    p_bx.add_argument("--ranking-cost", type=float, default=-100.0,
                      help="PointBot: rank demos by true return with this collision cost "
                           "(default %(default)s)")
    p_bx.add_argument("--beta", type=float, default=1.0,
                      help="demonstrator confidence (default %(default)s)")
    p_bx.add_argument("--steps", type=int, default=200_000,
                      help="MCMC steps per chain (default %(default)s)")
    p_bx.add_argument("--burn-in", type=int, default=5_000,
                      help="first steps of each chain not kept (default %(default)s)")
    p_bx.add_argument("--thin", type=int, default=20,
                      help="keep every n-th step after the burn-in (default %(default)s)")
    p_bx.add_argument("--step-size", type=float, default=0.5,
                      help="proposal width (default %(default)s)")
    p_bx.add_argument("--chains", type=int, default=4, help="MCMC chains (default %(default)s)")
    p_bx.add_argument("--adapt", action="store_true",
                      help="tune each chain's step size during burn-in to --target-accept, "
                           "then freeze it (for many features or pairs, where a fixed step "
                           "is rarely accepted)")
    p_bx.add_argument("--target-accept", type=float, default=0.25,
                      help="acceptance rate --adapt aims for (default %(default)s)")
    p_bx.add_argument("--bins", type=int, default=50,
                      help="boxes per weight coordinate (default %(default)s)")
    p_bx.add_argument("--seed", type=int, default=0, help="seeds the demonstrations and the "
                      "chains (default %(default)s)")
    p_bx.add_argument("--no-progress", action="store_true", help="no progress bar")
    p_bx.add_argument("--out", type=Path, default=Path("results/brex"),
                      help="output folder (default results/brex)")
    p_bx.set_defaults(func=cmd_brex)

    p_pg = sub.add_parser(
        "pg", help="policy-gradient BROIL (RTG / VPG / PPO) on a gymnasium environment",
        description="Train a BROIL policy with policy gradients. Writes RUN_DIR with "
                    "config.json, metrics.csv (per epoch), checkpoint.pt and policy.pt.")
    add_dataclass_flags(p_pg.add_argument_group("training settings (pg.Config)"), Config,
                        PG_FIELDS)
    estimator = p_pg.add_argument_group("estimator options (pg.Estimator)")
    estimator.add_argument("--average-last", type=float, default=0.0,
                           help="fraction in [0, 1) of the epochs, the last ones, whose "
                                "policy weights are averaged into the returned policy "
                                "(default %(default)s: the last epoch's)")
    estimator.add_argument("--surrogate-weights", action=argparse.BooleanOptionalAction,
                           default=False,
                           help="PPO: recompute the BROIL weights before every policy step "
                                "at the first-order surrogate returns (default %(default)s)")
    _threads_flag(p_pg)
    p_pg.add_argument("--resume", action="store_true",
                      help="continue the run in --out from its last checkpoint")
    p_pg.add_argument("--no-progress", action="store_true", help="no progress bar")
    p_pg.add_argument("--out", type=Path, default=None,
                      help="run directory (default results/pg/ENV-POSTERIOR-ALGO-a-l-s)")
    p_pg.set_defaults(func=cmd_pg)

    p_ev = sub.add_parser("evaluate", help="evaluate a trained policy from its run directory",
                          description="Run a saved policy and report its true return and "
                                      "the posterior's expected return, CVaR and VaR.")
    p_ev.add_argument("run_dir", type=Path)
    p_ev.add_argument("--episodes", type=int, default=20,
                      help="episodes to run (default %(default)s)")
    p_ev.add_argument("--seed", type=int, default=12345,
                      help="seeds the environments and the actions (default %(default)s)")
    p_ev.add_argument("--deterministic", action="store_true", help="greedy actions")
    _threads_flag(p_ev)
    p_ev.set_defaults(func=cmd_evaluate)

    p_va = sub.add_parser(
        "validate", help="LP versus policy gradient: the relative gap to the exact optimum",
        description="Train BROIL with a policy-gradient method on a tabular MDP for each "
                    "(alpha, lam), evaluate the policy exactly, and compare with the LP: "
                    "gap = (LP - PG) / (LP - uniform policy). One environment and method "
                    "(the default): 25 settings on one process, about 4-11 minutes for a "
                    "sampled method; writes OUT/agreement.json, frontier.png and "
                    "gap_history.png. --all: the whole table (3 methods x 4 environments "
                    "x 25 settings, about 41 minutes on 2 cores, resumable); writes "
                    "OUT/table.md and one folder of rows per environment, method and "
                    "seed. --gradient: the gradient check instead, every estimator's "
                    "sampled gradient against the exact one over the number of episodes "
                    "(0.5-7 minutes per environment); writes OUT/gradient.json and "
                    "gradient.png.")
    p_va.add_argument("--env", default="lava", choices=VALIDATION_ENVS,
                      help="tabular environment (default %(default)s)")
    p_va.add_argument("--method", default="ppo", choices=tabular.METHODS,
                      help="exact (natural gradient from exact quantities, no sampling) or a "
                           "sampled method (default %(default)s)")
    p_va.add_argument("--alphas", default="0,0.5,0.9,0.95,0.99",
                      help="comma-separated alphas (default %(default)s). " + ALPHA_HELP)
    p_va.add_argument("--lams", default="0,0.25,0.5,0.75,1",
                      help="comma-separated lams (default %(default)s). " + LAM_HELP)
    p_va.add_argument("--epochs", type=int, default=None,
                      help="epochs per run (sampled methods; default: that of "
                      "pg.tabular.train, " + ", ".join(
                          f"{values['epochs']} for {method.upper()}"
                          for method, values in tabular.SAMPLED_DEFAULTS.items()) + ")")
    p_va.add_argument("--pi-lr", type=float, default=None,
                      help="policy learning rate of the sampled methods (default: "
                           "pg.tabular.SAMPLED_DEFAULTS, 3e-2 for PPO, 5e-2 for VPG and RTG, "
                           "which take one step per epoch)")
    p_va.add_argument("--advantage-scaling", choices=ADVANTAGE_SCALINGS, default=None,
                      help="how the sampled methods scale each batch's advantages "
                           "(pg.Config.advantage_scaling; default: standardize, minus the "
                           "mean over the standard deviation)")
    p_va.add_argument("--all-actions", action=argparse.BooleanOptionalAction, default=None,
                      help="VPG and PPO: the all-action policy gradient, every action's "
                           "advantage from the count model (pg.Config.all_actions); "
                           "--no-all-actions: the sampled action's (default: "
                           "pg.tabular.SAMPLED_DEFAULTS)")
    p_va.add_argument("--seed", type=int, default=0,
                      help="training seed; for random-mdp also the seed of the MDP "
                           "(default %(default)s)")
    p_va.add_argument("--out", type=Path, default=None,
                      help="output folder (default results/validate-ENV-METHOD; with "
                           "--all results/validate; with --gradient "
                           "results/validate-gradient-ENV)")
    table = p_va.add_argument_group(
        "the whole agreement table (--all)",
        "every environment x sampled method x (alpha, lam) x seed on a process pool, "
        "resumable (each setting's row is kept in OUT/ENV-METHOD-sSEED/); prints the "
        "summary table")
    table.add_argument("--all", action="store_true", help="run the whole table")
    table.add_argument("--methods", default=",".join(SAMPLED_METHODS),
                       help="methods of the table (default %(default)s)")
    table.add_argument("--envs", default=",".join(VALIDATION_ENVS),
                       help="environments of the table (default %(default)s)")
    table.add_argument("--table-seeds", default="0",
                       help="training seeds of the table (default %(default)s); the "
                            "random MDP stays the one of seed 0 (with one --env, --seed "
                            "picks the random MDP too)")
    table.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    grad = p_va.add_argument_group(
        "gradient check (--gradient)",
        "relative error |g_hat - g| / |g| and cosine of the estimators rtg, gae (exact "
        "successor-feature critic), paper (Eq. 9 weights), gae without gamma^t and "
        "all-actions (every action's exact advantage), against "
        "pg.tabular.exact_gradient, at --alpha and --lam (--method, --alphas and --lams "
        "are not used); the slope of log error against log episodes is fitted from 1,000 "
        "episodes up (nan without two episode counts of 1,000 or more); resumable "
        "(finished points are kept in OUT)")
    grad.add_argument("--gradient", action="store_true", help="run the gradient check")
    grad.add_argument("--alpha", type=float, default=0.9, help=ALPHA_HELP + " (default 0.9)")
    grad.add_argument("--lam", type=float, default=0.5, help=LAM_HELP + " (default 0.5)")
    grad.add_argument("--episodes", default=",".join(map(str, GRADIENT_EPISODES)),
                      help="numbers of episodes (default %(default)s)")
    grad.add_argument("--seeds", type=int, default=3, help="seeds per point (default 3)")
    grad.add_argument("--policies", default=",".join(GRADIENT_POLICIES),
                      help="policies to check the gradient at (default %(default)s)")
    p_va.set_defaults(func=cmd_validate)

    p_sw = sub.add_parser(
        "sweep", help="alpha x lam x seed grid of policy-gradient BROIL runs (local or Ray)",
        description="Train one BROIL run per (alpha, lam, seed), each in OUT/a-l-s, and "
                    "collect their evaluations in OUT/results.json. Resumable: restarted, it "
                    "skips finished runs and resumes unfinished ones from their checkpoints.")
    add_dataclass_flags(p_sw.add_argument_group("the grid (pg.sweep.SweepSpec)"), SweepSpec,
                        SWEEP_FIELDS)
    add_dataclass_flags(
        p_sw.add_argument_group(
            "training settings of every run (pg.Config, defaults overridden by "
            "SweepSpec().config)"),
        Config, SWEEP_TRAINING_FIELDS, defaults=sweep_training_defaults())
    p_sw.add_argument("--backend", default="local", choices=["local", "ray"],
                      help="local: a process pool; ray: one Ray task per run (default %(default)s)")
    p_sw.add_argument("--workers", type=int, default=None,
                      help="local processes (default: the machine's cores)")
    p_sw.add_argument("--agents-per-process", type=int, default=AGENTS_PER_PROCESS,
                      help="runs trained as one batch of agents in each process "
                           "(pg.train_batch; 1: one agent per process; default %(default)s)")
    p_sw.add_argument("--address", default=None,
                      help="Ray cluster address (default: start a local Ray)")
    p_sw.add_argument("--out", type=Path, default=None,
                      help="sweep folder (default results/sweeps/ENV-POSTERIOR-ALGO)")
    p_sw.set_defaults(func=cmd_sweep)

    p_pi = sub.add_parser(
        "pipeline", help="ranked demonstrations to a robust policy, end to end (PointBot, "
                         "or HalfCheetah with learned features)",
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
    p_pi.add_argument("--env", default="PointBot-v0", choices=PIPELINE_ENVS,
                      help="which pipeline (default PointBot-v0)")
    p_pi.add_argument("--out", type=Path, default=None,
                      help="output folder (default results/pipeline, or "
                           "results/pipeline-halfcheetah)")
    add_dataclass_flags(p_pi, PipelineConfig, PIPELINE_FIELDS)
    hc = p_pi.add_argument_group("HalfCheetah-v5 only (--env HalfCheetah-v5)")
    add_dataclass_flags(hc, LearnedPipelineConfig, LEARNED_ONLY_FIELDS)
    # a flag left out stays _UNSET (its help still shows the config's default), so that
    # --quick's budgets give way to the options given explicitly
    p_pi.set_defaults(**dict.fromkeys(PIPELINE_FIELDS + LEARNED_ONLY_FIELDS, _UNSET))
    p_pi.add_argument("--quick", action="store_true",
                      help="tiny budgets (seconds to a minute): checks that every stage "
                           "runs; options given explicitly (--pg-epochs, --brex-steps, ...) "
                           "override them; writes results/pipeline-quick/ (or "
                           "results/pipeline-halfcheetah-quick/) unless --out names another "
                           "folder")
    p_pi.add_argument("--no-progress", action="store_true", help="no progress bars")
    p_pi.set_defaults(func=cmd_pipeline)
    return parser


def _fmt(x) -> str:
    return f"{x:.4g}" if isinstance(x, float) else str(x)


def _shown(values: list) -> list:
    """A column as the table shows it: floats within ``broil.plots.SHOW_REL_TOL`` of each
    other equal, and of 0 zero (not 8.8e-10)."""
    if values and all(isinstance(v, float) for v in values):
        return [float(v) for v in snap(values)]
    return values


def print_table(rows: list[dict], columns: list[str], file=None) -> None:
    """Print ``columns`` of ``rows`` as a right-aligned text table (stdout by default);
    values within display tolerance of each other in a column print equal."""
    file = sys.stdout if file is None else file
    shown = {c: _shown([r[c] for r in rows]) for c in columns}
    cells = [[_fmt(shown[c][i]) for c in columns] for i in range(len(rows))]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    print("  ".join(c.rjust(w) for c, w in zip(columns, widths, strict=True)), file=file)
    for row in cells:
        print("  ".join(v.rjust(w) for v, w in zip(row, widths, strict=True)), file=file)


def _risk_time(env, solution) -> float:
    """Discounted time spent in the risky region (obstacle / lava), or nan."""
    if env.risk_feature is None:
        return float("nan")
    return float(solution.feature_expectations[env.risk_feature])


def _row(env, sol) -> dict:
    return sol.summary() | {
        "time_in_" + ("obstacle" if env.info.get("obstacles") else "risk"): _risk_time(env, sol),
        "solve_time_s": sol.solve_time,
    }


def cmd_lp(args) -> int:
    """``broil lp``: exact BROIL on a tabular environment; prints its row, writes the
    policy plot. Returns the exit status."""
    env = make_tabular(args.env)
    out = args.out or Path("results") / f"lp-{args.env}"
    sol = solve_broil(env.mdp, env.posterior, alpha=args.alpha, lam=args.lam,
                      solver=args.solver, method=args.method)
    row = _row(env, sol)
    print(f"{env.name}: {env.mdp}, posterior of m={env.posterior.m} rewards")
    print_table([row], list(row))
    write_json(out / "solution.json", row | {"env": env.name, "solver": sol.solver,
                                             "returns": sol.returns, "policy": sol.policy})
    picture = plot_occupancy(env, sol, out / "policy.png")
    print(f"wrote {out / 'solution.json'} and {picture}")
    return 0


def cmd_frontier(args) -> int:
    """``broil frontier``: the exact frontier over lam with the baselines; prints the
    rows, writes the plot. Returns the exit status."""
    env = make_tabular(args.env)
    out = args.out or Path("results") / f"frontier-{args.env}"
    lams = DEFAULT_LAMS if args.lams is None else _parse_floats(args.lams, "--lams")
    print(f"{env.name}: {env.mdp}, posterior of m={env.posterior.m} rewards, alpha={args.alpha}")
    start = time.perf_counter()

    def progress(i, n, sol):
        print(f"\r  solved {i}/{n} (lam={sol.lam:g})", end="", file=sys.stderr, flush=True)

    front = frontier(env.mdp, env.posterior, args.alpha, lams, solver=args.solver,
                     method=args.method,
                     progress=progress)
    print(file=sys.stderr)
    rows = [_row(env, s) for s in front.solutions]
    print_table(rows, list(rows[0]))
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


def load_demo_features(path: Path):
    """Trajectory feature counts (n_demos, k) from .npy, .npz (key 'features') or
    .csv/.txt; ``ValueError`` naming the file when it is missing or unreadable."""
    if not path.exists():
        raise ValueError(f"--demos file {path} does not exist")
    with reading(path, "feature file (--demos)", "pass a .npy, an .npz with an array "
                 "'features' or a .csv, one row of feature counts per demonstration"):
        if path.suffix == ".npy":
            return np.load(path)  # allow_pickle stays False: object arrays are refused
        if path.suffix == ".npz":
            return read_npz(path, ("features",))["features"]
        return np.loadtxt(path, delimiter=",", ndmin=2)


def load_preferences(path: Path):
    """Pairs (i, j), shape (n_pairs, 2), from a JSON list or from lines 'i,j';
    ``ValueError`` naming the file when it is missing or unreadable."""
    if not path.exists():
        raise ValueError(f"--prefs file {path} does not exist")
    with reading(path, "preference file (--prefs)", "pass a JSON list of [i, j] pairs or "
                 "lines 'i,j'"):
        if path.suffix == ".json":
            return json.loads(path.read_text())
        return np.loadtxt(path, delimiter=",", ndmin=2)


def cmd_brex(args) -> int:
    """``broil brex``: a B-REX posterior from the PointBot or the given demonstrations;
    every option is checked first. Returns the exit status.
    ``ValueError`` for a bad option (``main`` prints it)."""
    # every option is checked before any demonstration is made or the chain runs
    check_sampler_settings(beta=args.beta, n_steps=args.steps, step_size=args.step_size,
                           burn_in=args.burn_in, thin=args.thin, chains=args.chains,
                           seed=args.seed, adapt=args.adapt, target_accept=args.target_accept)
    bins = check_int(args.bins, "--bins", minimum=1)
    if not args.pointbot and args.prefs is None:
        raise ValueError("--prefs is required with --demos")
    if args.pointbot:
        demos = demo_set(args.through, args.around, seed=args.seed)
        features = [d.features for d in demos]
        prefs = rank_by_return(demos, args.ranking_cost) if args.prefs is None else \
            load_preferences(args.prefs)
        names = ["inside", "outside"]
        print(f"PointBot: {args.through} demos through the obstacle, {args.around} around; "
              f"{len(prefs)} preferences (ranked by true return, collision cost "
              f"{args.ranking_cost:g})")
    else:
        features, prefs, names = load_demo_features(args.demos), load_preferences(args.prefs), None
    res = sample_posterior(features, prefs, beta=args.beta, n_steps=args.steps,
                           step_size=args.step_size, burn_in=args.burn_in, thin=args.thin,
                           chains=args.chains, seed=args.seed, progress=not args.no_progress,
                           adapt=args.adapt, target_accept=args.target_accept)
    post = res.to_posterior(bins=bins)
    diag = res.diagnostics()
    k = res.chains.shape[-1]
    names = names or [f"w{d}" for d in range(k)]
    print(f"{args.chains} chains x {args.steps} steps in {res.seconds:.2f} s; "
          f"{res.samples.shape[0]} kept draws; acceptance rate {res.accept_rate:.3f}"
          + (f" after burn-in (adapted steps {', '.join(f'{v:.3g}' for v in res.step_sizes)})"
             if args.adapt else ""))
    print_table([{"weight": names[d], "mean": float(res.mean_weights[d]),
                  "map": float(res.map_weights[d]), "rhat": float(diag["rhat"][d]),
                  "ess": float(diag["ess"][d])} for d in range(k)],
                ["weight", "mean", "map", "rhat", "ess"])
    out = args.out
    res.save(out / "chain.npz")
    post.save(out / "posterior.npz")
    plot_trace(res, out / "trace.png", names)
    plot_distribution(post, out / "posterior.png", names)
    write_json(out / "summary.json", {
        "config": res.config, "accept_rates": res.accept_rates,
        "step_sizes": res.step_sizes, "rhat": diag["rhat"],
        "ess": diag["ess"], "mean_weights": res.mean_weights, "map_weights": res.map_weights,
        "posterior_boxes": post.m, "seconds": res.seconds})
    print(f"wrote {out}/chain.npz, posterior.npz ({post.m} boxes), trace.png, posterior.png, "
          "summary.json")
    return 0


def cmd_pg(args) -> int:
    """``broil pg``: train policy-gradient BROIL (``pg.train``) into a run directory.
    Returns the exit status.
    ``ValueError`` for a bad option (``main`` prints it)."""
    config = Config(**values(args, PG_FIELDS))
    out = args.out or Path("results/pg") / (
        f"{args.env}-{args.posterior}-{args.algo}-a{args.alpha:g}-l{args.lam:g}-s{args.seed}")
    if not args.resume and (out / "checkpoint.pt").exists():
        raise ValueError(f"{out} already holds a run: pass --resume to continue it, or --out")
    estimator = Estimator(average_last=args.average_last,
                          surrogate_weights=args.surrogate_weights)
    result = train(config, run_dir=out, progress=not args.no_progress, resume=args.resume,
                   threads=args.threads, estimator=estimator)
    columns = ["epoch", "true_return", "discounted_expected_return", "discounted_cvar",
               "discounted_var", "kl", "entropy", "steps_per_second"]
    print_table([result.history[-1]], columns)
    ev = evaluate(out, episodes=10, threads=args.threads)
    print(f"evaluation over 10 episodes: true return {ev['true_return']:.1f}, posterior "
          f"E {ev['episode_expected_return']:.1f}, CVaR {ev['episode_cvar']:.1f} "
          "(undiscounted episode returns)")
    print(f"wrote {out}/ (config.json, metrics.csv, checkpoint.pt, policy.pt)")
    return 0


def cmd_evaluate(args) -> int:
    """``broil evaluate RUN``: seeded evaluation of any run directory (``pg.evaluate``).
    Returns the exit status."""
    ev = evaluate(args.run_dir, episodes=args.episodes, seed=args.seed,
                  deterministic=args.deterministic, threads=args.threads)
    print_table([ev], ["episodes", "alpha", "lam", "true_return", "true_return_std",
                       "episode_expected_return", "episode_cvar", "episode_var",
                       "discounted_expected_return", "discounted_cvar"])
    write_json(args.run_dir / "evaluation.json", ev)
    return 0


def cmd_validate(args) -> int:
    """``broil validate``: LP versus policy gradient on one environment and method,
    ``--all`` for the whole table, ``--gradient`` for the gradient check. Returns the exit
    status. ``ValueError`` for a bad option, e.g. a sampled method's option with
    ``--method exact`` (``main`` prints it)."""
    if args.gradient:
        return cmd_gradient(args)
    if args.all:
        return cmd_table(args)
    alphas, lams = _parse_floats(args.alphas, "--alphas"), _parse_floats(args.lams, "--lams")
    out = args.out or Path("results") / f"validate-{args.env}-{args.method}"
    target = TARGETS[args.method]
    print(f"{args.env}, {args.method}: gap = (LP - PG) / (LP - uniform); target < {target:g}")

    def progress(row):
        print(f"  alpha={row['alpha']:g} lam={row['lam']:g}: gap {row['gap']:.2e} "
              f"({row['seconds']:.1f} s)", file=sys.stderr, flush=True)

    options = _sampled_options(args)
    if options and args.method == "exact":
        raise ValueError("--pi-lr, --advantage-scaling and --all-actions are options of "
                         "the sampled methods, not of --method exact")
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


def _sampled_options(args) -> dict:
    """The ``pg.Config`` options that ``broil validate`` sets over
    ``pg.tabular.SAMPLED_DEFAULTS`` (those given on the command line)."""
    given = {"pi_lr": args.pi_lr, "advantage_scaling": args.advantage_scaling,
             "all_actions": args.all_actions}
    return {name: value for name, value in given.items() if value is not None}


def cmd_table(args) -> int:
    """``broil validate --all``: the agreement table over every environment and
    method. Returns the exit status.
    ``ValueError`` for a bad option (``main`` prints it), e.g. ``--all-actions`` with
    reward-to-go among the methods."""
    out = args.out or Path("results/validate")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    if not methods or set(methods) - set(tabular.METHODS):
        raise ValueError(f"--methods must be among {tabular.METHODS}, got {args.methods!r}")
    if not envs or set(envs) - set(VALIDATION_ENVS):
        raise ValueError(f"--envs must be among {VALIDATION_ENVS}, got {args.envs!r}")
    seeds = [int(x) for x in _parse_floats(args.table_seeds, "--table-seeds")]
    if args.all_actions and "rtg" in methods:
        raise ValueError("--all-actions is for vpg and ppo (reward-to-go has no critic): "
                         "leave rtg out of --methods")
    start = time.perf_counter()
    folders = agreement_table(out, envs, methods, _parse_floats(args.alphas, "--alphas"),
                              _parse_floats(args.lams, "--lams"), seeds, args.epochs,
                              args.workers, log=lambda line: print(line, flush=True),
                              options=_sampled_options(args))
    summary = markdown_summary(folders)
    (out / "table.md").write_text(summary + "\n")
    print(summary)
    print(f"wrote {out}/table.md ({(time.perf_counter() - start) / 60:.1f} min in this run)")
    return 0


def cmd_gradient(args) -> int:
    """``broil validate --gradient``: the sampled against the exact gradient.
    Returns the exit status.
    ``ValueError`` for a bad option (``main`` prints it)."""
    out = args.out or Path("results") / f"validate-gradient-{args.env}"
    episodes = [int(n) for n in _parse_floats(args.episodes, "--episodes")]
    policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    bad = set(policies) - set(GRADIENT_POLICIES)
    if bad or not policies:
        raise ValueError(f"--policies must be among {GRADIENT_POLICIES}, got {args.policies!r}")
    if args.seeds < 1 or not episodes or min(episodes) < 1:
        raise ValueError("--seeds and every --episodes must be at least 1")
    saved = out / "gradient_rows.json"
    every = json.loads(saved.read_text()) if saved.exists() else []
    ours = {"env": args.env, "alpha": args.alpha, "lam": args.lam}
    others = [r for r in every if any(r[k] != v for k, v in ours.items())]
    rows = [r for r in every if all(r[k] == v for k, v in ours.items())]
    # an estimate is kept only with every estimator of today (older runs had fewer)
    labels = set(GRADIENT_VARIANTS.values())
    have = {}
    for r in rows:
        have.setdefault((r["policy"], r["episodes"], r["seed"]), set()).add(r["estimator"])
    done = {key for key, estimators in have.items() if labels <= estimators}
    rows = [r for r in rows if (r["policy"], r["episodes"], r["seed"]) in done]
    print(f"{args.env}: gradient check at alpha={args.alpha:g}, lam={args.lam:g}; "
          f"{len(rows)} estimates kept from an earlier run")

    def progress(new):
        rows.extend(new)
        write_json(saved, others + rows)
        r = new[0]
        print(f"  {r['policy']} N={r['episodes']} seed {r['seed']}: " + ", ".join(
            f"{x['estimator']} {x['rel_error']:.3g}" for x in new) + f" ({r['seconds']:.1f} s)",
            file=sys.stderr, flush=True)

    gradient_errors(args.env, args.alpha, args.lam, policies, episodes,
                    seeds=range(args.seeds), progress=progress, skip=done)
    summary = gradient_summary(rows)
    print_table(summary, ["policy", "estimator", "episodes", "rel_error", "cosine", "slope"])
    write_json(out / "gradient.json", {"env": args.env, "alpha": args.alpha,
                                       "lam": args.lam, "rows": rows, "summary": summary})
    plot_gradient_errors(rows, out / "gradient.png",
                         title=f"{args.env}: sampled against exact gradient, alpha = "
                               f"{args.alpha:g}, lam = {args.lam:g}")
    print(f"wrote {out}/gradient.json, gradient.png")
    return 0


def sweep_spec(args) -> SweepSpec:
    """The ``SweepSpec`` of parsed ``broil sweep`` arguments: every training flag goes
    into its ``config``."""
    return SweepSpec(**values(args, SWEEP_FIELDS), config=values(args, SWEEP_TRAINING_FIELDS))


def cmd_sweep(args) -> int:
    """``broil sweep``: a resumable alpha x lam x seed sweep (``pg.sweep``). Returns
    the exit status."""
    spec = sweep_spec(args)
    out = args.out or Path("results/sweeps") / f"{args.env}-{args.posterior}-{args.algo}"
    rows = sweep(spec, out, backend=args.backend, workers=args.workers, address=args.address,
                 agents_per_process=args.agents_per_process)
    print_table(aggregate(rows), ["alpha", "lam", "seeds", "true_return", "true_return_std",
                                  "episode_expected_return", "episode_cvar",
                                  "episode_cvar_std"])
    print(f"wrote {out}/results.json")
    return 0


QUICK_PIPELINE = {"brex_steps": 2_000, "brex_chains": 2, "lp_lams": 3, "pg_epochs": 2,
                  "pg_steps_per_epoch": 400, "eval_episodes": 3}


def cmd_pipeline(args) -> int:
    """``broil pipeline``: the PointBot pipeline (``run_pipeline``) or, with ``--env
    HalfCheetah-v5``, the learned-feature one (``run_learned_pipeline``); ``--quick`` with
    ``QUICK_PIPELINE``'s (``QUICK_LEARNED_PIPELINE``'s) budgets unless given explicitly.
    Returns the exit status; ``ValueError`` for a flag of the other pipeline."""
    learned = args.env != "PointBot-v0"
    fields = LEARNED_PIPELINE_FIELDS if learned else PIPELINE_FIELDS
    given = {k: v for k, v in values(args, PIPELINE_FIELDS + LEARNED_ONLY_FIELDS).items()
             if v is not _UNSET}
    foreign = sorted(set(given) - set(fields))
    if foreign:
        raise ValueError(f"{', '.join(flag_name(n) for n in foreign)} do(es) not apply to "
                         f"--env {args.env}")
    settings = given
    if args.quick:  # an option given explicitly beats --quick's budget
        settings = (QUICK_LEARNED_PIPELINE if learned else QUICK_PIPELINE) | settings
    default_out = "results/pipeline-halfcheetah" if learned else "results/pipeline"
    out = args.out or Path(default_out + ("-quick" if args.quick else ""))
    if learned:
        config = LearnedPipelineConfig(env=args.env, **settings)
        summary = run_learned_pipeline(out, config, progress=not args.no_progress)
        for row in summary["pg"]:
            print(f"{row['run']}: true return {row['true_return']:.1f}, posterior E "
                  f"{row['expected_return']:.2f}, CVaR {row['cvar']:.2f}, distance "
                  f"{row['distance']:.1f}")
        return 0
    config = PipelineConfig(**settings)  # every option checked before the first stage
    summary = run_pipeline(out, config, progress=not args.no_progress)
    pg = summary["pg"]
    print(f"PPO policy: true return {pg['true_return']:.1f}, posterior E "
          f"{pg['episode_expected_return']:.1f}, CVaR {pg['episode_cvar']:.1f}, "
          f"{pg['through']:.0%} of episodes go through the obstacle")
    return 0


def _parse_floats(text: str, name: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise ValueError(f"{name} must be comma-separated numbers, got {text!r}") from exc


def main(argv=None) -> int:
    """The ``broil`` command: parse ``argv`` (default ``sys.argv[1:]``) and run the
    subcommand. A ``ValueError`` becomes one line on stderr and exit status 2."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:
        parser.exit(2, f"broil {args.command}: error: {exc}\n")


if __name__ == "__main__":
    sys.exit(main())
