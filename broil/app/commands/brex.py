"""``broil brex``: a B-REX posterior over reward weights from ranked demonstrations."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from broil._validation import check_int
from broil.app.commands import SUMMARIES
from broil.app.commands.common import print_table
from broil.choices import BREX_POINTBOT_FEATURES
from broil.io import read_npz, reading, write_json


def add_parser(subparsers):
    """Add ``broil brex`` to ``subparsers``; returns its parser."""
    parser = subparsers.add_parser(
        "brex", help=SUMMARIES["brex"],
        description="Sample reward weights from pairwise preferences over demonstrations "
                    "(Metropolis-Hastings on the unit sphere); write the chain, the "
                    "discretised posterior, a trace plot and a distribution plot.")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--demos", type=Path,
                     help="trajectory feature counts, one row per demonstration (.npy, .npz "
                          "with key 'features', or .csv)")
    src.add_argument("--pointbot", action="store_true",
                     help="use built-in PointBot demonstrations (features: inside, outside)")
    parser.add_argument("--prefs", type=Path,
                        help="preferences: lines 'i,j' (.csv/.txt) or a JSON list of [i, j]; "
                             "(i, j) means demonstration i is worse than j")
    parser.add_argument("--through", type=int, default=5,
                        help="PointBot: demos through (default %(default)s)")
    parser.add_argument("--around", type=int, default=5,
                        help="PointBot: demos around (default %(default)s)")
    parser.add_argument("--ranking-cost", type=float, default=-100.0,
                        help="PointBot: rank demos by true return with this collision cost "
                             "(default %(default)s)")
    parser.add_argument("--beta", type=float, default=1.0,
                        help="demonstrator confidence (default %(default)s)")
    parser.add_argument("--steps", type=int, default=200_000,
                        help="MCMC steps per chain (default %(default)s)")
    parser.add_argument("--burn-in", type=int, default=5_000,
                        help="first steps of each chain not kept (default %(default)s)")
    parser.add_argument("--thin", type=int, default=20,
                        help="keep every n-th step after the burn-in (default %(default)s)")
    parser.add_argument("--step-size", type=float, default=0.5,
                        help="proposal width (default %(default)s)")
    parser.add_argument("--chains", type=int, default=4, help="MCMC chains (default %(default)s)")
    parser.add_argument("--adapt", action="store_true",
                        help="tune each chain's step size during burn-in to --target-accept, "
                             "then freeze it (for many features or pairs, where a fixed step "
                             "is rarely accepted)")
    parser.add_argument("--target-accept", type=float, default=0.25,
                        help="acceptance rate --adapt aims for (default %(default)s)")
    parser.add_argument("--bins", type=int, default=50,
                        help="boxes per weight coordinate (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seeds the demonstrations and the "
                        "chains (default %(default)s)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--out", type=Path, default=Path("results/brex"),
                        help="output folder (default results/brex)")
    parser.set_defaults(func=run)
    return parser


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


def run(args) -> int:
    """``broil brex``: a B-REX posterior from the PointBot or the given demonstrations;
    every option is checked first. Returns the exit status.
    ``ValueError`` for a bad option (``main`` prints it)."""
    from broil.brex import check_sampler_settings, sample_posterior

    # every option is checked before any demonstration is made or the chain runs, and
    # before the plots' libraries load
    check_sampler_settings(beta=args.beta, n_steps=args.steps, step_size=args.step_size,
                           burn_in=args.burn_in, thin=args.thin, chains=args.chains,
                           seed=args.seed, adapt=args.adapt, target_accept=args.target_accept)
    bins = check_int(args.bins, "--bins", minimum=1)
    if not args.pointbot and args.prefs is None:
        raise ValueError("--prefs is required with --demos")
    from broil.plots import plot_distribution, plot_trace

    features, prefs, saved_names = _demonstrations(args)
    res = sample_posterior(features, prefs, beta=args.beta, n_steps=args.steps,
                           step_size=args.step_size, burn_in=args.burn_in, thin=args.thin,
                           chains=args.chains, seed=args.seed, progress=not args.no_progress,
                           adapt=args.adapt, target_accept=args.target_accept)
    post = res.to_posterior(bins=bins)
    diag = res.diagnostics()
    k = res.chains.shape[-1]
    names = saved_names or [f"w{d}" for d in range(k)]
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
    post.save(out / "posterior.npz", feature_names=saved_names)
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


def _demonstrations(args) -> tuple:
    """The feature counts (n, k), the preferences and the weights' names (None: w0, w1,
    ...) of ``--pointbot`` or ``--demos`` and ``--prefs``."""
    from broil.envs.pointbot_demos import demo_set, rank_by_return

    if not args.pointbot:
        return load_demo_features(args.demos), load_preferences(args.prefs), None
    demos = demo_set(args.through, args.around, seed=args.seed)
    prefs = (rank_by_return(demos, args.ranking_cost) if args.prefs is None
             else load_preferences(args.prefs))
    print(f"PointBot: {args.through} demos through the obstacle, {args.around} around; "
          f"{len(prefs)} preferences (ranked by true return, collision cost "
          f"{args.ranking_cost:g})")
    return [d.features for d in demos], prefs, list(BREX_POINTBOT_FEATURES)
