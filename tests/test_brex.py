"""B-REX: likelihood, sampler, exact posterior by quadrature, discretisation, I/O."""

import numpy as np
import pytest

from broil import RewardPosterior
from broil.brex import (
    BrexResult,
    log_likelihood,
    sample_posterior,
    to_posterior,
    trajectory_features,
)
from broil.envs.pointbot_demos import demo_set, rank_by_return


def brute_force_log_likelihood(w, features, prefs, beta):
    total = 0.0
    for i, j in prefs:
        ri, rj = beta * w @ features[i], beta * w @ features[j]
        total += np.log(np.exp(rj) / (np.exp(ri) + np.exp(rj)))
    return total


def angle_posterior(features, prefs, beta, edges):
    """Exact posterior mass per angle bin: uniform prior on the circle, quadrature."""
    fine = np.linspace(-np.pi, np.pi, 200_001)
    w = np.stack([np.cos(fine), np.sin(fine)], axis=1)
    ll = log_likelihood(w, features, prefs, beta)
    density = np.exp(ll - ll.max())
    mass, _ = np.histogram(fine, bins=edges, weights=density)
    return mass / mass.sum()


FEATURES = np.array([[3.0, 1.0], [1.0, 2.0], [0.5, 4.0], [2.0, 2.0], [4.0, 0.0]])
PREFS_A = [(4, 0), (0, 3), (3, 1), (1, 2)]  # consistent with w ~ (-1, 1)/sqrt(2)
PREFS_B = [(1, 0), (2, 1), (2, 3), (0, 4)]  # consistent with w ~ (1, -0.5)


def test_likelihood_matches_brute_force():
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(6, 3))
    prefs = [(0, 1), (2, 1), (5, 3), (4, 0), (1, 5)]
    w = rng.normal(size=(7, 3))
    got = log_likelihood(w, feats, prefs, beta=0.7)
    want = [brute_force_log_likelihood(v, feats, prefs, 0.7) for v in w]
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_trajectory_features():
    steps = [np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]]), np.array([[0.0, 1.0]])]
    np.testing.assert_allclose(trajectory_features(steps), [[2, 1], [0, 1]])
    np.testing.assert_allclose(trajectory_features(steps, discount=0.5), [[1.25, 0.5], [0, 1]])


def test_samples_are_unit_vectors_and_reproducible():
    a = sample_posterior(FEATURES, PREFS_A, n_steps=3000, burn_in=100, thin=3, chains=3, seed=7)
    b = sample_posterior(FEATURES, PREFS_A, n_steps=3000, burn_in=100, thin=3, chains=3, seed=7)
    c = sample_posterior(FEATURES, PREFS_A, n_steps=3000, burn_in=100, thin=3, chains=3, seed=8)
    np.testing.assert_allclose(np.linalg.norm(a.samples, axis=1), 1.0)
    np.testing.assert_array_equal(a.chains, b.chains)
    assert not np.array_equal(a.chains, c.chains)
    assert a.chains.shape == (3, (3000 - 100 - 1) // 3 + 1, 2)
    assert np.all((a.accept_rates > 0) & (a.accept_rates < 1))
    # the stored log-likelihoods are those of the stored samples
    np.testing.assert_allclose(a.log_likelihoods[1],
                               log_likelihood(a.chains[1], FEATURES, PREFS_A), rtol=1e-10)


@pytest.mark.parametrize("prefs, beta", [(PREFS_A, 1.0), (PREFS_B, 0.5)])
def test_mcmc_matches_the_exact_angle_posterior(prefs, beta):
    res = sample_posterior(FEATURES, prefs, beta=beta, n_steps=60_000, burn_in=1000, thin=5,
                           chains=4, seed=1)
    edges = np.linspace(-np.pi, np.pi, 73)
    exact = angle_posterior(FEATURES, prefs, beta, edges)
    angles = np.arctan2(res.samples[:, 1], res.samples[:, 0])
    counts, _ = np.histogram(angles, bins=edges)
    total_variation = 0.5 * np.abs(counts / counts.sum() - exact).sum()
    assert total_variation < 0.05
    assert np.all(res.diagnostics()["rhat"] < 1.01)


def test_consistent_preferences_concentrate_the_posterior():
    """Adding the reverse of some pairs (contradictions) makes the posterior wider."""
    w_true = np.array([-1.0, 1.0]) / np.sqrt(2)
    feats = np.random.default_rng(3).normal(size=(10, 2)) * 0.5
    order = np.argsort(feats @ w_true)
    consistent = [(order[a], order[b]) for a in range(10) for b in range(a + 1, 10)]
    contradicted = consistent + [(j, i) for i, j in consistent[::2]]

    def spread(prefs):  # circular variance: 0 when concentrated, 1 when uniform
        res = sample_posterior(feats, prefs, n_steps=40_000, burn_in=1000, thin=5, seed=0)
        return 1 - np.linalg.norm(res.samples.mean(axis=0)), res

    tight, res = spread(consistent)
    wide, _ = spread(contradicted)
    assert wide > 1.5 * tight
    assert res.mean_weights @ w_true / np.linalg.norm(res.mean_weights) > 0.9


def test_rhat_flags_chains_that_do_not_mix():
    # tiny steps from opposite starting points: the chains cannot meet
    res = sample_posterior(FEATURES, PREFS_A, n_steps=2000, burn_in=0, thin=1, chains=2,
                           step_size=1e-4, init=np.array([[1.0, 0.0], [-1.0, 0.0]]), seed=0)
    assert np.max(res.diagnostics()["rhat"]) > 1.5


def test_to_posterior_boxes():
    rng = np.random.default_rng(0)
    samples = rng.normal(size=(5000, 2))
    post = to_posterior(samples, bins=50)
    assert isinstance(post, RewardPosterior)
    assert post.probs.sum() == pytest.approx(1.0) and post.m <= 2500
    width = np.ptp(samples, axis=0) / 50
    assert np.all(np.abs(post.mean_weights - samples.mean(axis=0)) <= width / 2 + 1e-12)
    # equal-weight posterior keeps every sample
    assert RewardPosterior.from_samples(samples).m == 5000


def test_save_and_load(tmp_path):
    res = sample_posterior(FEATURES, PREFS_A, n_steps=2000, burn_in=100, thin=2, chains=2)
    back = BrexResult.load(res.save(tmp_path / "chain.npz"))
    np.testing.assert_array_equal(back.chains, res.chains)
    assert back.config == res.config
    post = res.to_posterior()
    again = RewardPosterior.load(post.save(tmp_path / "posterior.npz"))
    np.testing.assert_array_equal(again.weights, post.weights)
    np.testing.assert_array_equal(again.probs, post.probs)


def test_pointbot_demonstrations_rank_through_below_around():
    demos = demo_set(5, 5, seed=0)
    through = [d for d in demos if d.route == "through"]
    around = [d for d in demos if d.route != "through"]
    assert all(d.features[0] > 0 for d in through) and all(d.features[0] == 0 for d in around)
    prefs = rank_by_return(demos)
    assert len(prefs) == 45
    # with an obstacle cost of -100 every through demo is worse than every detour
    assert all((i, j) in prefs for i in range(5) for j in range(5, 10))


@pytest.mark.parametrize("kwargs, match", [
    (dict(preferences=[(0, 9)]), "out of range"),
    (dict(preferences=[(1, 1)]), "with itself"),
    (dict(preferences=[]), "must not be empty"),
    (dict(preferences=[(0, 1.5)]), "integer"),
    (dict(features=np.array([[np.nan, 1.0], [0.0, 1.0]])), "finite"),
    (dict(beta=0.0), "beta"),
    (dict(beta=-1.0), "beta"),
    (dict(thin=0), "thin"),
    (dict(burn_in=500), "burn_in"),
    (dict(step_size=0.0), "step_size"),
    (dict(chains=0), "chains"),
])
def test_bad_input(kwargs, match):
    args = dict(features=FEATURES, preferences=PREFS_A, n_steps=500, burn_in=10) | kwargs
    with pytest.raises(ValueError, match=match):
        sample_posterior(**args)
