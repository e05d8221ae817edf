"""Column generation against the LP (HiGHS simplex), policy iteration and its own bound."""

import numpy as np
import pytest
from helpers import random_instance

from broil import RewardPosterior, TabularMDP, evaluate_policy
from broil.envs import lava_corridor, random_gridworld
from lp import BroilColumnGeneration, frontier, solve_broil
from lp.broil_lp import choose_method


def check_against_lp(mdp, post, alpha, lam):
    ref = solve_broil(mdp, post, alpha, lam, method="lp", solver="highs")
    sol = solve_broil(mdp, post, alpha, lam, method="colgen")
    scale = max(abs(ref.objective), 1e-6)
    assert sol.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-9), (alpha, lam)
    assert sol.certified_gap <= 1e-6
    # the certificate brackets the optimum, and the policy's exact value is the master's
    assert sol.upper_bound >= ref.objective - 1e-9 * scale
    assert sol.objective == pytest.approx(sol.lp_objective, rel=1e-9, abs=1e-12)
    return sol


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("alpha", [0.0, 0.5, 0.99])
@pytest.mark.parametrize("lam", [0.0, 0.4, 1.0])
def test_matches_the_lp_on_random_mdps(seed, alpha, lam):
    mdp, post = random_instance(7, 3, 3, 12, seed)
    check_against_lp(mdp, post, alpha, lam)


@pytest.mark.parametrize("alpha, lam", [(0.95, 0.0), (0.95, 0.5), (0.5, 0.25)])
def test_matches_the_lp_on_gridworlds_with_large_posteriors(alpha, lam):
    env = random_gridworld(12, n_features=8, m=400, slip=0.1, seed=3)
    sol = check_against_lp(env.mdp, env.posterior, alpha, lam)
    assert 1 <= sol.columns <= env.mdp.k + 1 + 1  # a basic master solution: few vertices


def test_single_hypothesis_is_policy_iteration():
    mdp, post = random_instance(8, 4, 3, 1, seed=5)
    pi = mdp.policy_iteration(mdp.reward(post.weights[0]))
    for alpha, lam in [(0.0, 0.0), (0.99, 0.0), (0.9, 0.6)]:
        sol = solve_broil(mdp, post, alpha, lam, method="colgen")
        assert sol.objective == pytest.approx(pi.value, rel=1e-7)


def test_ties_duplicate_actions_and_duplicate_hypotheses():
    mdp, post = random_instance(5, 2, 2, 4, seed=2)
    P = np.concatenate([mdp.transitions, mdp.transitions], axis=1)  # each action twice
    phi = np.concatenate([mdp.features, mdp.features], axis=1)
    twin = TabularMDP(P, mdp.initial, mdp.gamma, phi)
    doubled = RewardPosterior(np.vstack([post.weights, post.weights]),
                              np.concatenate([post.probs, post.probs]) / 2)
    for alpha, lam in [(0.9, 0.0), (0.5, 0.5)]:
        a = solve_broil(mdp, post, alpha, lam, method="colgen")
        b = solve_broil(twin, doubled, alpha, lam, method="colgen")
        assert b.objective == pytest.approx(a.objective, rel=1e-6)
        check_against_lp(twin, doubled, alpha, lam)


def test_lava_corridor_matches_the_lp_across_the_frontier():
    env = lava_corridor()
    lams = np.linspace(0, 1, 11)
    cg = frontier(env.mdp, env.posterior, 0.9, lams, method="colgen")
    ref = frontier(env.mdp, env.posterior, 0.9, lams, method="lp", solver="highs")
    np.testing.assert_allclose(cg.objectives, ref.objectives, rtol=1e-6)


def test_frontier_reuses_columns():
    env = random_gridworld(10, n_features=8, m=200, slip=0.1, seed=1)
    solver = BroilColumnGeneration(env.mdp, env.posterior, 0.95)
    first = solver.solve(0.5)
    n_columns = len(solver.columns)
    again = solver.solve(0.5)  # warm: the columns already span the optimum
    assert again.iterations < first.iterations and len(solver.columns) == n_columns
    assert again.objective == pytest.approx(first.objective, rel=1e-7)
    ev = evaluate_policy(env.mdp, env.posterior, again.policy, 0.95, 0.5)
    assert ev.objective == pytest.approx(again.objective, rel=1e-10)


def test_method_choice_and_bad_arguments():
    small = lava_corridor().mdp
    big = random_gridworld(60, m=5).mdp
    assert choose_method(small, "auto") == "lp" and choose_method(big, "auto") == "colgen"
    mdp, post = random_instance(3, 2, 2, 3, seed=0)
    with pytest.raises(ValueError, match="method"):
        solve_broil(mdp, post, method="simplex")
    with pytest.raises(ValueError, match="tol"):
        BroilColumnGeneration(mdp, post, 0.9, tol=0.0)
    with pytest.raises(ValueError, match="alpha"):
        BroilColumnGeneration(mdp, post, 1.0)
    with pytest.raises(ValueError, match="initial_actions"):
        mdp.policy_iteration(mdp.reward(post.weights[0]), initial_actions=[0, 5, 0])


@pytest.mark.slow
def test_large_slippery_gridworld_uses_iterative_solves_and_stays_exact():
    env = random_gridworld(72, n_features=8, m=50, slip=0.1, seed=4)  # 5,184 states
    sol = solve_broil(env.mdp, env.posterior, 0.95, 0.5, method="colgen")
    assert sol.certified_gap <= 1e-6 and sol.upper_bound >= sol.objective
    assert np.all(sol.policy >= 0) and np.allclose(sol.policy.sum(axis=1), 1)
    lp = solve_broil(env.mdp, env.posterior, 0.95, 0.5, method="lp")
    # the LP's recovered policy is at most what colgen certifies as the optimum
    assert lp.objective <= sol.upper_bound + 1e-9 * abs(sol.upper_bound)
    assert sol.objective == pytest.approx(lp.objective, rel=1e-5)
