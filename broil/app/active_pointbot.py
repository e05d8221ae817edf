"""Active B-REX on PointBot: ask about the learner's own routes until BROIL's route is right.

``broil pipeline --active`` replaces the demonstrations-only posterior by one that asks
questions. Its demonstrations (by default) all go around the obstacle, so they say nothing
about what a step inside it costs, and a risk-neutral BROIL policy goes straight through.
Each round (``run_active``):

  1. sample the B-REX posterior over the (inside, outside) weights on every preference so
     far (``broil.active.ActiveBrex``, its chains warm-started from the last round's);
  2. solve exact BROIL on the discretised arena (``broil.envs.pointbot_grid``, Eq. 21's
     reward ``-distance + cost_scale * (w_in inside + w_out outside)``) at each of
     ``active_lams``: the learner's policies;
  3. roll each policy out on the arena (``rollouts`` episodes) and add the roll-outs to the
     trajectories;
  4. choose ``queries_per_round`` pairs among every trajectory so far (the demonstrations,
     this round's and earlier rounds' roll-outs) by the acquisition over the posterior, and
     ask the synthetic oracle, which prefers by the true return (``-distance`` summed over
     the visited positions, ``geo.TRUE_COLLISION_COST`` per step inside), optionally
     Boltzmann-rational and with a mistake rate.

The learner is the exact LP rather than PPO because this pipeline's question is the
posterior, and the LP answers it in seconds and without optimisation error. Each round's
row (``rounds.json``) records the queries so far, every lam's policy (its discounted time
in the obstacle and its regret under the true reward against the LP's optimum under that
reward) and the posterior mass that rates the straight route through the obstacle above
the true optimum's route (the "hack" of this task). A killed run resumes where it stopped:
the answers are saved as they come (``ActiveBrex``), the rows after each round.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from broil.active import ActiveBrex
from broil.brex import BrexResult
from broil.envs import pointbot_geometry as geo
from broil.envs import pointbot_grid
from broil.envs.posteriors import PosteriorSpec, pointbot_features
from broil.io import read_json, write_json
from broil.plots import save_figure, subplots
from broil.posterior import RewardPosterior
from lp import solve_broil
from pg.tabular import sample_episodes

#: the true reward's weights on ``geo.FEATURE_NAMES`` (distance, inside, outside)
TRUE_WEIGHTS = np.array([-1.0, geo.TRUE_COLLISION_COST, 0.0])
#: the hack's weights: the obstacle costs nothing, so the straight route is best
HACK_WEIGHTS = np.array([-1.0, 0.0, 0.0])
#: B-REX's features are the feature sums times this: distance in hundreds of units, so
#: that the three are of one size (a route's distance sum is about 1,200 to 4,000, its
#: steps 20 to 90) and the true weights, (-0.71, -0.71, 0) on the unit sphere, are not
#: squeezed against one pole; the reward's weights on the features are B-REX's times it
FEATURE_SCALE = np.array([0.01, 1.0, 1.0])
#: what the active stage writes under ``OUT/active``
ROUNDS, POSTERIOR, FIGURE = "rounds.json", "posterior.npz", "active.png"
#: every file of the active run's folder (``ActiveBrex``'s state and chains besides)
OUTPUTS = ("active.json", "chains.npz", ROUNDS, POSTERIOR, FIGURE)


def arena_rollouts(problem, policy, episodes: int, rng: np.random.Generator) -> np.ndarray:
    """``episodes`` roll-outs of ``policy`` (S, A) on the arena ``problem``: their feature
    sums (episodes, 3) over ``geo.FEATURE_NAMES`` (distance to the goal, steps inside,
    steps outside) of the states each visits, undiscounted; the true return of one is
    its sums ``@ TRUE_WEIGHTS``."""
    run = sample_episodes(problem.mdp, policy, episodes, rng)
    states, alive = run["states"], run["alive"]
    sums = np.zeros((episodes, 3))
    for t in range(states.shape[0]):
        pos = problem.positions[states[t]]
        sums += alive[t][:, None] * geo.features(pos[:, 0], pos[:, 1])
    return sums


def true_optimum(problem, alpha: float) -> dict:
    """The LP's optimum on the arena under the true reward, and under the hack's (the
    straight route): their discounted feature expectations (3,)."""
    out = {}
    for name, weights in (("true", TRUE_WEIGHTS), ("hack", HACK_WEIGHTS)):
        solution = solve_broil(problem.mdp, RewardPosterior(weights[None], np.ones(1)),
                               alpha, lam=1.0)
        out[name] = solution.feature_expectations
    return out


def policy_row(solution, reference: dict, lam: float) -> dict:
    """A round's numbers of one lam's BROIL ``solution`` against ``true_optimum``'s."""
    mu = solution.feature_expectations
    best = float(reference["true"] @ TRUE_WEIGHTS)
    return {"lam": float(lam), "time_in_obstacle": float(mu[1]),
            "true_value": float(mu @ TRUE_WEIGHTS),
            "regret": best - float(mu @ TRUE_WEIGHTS),
            "objective": float(solution.objective)}


def mass_on_hack(posterior: RewardPosterior, reference: dict) -> float:
    """The posterior mass of the hypotheses that rate the straight route (the hack's
    optimum) above the true optimum's route."""
    gain = posterior.weights @ (reference["hack"] - reference["true"])
    return float(posterior.probs @ (gain > 0))


def posterior_of(result: BrexResult, size: int = 200) -> RewardPosterior:
    """The chains' draws (of B-REX's scaled features), evenly thinned to ``size`` equally
    likely hypotheses, as reward weights on ``geo.FEATURE_NAMES``."""
    samples = result.samples
    keep = np.linspace(0, len(samples) - 1, min(size, len(samples))).round().astype(int)
    return RewardPosterior(samples[keep] * FEATURE_SCALE, np.full(len(keep), 1.0 / len(keep)))


def active_spec(posterior: RewardPosterior) -> PosteriorSpec:
    """The PointBot posterior over the full reward weights (distance, inside, outside)
    that the active rounds learn, as a spec ``pg`` trains on."""
    return PosteriorSpec(name="pointbot-active", feature_fn=pointbot_features,
                         posterior=posterior, feature_names=geo.FEATURE_NAMES,
                         description="PointBot: active B-REX over (distance, inside, outside)")


def run_active(folder, config, demo_features, preferences, log=print) -> list[dict]:
    """The active rounds of ``config`` (a ``PipelineConfig``) in ``folder``: returns the
    rows (one per round, the last after the final answer) and writes ``rounds.json``,
    ``posterior.npz`` (the last posterior) and ``active.png``. ``demo_features`` (n, 3)
    are the demonstrations' feature sums, ``preferences`` their ranking (pairs (i, j): i
    worse)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sampler = {"n_steps": config.active_brex_steps, "burn_in": config.active_brex_steps // 5,
               "thin": max(1, config.active_brex_steps // 2000), "chains": config.brex_chains,
               "adapt": True, "beta": config.active_beta}
    run = ActiveBrex.open(folder, demo_features * FEATURE_SCALE, preferences, sampler=sampler,
                          labels=["demo"] * len(demo_features))
    rows = read_json(folder / ROUNDS, "active rounds") if (folder / ROUNDS).exists() else []
    rows = [r for r in rows if r["round"] < run.rounds]  # an unfinished round's row goes
    problem = pointbot_grid()
    reference = true_optimum(problem, config.alpha)
    while True:
        result = run.posterior(config.seed)
        posterior = posterior_of(result)
        solutions = {lam: solve_broil(problem.mdp, posterior, config.alpha, lam)
                     for lam in config.active_lams}
        row = {"round": run.rounds, "queries": len(run.asked),
               "mass_on_hack": mass_on_hack(posterior, reference),
               "mean_weights": result.mean_weights.tolist(),
               "accept_rate": float(result.accept_rate),
               "brex_seconds": float(result.seconds),
               "policies": [policy_row(s, reference, lam) for lam, s in solutions.items()]}
        log(f"[active] round {run.rounds}: {row['queries']} queries, posterior mass on the "
            f"straight route {row['mass_on_hack']:.3f}, time in obstacle "
            + ", ".join(f"lam {p['lam']:g} {p['time_in_obstacle']:.2f}"
                        for p in row["policies"]))
        remaining = config.queries - len(run.asked)
        if remaining <= 0:
            rows.append(row | {"asked": []})
            break
        label = f"round {run.rounds}"
        if not any(x.startswith(label + " ") for x in run.labels):  # resumed: has them
            rng = np.random.default_rng([config.seed, run.rounds])
            for lam, solution in solutions.items():
                run.add_trajectories(arena_rollouts(problem, solution.policy,
                                                    config.rollouts, rng) * FEATURE_SCALE,
                                     label=f"{label} lam {lam:g}")
        # the questions are about what the learner does now: this round's roll-outs against
        # every trajectory (the demonstrations, earlier roll-outs and each other)
        new = [i for i, x in enumerate(run.labels) if x.startswith(label + " ")]
        candidates = [(i, j) for j in new for i in range(len(run.labels)) if i < j]
        asked = run.ask_synthetic(lambda f: float(f / FEATURE_SCALE @ TRUE_WEIGHTS),
                                  config.acquisition,
                                  min(config.queries_per_round, remaining), candidates,
                                  config.seed, result.samples, config.oracle_rationality,
                                  config.oracle_mistakes)
        rows.append(row | {"asked": asked})
        write_json(folder / ROUNDS, rows)
        if not asked:
            break  # every pair has been asked
    write_json(folder / ROUNDS, rows)
    posterior.save(folder / POSTERIOR, feature_names=geo.FEATURE_NAMES)
    plot_rounds(rows, folder / FIGURE, config.acquisition)
    return rows


def plot_rounds(rows: list[dict], path, acquisition: str = "") -> None:
    """Regret under the true reward of every lam's policy and the posterior mass on the
    straight route, against the number of queries."""
    fig, (left, right) = subplots(1, 2, figsize=(9, 3.4))
    queries = [r["queries"] for r in rows]
    for i, lam in enumerate(p["lam"] for p in rows[0]["policies"]):
        left.plot(queries, [r["policies"][i]["regret"] for r in rows], marker="o", ms=3,
                  label=f"lam {lam:g}")
    left.set_xlabel("queries answered")
    left.set_ylabel("regret under the true reward\n(discounted, LP on the arena)")
    left.legend(fontsize=7)
    right.plot(queries, [r["mass_on_hack"] for r in rows], marker="o", ms=3, color="C3")
    right.set_ylim(-0.02, 1.02)
    right.set_xlabel("queries answered")
    right.set_ylabel("posterior mass rating the\nstraight route above the true one")
    fig.suptitle(f"active B-REX on PointBot ({acquisition.replace('_', ' ')})", fontsize=10)
    save_figure(fig, path)


def arena_demonstrations(n: int, seed: int = 0, noise_levels=(0.0, 0.2, 0.4, 0.6)):
    """``n`` demonstrations on the arena that never enter the obstacle: roll-outs of the
    LP's optimum under the true reward with epsilon-greedy noise (``noise_levels`` in
    turn), keeping only those that stay outside. Returns their feature sums (n, 3)
    (``arena_rollouts``) and the preferences: every pair (i, j) with a lower true return
    for i. ``ValueError`` when n < 2."""
    if int(n) < 2:
        raise ValueError(f"n must be at least 2 demonstrations, got {n}")
    problem = pointbot_grid()
    best = solve_broil(problem.mdp, RewardPosterior(TRUE_WEIGHTS[None], np.ones(1)),
                       0.95, lam=1.0).policy
    uniform = np.full_like(best, 1.0 / best.shape[1])
    rng = np.random.default_rng([seed, 7])
    kept, tries = [], 0
    while len(kept) < n:
        eps = noise_levels[tries % len(noise_levels)]
        sums = arena_rollouts(problem, (1 - eps) * best + eps * uniform, 1, rng)[0]
        tries += 1
        if sums[1] == 0:  # stays outside the obstacle
            kept.append(sums)
    features = np.array(kept)
    returns = features @ TRUE_WEIGHTS
    preferences = [(i, j) for i in range(n) for j in range(n) if returns[i] < returns[j]]
    return features, preferences
