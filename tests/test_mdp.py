"""TabularMDP and RewardPosterior: validation, exact evaluation, policy iteration."""

import itertools

import numpy as np
import pytest
import scipy.sparse as sp
from helpers import random_instance, random_policy

from broil import RewardPosterior, TabularMDP, evaluate_policy
from broil.envs import random_gridworld


def random_mdp(S=5, A=3, k=4, gamma=0.9, seed=0, state_features=False):
    return random_instance(S, A, k, 1, seed, gamma, concentration=0.5,
                           state_features=state_features)[0]


def value_iteration(mdp, reward, n_iter=3000):
    """Independent reference: dense Bellman optimality iteration."""
    P = mdp.transitions
    V = np.zeros(mdp.n_states)
    for _ in range(n_iter):
        V = np.max(reward + mdp.gamma * P @ V, axis=1)
    return V


# ----------------------------------------------------------------- exact evaluation
def test_occupancy_matches_power_series():
    mdp = random_mdp()
    pi = random_policy(mdp)
    P_pi = np.einsum("sa,sat->st", pi, mdp.transitions)
    d, term = np.zeros(mdp.n_states), mdp.initial.copy()
    for _ in range(600):  # sum_t gamma^t p0 P_pi^t, truncated far past gamma^t ~ 1e-27
        d += term
        term = mdp.gamma * term @ P_pi
    u = mdp.occupancy(pi)
    np.testing.assert_allclose(u, d[:, None] * pi, atol=1e-12)
    assert u.sum() == pytest.approx(1 / (1 - mdp.gamma))


def test_returns_equal_occupancy_times_reward():
    mdp = random_mdp()
    post = RewardPosterior(np.random.default_rng(3).normal(size=(7, mdp.k)))
    pi = random_policy(mdp, 1)
    u = mdp.occupancy(pi)
    expected = [np.sum(u * mdp.reward(w)) for w in post.weights]
    np.testing.assert_allclose(mdp.returns(pi, post), expected)
    # and equal p0 . V_pi for each reward
    np.testing.assert_allclose(
        [mdp.initial @ mdp.evaluate(pi, mdp.reward(w)) for w in post.weights], expected)


def test_state_features_broadcast_like_full_features():
    mdp_s = random_mdp(state_features=True)
    full = np.broadcast_to(mdp_s.state_features[:, None, :], mdp_s.features.shape).copy()
    mdp_f = TabularMDP(mdp_s.transitions, mdp_s.initial, mdp_s.gamma, full)
    pi = random_policy(mdp_s)
    np.testing.assert_allclose(mdp_s.feature_expectations(pi), mdp_f.feature_expectations(pi))


def test_sparse_and_dense_transitions_agree():
    mdp = random_mdp()
    sparse = TabularMDP(sp.csr_matrix(mdp.transitions.reshape(-1, mdp.n_states)),
                        mdp.initial, mdp.gamma, mdp.features)
    pi = random_policy(mdp)
    np.testing.assert_allclose(sparse.occupancy(pi), mdp.occupancy(pi))


def test_policy_from_occupancy_inverts_occupancy():
    mdp = random_mdp(S=6)
    pi = random_policy(mdp, 4)
    u = mdp.occupancy(pi)
    np.testing.assert_allclose(mdp.policy_from_occupancy(u), pi, atol=1e-10)


def test_policy_from_occupancy_is_uniform_where_unvisited():
    mdp = random_mdp(S=3, A=2)
    u = np.array([[1.0, 3.0], [0.0, 0.0], [2.0, 0.0]])
    np.testing.assert_allclose(mdp.policy_from_occupancy(u), [[0.25, 0.75], [0.5, 0.5], [1, 0]])


def test_integer_policy_is_one_hot():
    mdp = random_mdp(S=4, A=3)
    actions = np.array([0, 2, 1, 2])
    np.testing.assert_allclose(mdp.check_policy(actions), np.eye(3)[actions])


# ----------------------------------------------------------------- policy iteration
@pytest.mark.parametrize("seed", range(4))
def test_policy_iteration_matches_value_iteration(seed):
    mdp = random_mdp(S=8, A=3, seed=seed)
    r = mdp.reward(np.random.default_rng(seed).normal(size=mdp.k))
    res = mdp.policy_iteration(r)
    np.testing.assert_allclose(res.values, value_iteration(mdp, r), atol=1e-8)


def test_policy_iteration_beats_every_deterministic_policy():
    mdp = random_mdp(S=4, A=3, seed=7)
    r = mdp.reward(np.ones(mdp.k))
    best = max(mdp.initial @ mdp.evaluate(np.array(a), r)
               for a in itertools.product(range(3), repeat=4))
    assert mdp.policy_iteration(r).value == pytest.approx(best)


@pytest.mark.slow
def test_policy_iteration_at_scale():
    """10^5 states: the sparse solve handles it (one test, a few seconds)."""
    env = random_gridworld(316, 8, m=5, slip=0.1, seed=0)
    mdp = env.mdp
    assert mdp.n_states > 10**5 - 1000
    res = mdp.policy_iteration(mdp.reward(env.posterior.mean_weights))
    # Bellman optimality holds at the returned values
    Q = mdp.reward(env.posterior.mean_weights) + mdp.gamma * (
        mdp.transition_matrix @ res.values).reshape(mdp.n_states, mdp.n_actions)
    np.testing.assert_allclose(Q.max(axis=1), res.values, atol=1e-8)


# ----------------------------------------------------------------- validation
def _good():
    P = np.zeros((2, 2, 2))
    P[:, 0, 0] = P[:, 1, 1] = 1.0
    return dict(transitions=P, initial=[0.5, 0.5], gamma=0.5, features=np.eye(2))


@pytest.mark.parametrize("change, match", [
    (dict(gamma=1.0), "gamma"),
    (dict(gamma=-0.1), "gamma"),
    (dict(initial=[0.5, 0.6]), "initial must sum to 1"),
    (dict(initial=[1.5, -0.5]), "initial must be non-negative"),
    (dict(initial=[1.0]), "initial must have length 2"),
    (dict(features=np.eye(3)), "features must have S=2"),
    (dict(features=np.full((2, 2), np.nan)), "features must contain only finite"),
    (dict(features=np.ones((2, 3, 1))), r"features must have shape \(S, A, k\)"),
    (dict(transitions=np.ones((2, 2, 2))), "rows must sum to 1"),
    (dict(transitions=np.ones((2, 2, 3)) / 3), r"shape \(S, A, S\)"),
    (dict(transitions=np.full((2, 2, 2), np.nan)), "transitions must contain only finite"),
    (dict(transitions=np.array([[[1.5, -0.5]] * 2] * 2)), "non-negative"),
])
def test_mdp_rejects_bad_input(change, match):
    with pytest.raises(ValueError, match=match):
        TabularMDP(**(_good() | change))


def test_sparse_transitions_need_n_actions_for_state_features():
    with pytest.raises(ValueError, match="n_actions"):
        TabularMDP(sp.identity(2, format="csr"), [0.5, 0.5], 0.5, np.eye(2))


@pytest.mark.parametrize("policy, match", [
    (np.ones((2, 2)), "rows must sum to 1"),
    (np.ones((3, 2)) / 2, "shape"),
    (np.array([[2.0, -1.0], [0.5, 0.5]]), "non-negative"),
    (np.array([0, 5]), "actions must be in"),
])
def test_bad_policy(policy, match):
    mdp = TabularMDP(**_good())
    with pytest.raises(ValueError, match=match):
        mdp.occupancy(policy)


@pytest.mark.parametrize("kwargs, match", [
    (dict(weights=[[np.inf, 0.0]]), "finite"),
    (dict(weights=np.zeros((0, 2))), "m, k >= 1"),
    (dict(weights=np.ones((2, 2)), probs=[0.2, 0.2]), "sum to 1"),
    (dict(weights=np.ones((2, 2)), probs=[-0.2, 1.2]), "non-negative"),
    (dict(weights=np.ones((2, 2)), probs=[1.0]), "length 2"),
    (dict(weights=np.ones((2, 2, 2))), "dimensions"),
])
def test_posterior_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RewardPosterior(**kwargs)


def test_posterior_feature_mismatch():
    mdp = TabularMDP(**_good())
    with pytest.raises(ValueError, match="k=3"):
        mdp.returns(np.ones((2, 2)) / 2, RewardPosterior(np.ones((1, 3))))
    with pytest.raises(ValueError, match="k=3"):
        evaluate_policy(mdp, RewardPosterior(np.ones((1, 3))), np.ones((2, 2)) / 2, 0.5, 0.5)


def test_posterior_summaries():
    post = RewardPosterior([[1.0, 0.0], [0.0, 2.0]], [0.25, 0.75])
    np.testing.assert_allclose(post.mean_weights, [0.25, 1.5])
    assert post.map_index == 1
    np.testing.assert_allclose(post.returns([1.0, 1.0]), [1.0, 2.0])


def test_check_posterior_names_what_is_wrong():
    mdp = TabularMDP(**_good())
    with pytest.raises(ValueError, match="must be a RewardPosterior"):
        mdp.check_posterior(np.ones((1, 2)))
    post = RewardPosterior(np.ones((1, mdp.k)))
    assert mdp.check_posterior(post) is post


# ----------------------------------------------------------------- what column generation uses
@pytest.mark.parametrize("seed", range(3))
def test_deterministic_state_occupancy_is_the_occupancy_of_the_one_hot_policy(seed):
    mdp = random_mdp(S=7, A=3, seed=seed)
    actions = np.random.default_rng(seed).integers(0, 3, size=7)
    np.testing.assert_allclose(mdp.deterministic_state_occupancy(actions),
                               mdp.occupancy(actions).sum(axis=1), rtol=1e-12)
    with pytest.raises(ValueError, match="actions must be 7 integers"):
        mdp.deterministic_state_occupancy(np.full(7, 3))


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("accuracy", [1.0, 1e-3, 1e-8])
def test_modified_policy_iteration_brackets_the_optimum(seed, accuracy):
    mdp = random_mdp(S=8, A=3, seed=seed, gamma=0.95)
    reward = np.random.default_rng(seed).normal(size=(8, 3))
    best = mdp.policy_iteration(reward)  # Howard's policy iteration: exact
    bracket = mdp.modified_policy_iteration(reward, accuracy)
    assert bracket.lower - 1e-9 <= best.value <= bracket.upper + 1e-9
    assert bracket.upper - bracket.lower <= accuracy
    # the greedy policy is within the bracket's width of the optimum
    value = mdp.initial @ mdp.evaluate(bracket.actions, reward)
    assert value >= best.value - accuracy - 1e-9
    warm = mdp.modified_policy_iteration(reward, accuracy, values=bracket.values)
    assert warm.iterations <= bracket.iterations


def test_modified_policy_iteration_bad_input():
    mdp = random_mdp()
    with pytest.raises(ValueError, match="accuracy must be positive"):
        mdp.modified_policy_iteration(np.zeros((5, 3)), 0.0)
    with pytest.raises(ValueError, match="values must have shape"):
        mdp.modified_policy_iteration(np.zeros((5, 3)), 1e-3, values=np.zeros(4))


def test_advantage_is_q_minus_v_and_averages_to_zero_under_the_policy():
    mdp = random_mdp(S=6, A=3, seed=2)
    pi = random_policy(mdp, seed=2)
    reward = np.random.default_rng(2).normal(size=(6, 3))
    V = mdp.evaluate(pi, reward)
    Q = reward + mdp.gamma * mdp.transitions @ V  # dense, independently
    np.testing.assert_allclose(mdp.advantage(pi, reward), Q - V[:, None], atol=1e-12)
    np.testing.assert_allclose(np.sum(pi * mdp.advantage(pi, reward), axis=1), 0, atol=1e-12)
