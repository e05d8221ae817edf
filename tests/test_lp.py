"""The exact BROIL LP against closed forms, enumeration, policy iteration and a second solver."""

import itertools

import cvxpy as cp
import numpy as np
import pytest
from helpers import random_instance
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from broil import RewardPosterior, TabularMDP, evaluate_policy
from broil.envs import lava_corridor, random_gridworld
from lp import BroilLP, SolverError, baselines, frontier, solve_broil
from lp.broil_lp import check_status


def two_state_chain():
    """The issue's chain: 'left' goes to state 1, 'right' to state 2, from either state."""
    P = np.zeros((2, 2, 2))
    P[:, 0, 0] = P[:, 1, 1] = 1.0
    phi = np.zeros((2, 2, 4))  # one-hot over (s1 left, s2 left, s1 right, s2 right)
    phi[0, 0, 0] = phi[1, 0, 1] = phi[0, 1, 2] = phi[1, 1, 3] = 1.0
    mdp = TabularMDP(P, [0.5, 0.5], 0.5, phi)
    post = RewardPosterior([[0, 1, 0, 0], [0.5, 0, 0.5, 0], [0.5, 0.5, 0, 0]])
    return mdp, post


@pytest.mark.parametrize("alpha, expected", [
    (0.0, 0.75), (0.2, 0.6979), (0.5, 0.6667), (0.8, 0.6667), (0.99, 0.6667)])
def test_two_state_chain_cvar(alpha, expected):
    mdp, post = two_state_chain()
    sol = solve_broil(mdp, post, alpha=alpha, lam=0.0)
    assert sol.cvar == pytest.approx(expected, abs=5e-5)
    assert sol.objective == pytest.approx(sol.lp_objective, abs=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_lam_one_is_policy_iteration_on_the_mean_reward(seed):
    mdp, post = random_instance(6, 3, 3, 8, seed)
    sol = solve_broil(mdp, post, alpha=0.9, lam=1.0)
    pi = mdp.policy_iteration(mdp.reward(post.mean_weights))
    assert sol.expected_return == pytest.approx(pi.value, rel=1e-6)
    assert sol.objective == pytest.approx(pi.value, rel=1e-6)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.sampled_from([0.0, 0.5, 0.9, 0.99]),
       st.sampled_from([0.0, 0.3, 0.7, 1.0]))
def test_lp_beats_every_deterministic_policy(seed, alpha, lam):
    mdp, post = random_instance(3, 3, 2, 6, seed)
    sol = solve_broil(mdp, post, alpha=alpha, lam=lam)
    # the exact evaluation of the returned policy is the LP optimum (to the solver's
    # accuracy, which the hinge's 1 / (1 - alpha) amplifies: 2.4e-7 seen at alpha 0.99)
    assert sol.objective == pytest.approx(sol.lp_objective, rel=1e-6,
                                          abs=max(1e-7, 1e-8 / (1 - alpha)))
    for actions in itertools.product(range(3), repeat=3):
        ev = evaluate_policy(mdp, post, np.array(actions), alpha, lam)
        assert ev.objective <= sol.objective + 1e-6
    # and every random stochastic policy
    rng = np.random.default_rng(seed)
    for _ in range(20):
        pi = rng.dirichlet(np.ones(3), size=3)
        assert evaluate_policy(mdp, post, pi, alpha, lam).objective <= sol.objective + 1e-6


@pytest.mark.parametrize("alpha, lam", [(0.0, 0.5), (0.9, 0.0), (0.95, 0.5), (0.99, 0.25)])
def test_clarabel_and_highs_agree(alpha, lam):
    mdp, post = random_instance(8, 3, 4, 30, seed=11)
    a = solve_broil(mdp, post, alpha, lam, solver="clarabel")
    b = solve_broil(mdp, post, alpha, lam, solver="highs")
    assert a.objective == pytest.approx(b.objective, rel=1e-6, abs=1e-7)
    assert b.objective == pytest.approx(b.lp_objective, rel=1e-7, abs=1e-8)


def test_frontier_matches_single_solves_and_is_monotone():
    env = lava_corridor()
    lams = [0.0, 0.25, 0.5, 0.75, 0.9, 1.0]
    front = frontier(env.mdp, env.posterior, 0.9, lams)
    for lam, sol in zip(lams, front.solutions, strict=True):
        single = solve_broil(env.mdp, env.posterior, 0.9, lam)
        assert sol.objective == pytest.approx(single.objective, abs=1e-6)
    # scalarising two objectives: raising lam can only trade CVaR for expected return
    assert np.all(np.diff(front.expected_returns) >= -1e-6)
    assert np.all(np.diff(front.cvars) <= 1e-6)


def test_problem_is_compiled_once():
    """lam is a Parameter of a DPP problem, so a frontier re-solves without recompiling."""
    mdp, post = two_state_chain()
    problem = BroilLP(mdp, post, 0.5)
    assert problem.problem.is_dpp()
    first, second = problem.solve(0.0), problem.solve(1.0)
    assert first.objective != pytest.approx(second.objective)


def test_lava_corridor_risk_aversion():
    env = lava_corridor()
    neutral = solve_broil(env.mdp, env.posterior, 0.9, 1.0)
    averse = solve_broil(env.mdp, env.posterior, 0.9, 0.0)
    # mean red weight +0.13 > 0: the risk-neutral policy lives in the lava; CVaR avoids it
    assert neutral.feature_expectations[1] > 90
    assert averse.feature_expectations[1] < 1e-4


def test_baselines():
    mdp, post = random_instance(6, 3, 3, 10, seed=5)
    base = baselines(mdp, post, alpha=0.9, lam=0.5)
    lp_mean = solve_broil(mdp, post, 0.9, 1.0)
    assert base["mean"].expected_return == pytest.approx(lp_mean.expected_return, rel=1e-6)
    # MAP: optimal for the most probable hypothesis alone
    map_value = mdp.policy_iteration(mdp.reward(post.map_weights)).value
    assert base["map"].returns[post.map_index] == pytest.approx(map_value, rel=1e-8)
    # max-min: its worst return beats that of every BROIL solution and every det. policy
    worst = base["maxmin"].returns.min()
    for lam in (0.0, 0.5, 1.0):
        assert worst >= solve_broil(mdp, post, 0.9, lam).returns.min() - 1e-6
    for actions in itertools.product(range(3), repeat=6):
        assert worst >= mdp.returns(np.array(actions), post).min() - 1e-6


def test_gridworld_solution_is_exact():
    env = random_gridworld(8, 4, m=40, seed=2)
    sol = solve_broil(env.mdp, env.posterior, 0.95, 0.5)
    assert sol.objective == pytest.approx(sol.lp_objective, rel=1e-6)
    np.testing.assert_allclose(sol.policy.sum(axis=1), 1.0)
    assert sol.occupancy.sum() == pytest.approx(1 / (1 - env.mdp.gamma))


def test_solution_at_lam_one_reports_exact_cvar():
    """At lam = 1 the LP's sigma is arbitrary; cvar must come from the policy's returns."""
    env = lava_corridor()
    sol = solve_broil(env.mdp, env.posterior, 0.9, 1.0)
    from broil.risk import cvar

    assert sol.cvar == pytest.approx(cvar(sol.returns, env.posterior.probs, 0.9))


# ----------------------------------------------------------------- errors
def test_solver_status_errors():
    x = cp.Variable()
    infeasible = cp.Problem(cp.Maximize(x), [x >= 1, x <= 0])
    infeasible.solve(solver=cp.CLARABEL)
    with pytest.raises(SolverError, match="infeasible"):
        check_status(infeasible, "clarabel")
    unbounded = cp.Problem(cp.Maximize(x), [x >= 0])
    unbounded.solve(solver=cp.CLARABEL)
    with pytest.raises(SolverError, match="unbounded"):
        check_status(unbounded, "clarabel")


def test_solver_failure_is_reported():
    mdp, post = two_state_chain()
    with pytest.raises(SolverError, match="did not solve|failed"):
        solve_broil(mdp, post, 0.5, 0.5, max_iter=1)


@pytest.mark.parametrize("kwargs, match", [
    (dict(alpha=1.0), "alpha"),
    (dict(lam=1.2), "lam"),
    (dict(lam=-1.0), "lam"),
    (dict(solver="gurobi"), "solver must be one of"),
])
def test_bad_arguments(kwargs, match):
    mdp, post = two_state_chain()
    with pytest.raises(ValueError, match=match):
        solve_broil(mdp, post, **(dict(alpha=0.5, lam=0.5) | kwargs))


def test_feature_count_mismatch():
    mdp, _ = two_state_chain()
    with pytest.raises(ValueError, match="k=2 features, the MDP has k=4"):
        BroilLP(mdp, RewardPosterior(np.ones((3, 2))), 0.5)
    with pytest.raises(ValueError, match="TabularMDP"):
        solve_broil("not an mdp", RewardPosterior(np.ones((3, 2))))


def test_bad_frontier_lams():
    mdp, post = two_state_chain()
    with pytest.raises(ValueError, match="lam"):
        frontier(mdp, post, 0.5, [0.0, 2.0])
    with pytest.raises(ValueError, match="empty"):
        frontier(mdp, post, 0.5, [])
