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
from broil.io import save_npz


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


def ranked_problem(k, n_pairs, n_demos, seed=0):
    """Gaussian feature counts, random pairs ranked by a hidden unit weight vector: a
    posterior that concentrates around it (not degenerate), so a fixed step of 0.5 is far
    too wide."""
    rng = np.random.default_rng(seed)
    feats = rng.normal(size=(n_demos, k))
    w_true = rng.normal(size=k)
    reward = feats @ w_true
    pairs = set()
    while len(pairs) < n_pairs:
        i, j = rng.choice(n_demos, 2, replace=False)
        pairs.add((i, j) if reward[i] < reward[j] else (j, i))
    return feats, sorted(pairs)


def test_adapt_false_is_unchanged():
    """Without adaptation the chains are those of the fixed-step sampler, to the bit
    (values recorded before adaptation existed)."""
    res = sample_posterior(FEATURES, PREFS_A, n_steps=3000, burn_in=100, thin=3, chains=3, seed=7)
    assert res.chains[0, -1].tolist() == [-0.9660382611191489, 0.2583990674400567]
    assert res.log_likelihoods[2, -1] == -1.2165303806537486
    assert res.accept_rates.tolist() == [0.8066666666666666, 0.8, 0.7803333333333333]
    np.testing.assert_array_equal(res.step_sizes, [0.5, 0.5, 0.5])
    assert res.config["adapt"] is False and res.config["target_accept"] == 0.25


@pytest.mark.slow
@pytest.mark.parametrize("adapt", [False, True])
@pytest.mark.parametrize("prefs, beta", [(PREFS_A, 1.0), (PREFS_B, 0.5)])
def test_mcmc_matches_the_exact_angle_posterior(prefs, beta, adapt):
    res = sample_posterior(FEATURES, prefs, beta=beta, n_steps=60_000, burn_in=1000, thin=5,
                           chains=4, seed=1, adapt=adapt)
    if adapt:  # so wide a posterior accepts about half of even uniform proposals: the
        # step grows from 0.5 (acceptance 0.8) to one that spreads proposals over the circle
        assert np.all(res.step_sizes > 2) and np.all(res.accept_rates < 0.6)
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


def test_adaptation_reaches_the_target_acceptance():
    feats, prefs = ranked_problem(k=16, n_pairs=600, n_demos=60, seed=1)
    kwargs = dict(n_steps=6000, burn_in=3000, thin=10, chains=2, step_size=0.5, seed=0)
    fixed = sample_posterior(feats, prefs, **kwargs)
    assert np.all(fixed.accept_rates < 0.05)
    for target in (0.25, 0.4):
        tuned = sample_posterior(feats, prefs, adapt=True, target_accept=target, **kwargs)
        assert np.all(np.abs(tuned.accept_rates - target) < 0.1), tuned.accept_rates
        assert np.all(tuned.step_sizes < 0.5) and tuned.config["target_accept"] == target
    # a higher target needs a smaller step
    assert np.all(tuned.step_sizes < sample_posterior(
        feats, prefs, adapt=True, **kwargs).step_sizes)


def test_adapted_step_is_frozen_after_burn_in():
    feats, prefs = ranked_problem(k=16, n_pairs=600, n_demos=60, seed=1)
    kwargs = dict(burn_in=300, thin=1, chains=1, step_size=0.5, seed=2, adapt=True)
    short = sample_posterior(feats, prefs, n_steps=300 + 2000, **kwargs)
    res = sample_posterior(feats, prefs, n_steps=300 + 20_000, **kwargs)
    # the tuned step does not depend on how long the kept chain is, nor does its start
    np.testing.assert_array_equal(short.step_sizes, res.step_sizes)
    np.testing.assert_array_equal(short.chains, res.chains[:, :2000])
    # three windows of tuning leave the step far too wide (acceptance near 0.01, not 0.25),
    # and it stays so: still tuning, the last 5,000 of 20,000 steps would reach the target
    moved = np.any(np.diff(res.chains[0], axis=0) != 0, axis=1)
    early, late = moved[:5000].mean(), moved[-5000:].mean()
    assert early < 0.05 and late < 0.05
    # accept_rates counts the kept steps only (t >= burn_in): each move is one acceptance,
    # plus possibly that of step burn_in itself
    assert res.accept_rates[0] * 20_000 - moved.sum() in (0, 1)


def test_adaptation_is_reproducible_whatever_the_blocks():
    """The tuning state carries over from one block of steps to the next, per chain."""
    kwargs = dict(n_steps=3000, burn_in=1000, thin=1, chains=3, seed=4, adapt=True)
    a = sample_posterior(FEATURES, PREFS_B, **kwargs)
    b = sample_posterior(FEATURES, PREFS_B, block=137, **kwargs)
    np.testing.assert_array_equal(a.chains, b.chains)
    np.testing.assert_array_equal(a.step_sizes, b.step_sizes)
    assert len(set(a.step_sizes)) == 3  # each chain tunes its own step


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
    np.testing.assert_array_equal(back.step_sizes, [0.5, 0.5])
    assert back.config == res.config
    tuned = sample_posterior(FEATURES, PREFS_A, n_steps=2000, burn_in=500, chains=2, adapt=True)
    back = BrexResult.load(tuned.save(tmp_path / "tuned.npz"))
    np.testing.assert_array_equal(back.step_sizes, tuned.step_sizes)
    assert back.config["adapt"] is True
    # a file saved before step sizes were recorded: every chain had config's step_size
    save_npz(tmp_path / "old.npz", chains=res.chains, log_likelihoods=res.log_likelihoods,
             accept_rates=res.accept_rates, seconds=res.seconds,
             config=np.array('{"step_size": 0.3, "chains": 2}'))
    old = BrexResult.load(tmp_path / "old.npz")
    np.testing.assert_array_equal(old.step_sizes, [0.3, 0.3])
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
    (dict(target_accept=0.0), "target_accept"),
    (dict(target_accept=1.0, adapt=True), "target_accept"),
    (dict(target_accept=np.nan), "target_accept"),
    (dict(target_accept="high"), "target_accept"),
    (dict(adapt=True, burn_in=0), "burn_in must be at least 1 with adapt=True"),
    (dict(adapt="yes"), "adapt"),
])
def test_bad_input(kwargs, match):
    args = dict(features=FEATURES, preferences=PREFS_A, n_steps=500, burn_in=10) | kwargs
    with pytest.raises(ValueError, match=match):
        sample_posterior(**args)
