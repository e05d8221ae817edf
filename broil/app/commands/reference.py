"""``broil reference``: the exact BROIL reference of a continuous task (``lp.reference``),
and a trained run's gap to one (``broil evaluate RUN --reference DIR``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from broil.app.commands import SUMMARIES
from broil.app.commands.common import ALPHA_HELP, alpha_arg, lam_arg, print_table
from broil.choices import CONTINUOUS_ENVS
from broil.io import read_json

COLUMNS = ["lam", "objective", "expected_return", "cvar", "mc_objective", "mc_half_width",
           "states", "solve_seconds"]


def add_parser(subparsers):
    """Add ``broil reference`` to ``subparsers``; returns its parser."""
    parser = subparsers.add_parser(
        "reference", help=SUMMARIES["reference"],
        description="Solve the approximating Markov chain of a continuous task exactly (column "
                    "generation), roll its policy out on the continuous system, and save "
                    "reference.json, policy.npz and a picture. The reference is the "
                    "discounted problem (--gamma) without an episode limit. One lam on 2 "
                    "cores: PointBot resolution 1-4 has 17k / 55k / 197k / 743k states "
                    "and takes about 3 s / 15 s / 30 s / 2.5 min (plus 4 s to 3.3 min to "
                    "build the chain); CartPole resolution 1-5 "
                    "6.6k to 391k states, 1 s to 3 min (docs/references.md).")
    parser.add_argument("--env", required=True, choices=sorted(CONTINUOUS_ENVS))
    parser.add_argument("--alpha", type=alpha_arg, default=0.95,
                        help=ALPHA_HELP + " (default 0.95)")
    parser.add_argument("--lam", type=lam_arg, nargs="+", required=True, metavar="LAM",
                        help="one or more lams; several are solved warm, one after another, "
                             "each into OUT/lam-LAM")
    parser.add_argument("--resolution", type=int, default=2,
                        help="grid refinement level, 1 the coarsest (default %(default)s)")
    parser.add_argument("--grids", type=Path, default=None, metavar="FILE",
                        help="an archive of locally refined grids, whose level --resolution "
                             "is solved instead of the uniform grid (PointBot's beyond "
                             "resolution 4: docs/references/pointbot-grids.npz, refined "
                             "where Figure 9's optima go; default: none, the uniform grid)")
    parser.add_argument("--levels", type=int, default=None,
                        help="PointBot: forces per axis, their product the action set "
                             "(default 3: -1, 0, 1)")
    parser.add_argument("--gamma", type=float, default=0.99,
                        help="discount (default %(default)s, pg.Config's)")
    parser.add_argument("--posterior", default=None,
                        help="posterior name (default: the task's figures', pointbot or "
                             "cartpole)")
    parser.add_argument("--episodes", type=int, default=2000,
                        help="Monte Carlo episodes of the check (default %(default)s)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default results/reference/ENV-r<resolution>)")
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    """``broil reference``: solve, check by Monte Carlo, save and plot. Returns 0.
    ``ValueError`` when ``--grids`` holds no grid of ``--resolution``."""
    from lp.reference import solve_references

    out = args.out or Path("results/reference") / (
        f"{args.env}-r{args.resolution}" + ("-local" if args.grids else ""))
    grid = None
    if args.grids is not None:
        from broil.chain import read_grids
        from broil.envs.continuous import get_model

        grids = read_grids(args.grids, len(get_model(args.env).state_names))
        if args.resolution not in grids:
            raise ValueError(f"--resolution {args.resolution} is not in --grids {args.grids} "
                             f"(it holds resolutions {', '.join(map(str, grids))})")
        grid = grids[args.resolution]
    references = solve_references(args.env, args.alpha, args.lam, args.resolution,
                                  gamma=args.gamma, levels=args.levels,
                                  posterior=args.posterior, grid=grid,
                                  progress=lambda text: print(text, flush=True))
    rows = []
    for reference in references:
        folder = out if len(references) == 1 else out / f"lam-{reference.lam:g}"
        check = reference.check(episodes=args.episodes)
        reference.save(folder, check)
        record = reference.record() | check
        plot_reference(reference, folder / "reference.png")
        rows.append(record)
        print(f"wrote {folder}/reference.json, policy.npz and reference.png")
    print_table(rows, COLUMNS)
    return 0


def plot_reference(reference, path, episodes: int = 30) -> Path:
    """PointBot: the reference policy's paths over the arena; CartPole: the cart's
    position over the steps of its episodes."""
    from matplotlib.patches import Circle, Rectangle

    from broil.envs import pointbot_geometry as geo
    from broil.envs.continuous import get_model
    from broil.plots import save_figure, subplots
    from lp.reference import policy_actor

    model = get_model(reference.env)
    act, start = policy_actor(reference.policy)
    seen = []
    model.simulate(act, episodes=episodes, gamma=reference.gamma, seed=1, start=start,
                   observe=lambda states, alive: seen.append((states.copy(), alive.copy())))
    fig, ax = subplots(figsize=(7, 4.5))
    title = (f"{reference.env} reference, alpha {reference.alpha:g}, lam {reference.lam:g}, "
             f"resolution {reference.resolution} ({reference.states:,} states)")
    if reference.env.startswith("PointBot"):
        for box in model.obstacles:
            ax.add_patch(Rectangle(
                (box.x_min, box.y_min), box.x_max - box.x_min, box.y_max - box.y_min,
                color="tab:red", alpha=0.3))
        for i in range(episodes):
            xy = np.array([s[alive == i][0, [0, 2]] for s, alive in seen if np.any(alive == i)])
            ax.plot(np.r_[geo.START[0], xy[:, 0]], np.r_[geo.START[1], xy[:, 1]], lw=0.8,
                    color="tab:blue", alpha=0.6)
        ax.add_patch(Circle(geo.GOAL, geo.GOAL_RADIUS, color="tab:green", alpha=0.5))
        ax.set_xlim(geo.ARENA[0], geo.ARENA[1])
        ax.set_ylim(geo.ARENA[2], geo.ARENA[3])
        ax.set_aspect("equal")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    else:
        for i in range(episodes):
            x = [s[alive == i][0, 0] for s, alive in seen if np.any(alive == i)]
            ax.plot(x, lw=0.8, color="tab:blue", alpha=0.6)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel("step")
        ax.set_ylabel("cart position x")
    ax.set_title(title, fontsize=9)
    return save_figure(fig, path)


def run_gap(run_dir, reference_dir, episodes: int = 2000, seed: int = 12345,
            deterministic: bool = False, observe=None) -> dict:
    """A trained run's policy on the continuous system, scored as the reference in
    ``reference_dir`` is (its posterior, alpha, lam and discount, no episode limit): the
    Monte Carlo summary with 95% intervals, ``gap = reference objective - run's`` (the
    chain's exact objective) and, where recorded, ``gap_to_reference_policy`` (to the
    reference policy's own Monte Carlo objective on the continuous system).
    ``observe`` is ``ContinuousModel.simulate``'s. ``ValueError`` when the run was trained
    on another environment."""
    import torch

    from broil.envs.continuous import get_model
    from lp.reference import Reference
    from pg import load_policy

    reference = Reference.load(reference_dir)
    actor, config = load_policy(run_dir)
    if config.env != reference.env:
        raise ValueError(f"run_dir was trained on {config.env}, the reference is of "
                         f"{reference.env}")
    model = get_model(reference.env)
    generator = torch.Generator().manual_seed(int(seed))

    def act(states, alive, rng):
        with torch.no_grad():
            dist = actor.distribution(torch.as_tensor(states, dtype=torch.float32))
            if deterministic:
                action = dist.probs.argmax(-1) if model.discrete_actions else dist.mean
            elif model.discrete_actions:
                action = torch.multinomial(dist.probs, 1, generator=generator)[:, 0]
            else:
                action = dist.mean + dist.stddev * torch.randn(
                    dist.mean.shape, generator=generator)
        return action.numpy().reshape(states.shape[0], -1)

    out = {"run": str(run_dir), "reference": str(reference_dir), "env": reference.env,
           "gamma": reference.gamma} | policy_gap(act, reference, episodes, seed,
                                                  observe=observe)
    # the reference policy's own Monte Carlo value (broil reference records it): what a
    # policy on the continuous system is known to reach, a lower bound on the optimum
    record = read_json(Path(reference_dir) / "reference.json", "the reference record")
    if "mc_objective" in record:
        out["reference_policy_objective"] = record["mc_objective"]
        out["gap_to_reference_policy"] = record["mc_objective"] - out["objective"]
    return out


def policy_gap(act, reference, episodes: int = 2000, seed: int = 12345, start=None,
               observe=None) -> dict:
    """Any policy on the continuous system, scored as ``reference`` (an
    ``lp.reference.Reference``) is: ``episodes`` episodes of ``ContinuousModel.simulate``
    (``act``, ``start`` and ``observe`` as there; the reference's discount, no episode
    limit), summarised against the reference's objective by ``gap_summary``."""
    from broil.envs.continuous import get_model
    from broil.envs.posteriors import get_posterior

    sums = get_model(reference.env).simulate(act, episodes=episodes, gamma=reference.gamma,
                                             seed=seed, start=start, observe=observe)
    return gap_summary(sums, get_posterior(reference.posterior).posterior, reference.alpha,
                       reference.lam, reference.objective)


def uniform_gap(reference, episodes: int = 2000, seed: int = 12345, observe=None) -> dict:
    """The baseline of a relative gap: the policy that draws each step's action uniformly
    from the reference's action set (``ContinuousModel.actions``), by ``policy_gap``."""
    from broil.envs.continuous import get_model

    actions = get_model(reference.env).actions(reference.levels)

    def act(states, alive, rng):
        return actions[rng.integers(len(actions), size=alive.size)]

    return policy_gap(act, reference, episodes, seed, observe=observe)


def gap_summary(feature_sums, posterior, alpha, lam, reference_objective) -> dict:
    """A policy's gap to a reference from its episodes' discounted feature sums (E, k):
    ``objective`` and its 95% ``objective_half_width`` (``monte_carlo_summary``), ``gap``
    = reference objective - objective (the same interval), ``relative_gap`` = gap /
    |reference objective|, and the E and CVaR."""
    from broil.evaluation import monte_carlo_summary

    mc = monte_carlo_summary(feature_sums, posterior, alpha, lam)
    gap = float(reference_objective) - mc["objective"]
    return {"alpha": alpha, "lam": lam, "episodes": mc["episodes"],
            "objective": mc["objective"], "objective_half_width": mc["objective_half_width"],
            "expected_return": mc["expected_return"], "cvar": mc["cvar"],
            "reference_objective": float(reference_objective), "gap": gap,
            "relative_gap": gap / max(abs(float(reference_objective)), 1e-12)}
