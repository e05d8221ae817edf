"""The gradient check: exact gradient = finite differences; the sampled estimators are
unbiased where they should be (their mean over seeds within standard errors of the exact
gradient) and biased where they should be (the paper's weights at a boundary atom, gamma^t
dropped)."""

import numpy as np
import pytest
from helpers import random_instance
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from broil import RewardPosterior, TabularMDP
from broil.envs import lava_corridor, mdp_and_posterior
from broil.risk import broil_objective
from pg import tabular
from pg.core import broil_step_weights, surrogate_feature_change, surrogate_step_weights


def objective(mdp, post, alpha, lam, logits):
    return broil_objective(mdp.returns(tabular.softmax(logits), post), post.probs, alpha, lam)


def tie_free(mdp, post, alpha, logits, margin=1e-3):
    """No two returns within ``margin`` and the tail boundary not at an atom's edge: the
    objective is differentiable there."""
    psi = np.sort(mdp.returns(tabular.softmax(logits), post))
    if np.min(np.diff(psi)) < margin * max(1.0, np.ptp(psi)):
        return False
    order = np.argsort(mdp.returns(tabular.softmax(logits), post))
    cum = np.cumsum(post.probs[order])[:-1]  # the mass below each atom boundary
    return cum.size == 0 or np.min(np.abs(cum - (1 - alpha))) > 1e-3


@settings(max_examples=15, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(st.integers(0, 10_000), st.sampled_from([0.0, 0.5, 0.9]),
       st.sampled_from([0.0, 0.3, 1.0]), st.integers(2, 6), st.integers(2, 3))
def test_exact_gradient_is_the_finite_difference_gradient(seed, alpha, lam, S, A):
    mdp, post = random_instance(S, A, 2, 5, seed, gamma=0.8, concentration=0.5)
    logits = np.random.default_rng(seed).normal(size=(S, A))
    assume(tie_free(mdp, post, alpha, logits))
    eps = 1e-6
    fd = np.zeros((S, A))
    for s in range(S):
        for a in range(A):
            step = np.zeros((S, A))
            step[s, a] = eps
            fd[s, a] = (objective(mdp, post, alpha, lam, logits + step)
                        - objective(mdp, post, alpha, lam, logits - step)) / (2 * eps)
    np.testing.assert_allclose(tabular.exact_gradient(mdp, post, alpha, lam, logits), fd,
                               atol=1e-6 * max(1.0, np.abs(fd).max()))


def sampled(mdp, post, alpha, lam, logits, estimator, episodes, seeds, **kw):
    return np.array([tabular.estimate_gradient(mdp, post, alpha, lam, logits, estimator,
                                               episodes=episodes, seed=s, **kw)
                     for s in seeds])


@pytest.mark.parametrize("estimator", ["gae", "rtg", "all-actions"])
@pytest.mark.parametrize("alpha, lam", [(0.0, 1.0), (0.9, 0.3)])
def test_gae_rtg_and_all_actions_are_unbiased(estimator, alpha, lam):
    """Mean over 30 seeds within 4 standard errors of the exact gradient, every entry. At
    (0.9, 0.3) the hypotheses' returns are far apart, so the batch's BROIL weights are the
    exact ones and only sampling noise remains."""
    mdp, post = random_instance(4, 2, 2, 3, seed=3, gamma=0.8, concentration=0.5)
    post = RewardPosterior(post.weights * np.array([[1.0], [3.0], [-2.0]]), post.probs)
    logits = np.random.default_rng(0).normal(size=(4, 2))
    assert tie_free(mdp, post, alpha, logits, margin=0.2)
    exact = tabular.exact_gradient(mdp, post, alpha, lam, logits)
    draws = sampled(mdp, post, alpha, lam, logits, estimator, 2000, range(30))
    stderr = draws.std(axis=0, ddof=1) / np.sqrt(len(draws))
    assert np.all(np.abs(draws.mean(axis=0) - exact) < 4 * stderr + 1e-12)


def test_the_error_shrinks_with_episodes():
    mdp, post = random_instance(5, 3, 2, 4, seed=1, gamma=0.8, concentration=0.5)
    logits = np.random.default_rng(1).normal(size=(5, 3))
    exact = tabular.exact_gradient(mdp, post, 0.5, 0.5, logits)

    def error(n):
        draws = sampled(mdp, post, 0.5, 0.5, logits, "gae", n, range(5))
        return np.mean(np.linalg.norm(draws - exact, axis=(1, 2))) / np.linalg.norm(exact)

    small, large = error(100), error(10_000)
    assert large < small / 4  # 1/sqrt(N) would give a factor of 10



def test_all_actions_remove_the_noise_of_the_action_draws():
    """The same episodes, the same exact critic: summing over all actions instead of the
    sampled one leaves only the states' noise, so the error is smaller at every N."""
    mdp, post = random_instance(5, 3, 2, 4, seed=1, gamma=0.8, concentration=0.5)
    logits = np.random.default_rng(1).normal(size=(5, 3))
    exact = tabular.exact_gradient(mdp, post, 0.9, 1.0, logits)
    for n in (100, 1_000):
        errors = {e: np.mean([np.linalg.norm(g - exact) for g in sampled(
            mdp, post, 0.9, 1.0, logits, e, n, range(5))]) for e in ("gae", "all-actions")}
        assert errors["all-actions"] < errors["gae"] / 1.5

def test_the_paper_weights_are_biased_at_a_boundary_atom():
    """Two identical hypotheses share the tail boundary: the exact weights split it, Eq. 9
    gives both the full tail weight (more than the CVaR mass)."""
    mdp, post = random_instance(4, 2, 2, 1, seed=0, gamma=0.8, concentration=0.5)
    w = post.weights[0]
    post = RewardPosterior([w, w, -w], [0.3, 0.3, 0.4])
    logits = np.zeros((4, 2))
    exact = tabular.exact_gradient(mdp, post, 0.5, 0.0, logits)
    draws = sampled(mdp, post, 0.5, 0.0, logits, "paper", 5000, range(10))
    stderr = draws.std(axis=0, ddof=1) / np.sqrt(len(draws))
    assert np.max(np.abs(draws.mean(axis=0) - exact) / (stderr + 1e-12)) > 10


@pytest.mark.slow
def test_dropping_the_discount_of_states_is_a_bias():
    env = lava_corridor()
    logits = np.zeros((env.mdp.n_states, env.mdp.n_actions))
    exact = tabular.exact_gradient(env.mdp, env.posterior, 0.9, 1.0, logits)
    kept, dropped = (tabular.estimate_gradient(env.mdp, env.posterior, 0.9, 1.0, logits,
                                               episodes=20_000, seed=0, discount_states=d)
                     for d in (True, False))
    err = [np.linalg.norm(g - exact) / np.linalg.norm(exact) for g in (kept, dropped)]
    assert err[0] < 0.05 and err[1] > 2 * err[0]


def test_bad_input_is_named():
    mdp, post = random_instance(3, 2, 2, 2, seed=0)
    with pytest.raises(ValueError, match="logits must have shape"):
        tabular.exact_gradient(mdp, post, 0.5, 0.5, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="estimator must be one of"):
        tabular.estimate_gradient(mdp, post, 0.5, 0.5, np.zeros((3, 2)), estimator="td")
    with pytest.raises(ValueError, match="episodes must be at least 1"):
        tabular.estimate_gradient(mdp, post, 0.5, 0.5, np.zeros((3, 2)), episodes=0)
    with pytest.raises(ValueError, match="k="):
        tabular.exact_gradient(mdp, RewardPosterior(np.ones((1, 3))), 0.5, 0.5,
                               np.zeros((3, 2)))


@pytest.mark.parametrize("option, bad, message", [
    ("discount_states", "no", "discount_states must be True or False"),
    ("gae_lambda", 2.0, "gae_lambda must be in"),
    ("gae_lambda", float("nan"), "gae_lambda must contain only finite"),
    ("horizon", 0, "horizon must be at least 1"),
    ("horizon", -3, "horizon must be at least 1"),
    ("episodes", 2.9, "episodes must be an integer"),
    ("episodes", "abc", "episodes must be an integer"),
    ("episodes", None, "episodes must be an integer"),
    ("seed", -1, "seed must be at least 0"),
    ("chunk_steps", 0, "chunk_steps must be at least 1"),
])
def test_bad_estimate_options_are_named(option, bad, message):
    mdp, post = random_instance(3, 2, 2, 2, seed=0)
    with pytest.raises(ValueError, match=message):
        tabular.estimate_gradient(mdp, post, 0.5, 0.5, np.zeros((3, 2)),
                                  **({"episodes": 10} | {option: bad}))


def test_sampled_episodes_follow_the_policy_and_end_in_terminal_states():
    P = np.zeros((3, 2, 3))
    P[0, 0, 1] = P[0, 1, 2] = 1.0  # action 0 -> state 1, action 1 -> state 2 (terminal)
    P[1, :, 0] = 1.0
    P[2, :, 2] = 1.0
    phi = np.ones((3, 2, 1))
    phi[2] = 0.0
    mdp = TabularMDP(P, [1.0, 0.0, 0.0], 0.5, phi)
    policy = np.array([[0.75, 0.25], [0.5, 0.5], [0.5, 0.5]])
    ep = tabular.sample_episodes(mdp, policy, 40_000, np.random.default_rng(0), horizon=500)
    first = ep["actions"][0]
    assert abs(np.mean(first == 1) - 0.25) < 0.01
    # an episode ends with action 1 in state 0, so lengths are geometric(0.25) in pairs
    lengths = ep["alive"].sum(axis=0)
    assert np.all(lengths % 2 == 1) and abs(lengths.mean() - (2 / 0.25 - 1)) < 0.1
    assert np.all(ep["terminated"].sum(axis=0) == 1)


# ----------------------------------------------------------------- PPO's surrogate weights
def test_surrogate_feature_change_by_hand():
    ratio = np.array([1.5, 1.0, 0.5])
    feature_adv = np.array([[1.0, 0.0], [2.0, 1.0], [-1.0, 3.0]])
    step_discount = np.array([1.0, 0.9, 0.81])
    # 1 * 0.5 * (1, 0) + 0 + 0.81 * (-0.5) * (-1, 3) = (0.905, -1.215), over 2 episodes
    np.testing.assert_allclose(surrogate_feature_change(ratio, feature_adv, step_discount, 2),
                               [0.4525, -0.6075])


def test_surrogate_feature_change_is_the_first_order_change_of_mu():
    """Sampled episodes of pi, ratios to a nearby pi', the exact feature advantages: the
    estimate is unbiased for the performance-difference lemma's first-order change,
    which in turn is mu(pi') - mu(pi) up to second order (both computed exactly)."""
    mdp, _ = mdp_and_posterior("random-mdp")
    rng = np.random.default_rng(0)
    logits = rng.normal(size=(mdp.n_states, mdp.n_actions))
    pi = tabular.softmax(logits)
    pi_new = tabular.softmax(logits + 0.05 * rng.normal(size=logits.shape))
    values = tabular.successor_features(mdp, pi)  # (S, k)
    next_values = (mdp.transition_matrix @ values).reshape(mdp.n_states, mdp.n_actions, -1)
    q = mdp.features + mdp.gamma * next_values
    adv = q - values[:, None, :]  # (S, A, k)
    first_order = np.einsum("s,sa,sak->k", mdp.state_occupancy(pi), pi_new - pi, adv)
    change = mdp.feature_expectations(pi_new) - mdp.feature_expectations(pi)
    np.testing.assert_allclose(first_order, change, atol=0.1 * np.abs(change).max())

    n = 20_000
    ep = tabular.sample_episodes(mdp, pi, n, rng)
    s, a, alive = ep["states"], ep["actions"], ep["alive"]
    discount = mdp.gamma ** np.arange(len(s))[:, None] * alive  # (T, N), 0 once ended
    ratio = pi_new[s, a] / pi[s, a]
    estimate = surrogate_feature_change(ratio.ravel(), adv[s, a].reshape(-1, mdp.k),
                                        discount.ravel(), n)
    per_episode = np.einsum("tn,tnk->nk", discount * (ratio - 1), adv[s, a])
    np.testing.assert_allclose(estimate, per_episode.mean(0))
    se = per_episode.std(0) / np.sqrt(n)
    assert np.all(np.abs(estimate - first_order) < 4 * se), (estimate, first_order, se)


def test_surrogate_step_weights_at_no_change_are_the_batch_weights():
    mdp, post = mdp_and_posterior("random-mdp")
    mu = mdp.feature_expectations(np.full((mdp.n_states, mdp.n_actions), 1 / mdp.n_actions))
    stats = broil_step_weights(mu[None], post, 0.9, 0.5)
    moved = surrogate_step_weights(stats, np.zeros(mdp.k), post, 0.9, 0.5)
    np.testing.assert_allclose(moved["w_bar"], stats["w_bar"])
    # at a change delta they are the batch weights of mu + delta
    delta = np.random.default_rng(1).normal(size=mdp.k)
    shifted = surrogate_step_weights(stats, delta, post, 0.9, 0.5)
    expected = broil_step_weights((mu + delta)[None], post, 0.9, 0.5)
    for key in ("psi", "c", "w_bar"):
        np.testing.assert_allclose(shifted[key], expected[key])
