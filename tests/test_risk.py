"""broil.risk: hand-computed values, CVaR identities, and a brute-force RU maximisation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from broil.risk import (
    broil_mixture,
    broil_objective,
    broil_weights,
    cvar,
    same_objective_alpha,
    summary,
    tail_weights,
    var,
    worst_case_alpha,
)

ALPHAS = st.sampled_from([0.0, 0.1, 0.25, 0.5, 0.8, 0.9, 0.95, 0.99])


@st.composite
def distributions(draw, max_m=12):
    """(values, probs): integer-valued atoms (so ties are common) with random probabilities."""
    m = draw(st.integers(1, max_m))
    values = draw(arrays(float, m, elements=st.integers(-5, 5).map(float)))
    raw = draw(arrays(float, m, elements=st.floats(0.0, 1.0)))
    if raw.sum() == 0:
        raw[0] = 1.0
    return values, raw / raw.sum()


def ru_objective(sigma, values, probs, alpha):
    """The Rockafellar-Uryasev function whose maximum over sigma is CVaR."""
    return sigma - np.sum(probs * np.maximum(0.0, sigma - values)) / (1.0 - alpha)


def brute_force_var(values, probs, alpha):
    """Smallest atom x with P(X <= x) >= 1 - alpha, by checking every atom."""
    candidates = [x for x in np.sort(values) if probs[values <= x].sum() >= 1 - alpha - 1e-12]
    return candidates[0]


# ----------------------------------------------------------------- hand-computed values
def test_uniform_tail_mean():
    assert cvar([4.0, 1.0, 3.0, 2.0], None, 0.5) == pytest.approx(1.5)
    assert var([4.0, 1.0, 3.0, 2.0], None, 0.5) == pytest.approx(2.0)


def test_boundary_atom_is_split():
    # tail mass 0.75: all of the atom 0 (0.5) and half of the atom 10 (0.25 of 0.5)
    assert cvar([0.0, 10.0], [0.5, 0.5], 0.25) == pytest.approx(2.5 / 0.75)
    np.testing.assert_allclose(tail_weights([0.0, 10.0], [0.5, 0.5], 0.25), [2 / 3, 1 / 3])
    assert var([0.0, 10.0], [0.5, 0.5], 0.25) == 10.0


def test_tail_exactly_on_an_atom_boundary():
    # p = 0.05 at alpha = 0.95: the tail is exactly the worst atom despite float rounding
    assert cvar([-100.0, 20.0], [0.05, 0.95], 0.95) == pytest.approx(-100.0)
    assert var([-100.0, 20.0], [0.05, 0.95], 0.95) == -100.0


def test_paper_pointbot_posterior():
    costs, probs = [20.0, 10.0, 0.0, -10.0, -100.0], [0.4, 0.3, 0.2, 0.05, 0.05]
    assert np.dot(costs, probs) == pytest.approx(5.5)
    assert cvar(costs, probs, 0.95) == pytest.approx(-100.0)
    assert cvar(costs, probs, 0.9) == pytest.approx(-55.0)


def test_worst_case_alpha_by_hand():
    """1 - the smallest positive probability: from there on CVaR is the worst atom, below
    it an atom of that probability at the bottom shares the tail."""
    assert worst_case_alpha([0.95, 0.05]) == pytest.approx(0.95)
    assert worst_case_alpha([0.5, 0.0, 0.3, 0.2]) == pytest.approx(0.8)  # a null atom skipped
    probs = [0.5, 0.3, 0.2]
    for values in ([3.0, 1.0, 2.0], [1.0, 3.0, 2.0], [2.0, 3.0, 1.0]):
        for alpha in (0.8, 0.9, 0.99):
            assert cvar(values, probs, alpha) == pytest.approx(1.0)
    # alpha 0.7: a tail of 0.3 holds the 0.2 atom at 1 and 0.1 of the atom at 2
    assert cvar([2.0, 3.0, 1.0], probs, 0.7) == pytest.approx((0.2 * 1 + 0.1 * 2) / 0.3)
    with pytest.raises(ValueError, match="probs"):
        worst_case_alpha([0.5, 0.6])


def test_broil_weights_hand_computed():
    # lam = 0.5, alpha = 0.5 on uniform (1, 2, 3, 4): q = (0.5, 0.5, 0, 0)
    c = broil_weights([1.0, 2.0, 3.0, 4.0], None, 0.5, 0.5)
    np.testing.assert_allclose(c, [0.375, 0.375, 0.125, 0.125])
    assert broil_objective([1.0, 2.0, 3.0, 4.0], None, 0.5, 0.5) == pytest.approx(2.0)


# ----------------------------------------------------------------- identities
@given(distributions(), ALPHAS)
def test_ru_maximum_equals_tail_mean(dist, alpha):
    values, probs = dist
    # the RU function is concave, piecewise linear with kinks at the atoms: its max is at one
    best = max(ru_objective(x, values, probs, alpha) for x in values)
    assert cvar(values, probs, alpha) == pytest.approx(best, abs=1e-9)
    # VaR is a maximiser
    assert ru_objective(var(values, probs, alpha), values, probs, alpha) == pytest.approx(
        best, abs=1e-9)


@given(distributions(), ALPHAS)
def test_var_is_the_lower_quantile(dist, alpha):
    values, probs = dist
    assert var(values, probs, alpha) == brute_force_var(values, probs, alpha)


@given(distributions())
def test_alpha_zero_is_the_mean(dist):
    values, probs = dist
    assert cvar(values, probs, 0.0) == pytest.approx(values @ probs, abs=1e-12)


@given(distributions(), ALPHAS)
def test_cvar_below_mean_and_var(dist, alpha):
    values, probs = dist
    c = cvar(values, probs, alpha)
    # VaR's boundary search allows 1e-12 of probability mass (broil.risk._CUM_TOL), which
    # moves CVaR past VaR by up to that mass times the spread of the values
    slack = 1e-12 * (1.0 + np.ptp(values) / (1.0 - alpha))
    assert c <= values @ probs + 1e-12
    assert c <= var(values, probs, alpha) + slack
    assert c >= values.min() - 1e-12


@given(distributions())
def test_cvar_non_increasing_in_alpha(dist):
    values, probs = dist
    cs = [cvar(values, probs, a) for a in np.linspace(0, 0.99, 25)]
    assert np.all(np.diff(cs) <= 1e-12)


@given(distributions(), ALPHAS, st.floats(-50, 50), st.floats(0.01, 20))
def test_translation_and_positive_homogeneity(dist, alpha, shift, scale):
    values, probs = dist
    base = cvar(values, probs, alpha)
    assert cvar(values + shift, probs, alpha) == pytest.approx(base + shift, abs=1e-9)
    assert cvar(scale * values, probs, alpha) == pytest.approx(scale * base, abs=1e-9)


@given(distributions(), ALPHAS, st.floats(0, 1))
def test_weights_sum_to_one_and_reproduce_objective(dist, alpha, lam):
    values, probs = dist
    q = tail_weights(values, probs, alpha)
    assert np.all(q >= 0) and q.sum() == pytest.approx(1.0)
    assert np.all(q <= probs / (1 - alpha) + 1e-12)
    c = broil_weights(values, probs, alpha, lam)
    assert np.all(c >= 0) and c.sum() == pytest.approx(1.0)
    assert c @ values == pytest.approx(broil_objective(values, probs, alpha, lam), abs=1e-9)
    assert broil_objective(values, probs, alpha, lam) == pytest.approx(
        lam * values @ probs + (1 - lam) * cvar(values, probs, alpha), abs=1e-9)


@settings(max_examples=50)
@given(distributions(), ALPHAS, st.floats(0, 1), st.data())
def test_weights_are_a_supergradient(dist, alpha, lam, data):
    """Concavity: f(v') <= f(v) + c . (v' - v) for every other v'."""
    values, probs = dist
    c = broil_weights(values, probs, alpha, lam)
    other = data.draw(arrays(float, values.shape, elements=st.floats(-10, 10)))
    f = broil_objective(values, probs, alpha, lam)
    assert broil_objective(other, probs, alpha, lam) <= f + c @ (other - values) + 1e-9


def test_batched_values_match_rows():
    rng = np.random.default_rng(1)
    values, probs = rng.normal(size=(6, 9)), rng.dirichlet(np.ones(9))
    batched = cvar(values, probs, 0.8)
    np.testing.assert_allclose(batched, [cvar(v, probs, 0.8) for v in values])
    np.testing.assert_allclose(var(values, probs, 0.8), [var(v, probs, 0.8) for v in values])
    np.testing.assert_allclose(broil_weights(values, probs, 0.8, 0.3),
                               [broil_weights(v, probs, 0.8, 0.3) for v in values])


def test_ties_do_not_change_the_result():
    # the order in which tied atoms are split cannot matter
    a = cvar([1.0, 1.0, 1.0, 5.0], [0.1, 0.2, 0.3, 0.4], 0.5)
    b = cvar([5.0, 1.0, 1.0, 1.0], [0.4, 0.3, 0.2, 0.1], 0.5)
    assert a == pytest.approx(1.0) and b == pytest.approx(1.0)


# ----------------------------------------------------------------- bad input
@pytest.mark.parametrize("kwargs, match", [
    (dict(alpha=1.0), "alpha"),
    (dict(alpha=-0.1), "alpha"),
    (dict(probs=[0.5, 0.6]), "sum to 1"),
    (dict(probs=[1.5, -0.5]), "non-negative"),
    (dict(probs=[1.0]), "length"),
    (dict(values=[np.nan, 1.0]), "finite"),
    (dict(values=[]), "empty"),
    (dict(alpha=float("nan")), "alpha"),
])
def test_bad_input(kwargs, match):
    args = dict(values=[1.0, 2.0], probs=[0.5, 0.5], alpha=0.5) | kwargs
    with pytest.raises(ValueError, match=match):
        cvar(args["values"], args["probs"], args["alpha"])


@pytest.mark.parametrize("lam", [-0.1, 1.5, float("inf")])
def test_bad_lam(lam):
    with pytest.raises(ValueError, match="lam"):
        broil_objective([1.0, 2.0], None, 0.5, lam)
    with pytest.raises(ValueError, match="lam"):
        broil_weights([1.0, 2.0], None, 0.5, lam)


@given(distributions(), st.sampled_from([0.0, 0.5, 0.9, 0.95]))
def test_projection_onto_the_risk_envelope(dist, alpha):
    from broil.risk import project_to_envelope

    values, probs = dist
    rng = np.random.default_rng(0)
    q = project_to_envelope(rng.normal(size=values.size), probs, alpha)
    assert q.sum() == pytest.approx(1.0) and np.all(q >= 0)
    assert np.all(q <= probs / (1 - alpha) + 1e-12)
    # a far step against the values lands on the minimiser: q . values = CVaR
    far = project_to_envelope(-1e6 * (values - values.mean()), probs, alpha)
    assert far @ values == pytest.approx(cvar(values, probs, alpha), abs=1e-6)


def test_broil_mixture_by_hand():
    assert broil_mixture(4.0, 8.0, 0.25) == 0.25 * 4.0 + 0.75 * 8.0 == 7.0
    np.testing.assert_allclose(broil_mixture(np.array([0.5, 0.5]), np.array([1.0, 0.0]), 0.5),
                               [0.75, 0.25])


def test_summary_by_hand_and_against_the_single_measures():
    # atoms -1, 0, 3 with p 0.2, 0.3, 0.5; alpha 0.6: the worst 0.4 = all of -1, half of 0
    values, probs = np.array([3.0, -1.0, 0.0]), np.array([0.5, 0.2, 0.3])
    out = summary(values, probs, alpha=0.6, lam=0.5)
    assert out["expected_return"] == pytest.approx(1.3)
    assert out["cvar"] == pytest.approx((0.2 * -1.0 + 0.2 * 0.0) / 0.4)
    assert out["var"] == 0.0
    assert out["objective"] == pytest.approx(0.5 * 1.3 + 0.5 * -0.5)
    rng = np.random.default_rng(0)
    batch, p = rng.normal(size=(4, 9)), rng.dirichlet(np.ones(9))
    out = summary(batch, p, 0.9, 0.3)
    np.testing.assert_allclose(out["cvar"], cvar(batch, p, 0.9))
    np.testing.assert_allclose(out["var"], var(batch, p, 0.9))
    np.testing.assert_allclose(out["objective"], broil_objective(batch, p, 0.9, 0.3))


def test_same_objective_alpha_by_hand():
    """Below the worst-case alpha an alpha is its own; from it on, the worst-case alpha;
    where they differ the CVaRs agree on any values."""
    probs = [0.5, 0.3, 0.2]  # worst-case alpha 0.8
    assert same_objective_alpha(0.5, probs) == 0.5
    assert same_objective_alpha(0.95, probs) == pytest.approx(0.8)
    for values in ([3.0, 1.0, 2.0], [-4.0, 7.0, 0.5]):
        assert cvar(values, probs, 0.95) == pytest.approx(cvar(values, probs, 0.8))
    with pytest.raises(ValueError, match="alpha"):
        same_objective_alpha(1.0, probs)
