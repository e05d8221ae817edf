"""Risk measures of a weighted discrete distribution of returns.

A distribution is given by ``values`` (shape ``(..., m)``: any leading batch axes, the
last axis the m atoms) and ``probs`` (shape ``(m,)``, non-negative, summing to 1, shared
by the batch). Higher values are better.

With tail mass ``t = 1 - alpha`` and the atoms sorted ascending, the CVaR tail weights are

    q_i = p_i / t                       for atoms entirely inside the worst t of the mass,
    q_i = (t - P(X < x_i)) / t          for the boundary atom (the remainder),
    q_i = 0                             above it,

so ``sum(q) == 1``, ``CVaR = sum(q * values)`` and ``VaR`` is the value of the boundary
atom: the smallest x with ``P(X <= x) >= t``. This equals the Rockafellar-Uryasev form
``max_sigma sigma - 1/t * sum_i p_i max(0, sigma - x_i)``, whose maximiser is VaR.

The BROIL objective ``lam * E[X] + (1 - lam) * CVaR_alpha[X]`` is linear in the values for
a fixed ordering, with (super)gradient ``c = lam * p + (1 - lam) * q`` (``broil_weights``).
Every function sorts once: O(m log m).
"""

from __future__ import annotations

import numpy as np

from broil._validation import as_finite_array, check_alpha, check_lam, check_probabilities

__all__ = ["var", "cvar", "broil_objective", "broil_weights", "broil_mixture", "summary",
           "tail_weights", "project_to_envelope"]

# cumulative sums are compared against the tail mass with this slack, so that a boundary
# that is exact in decimal (p = 0.05, alpha = 0.95) is not missed by float rounding
_CUM_TOL = 1e-12


def _prepare(values, probs, alpha):
    values = as_finite_array(values, "values")
    if values.ndim == 0:
        raise ValueError("values must have at least one dimension (the m atoms)")
    m = values.shape[-1]
    if m == 0:
        raise ValueError("values must not be empty")
    if probs is None:
        probs = np.full(m, 1.0 / m)
    else:
        probs = check_probabilities(probs, "probs", size=m)
    return values, probs, check_alpha(alpha)


def _sorted_tail(values, probs, alpha):
    """Sort the atoms and return (order, sorted values, sorted tail weights, VaR)."""
    order = np.argsort(values, axis=-1, kind="stable")
    sorted_values = np.take_along_axis(values, order, axis=-1)
    sorted_probs = probs[order]
    tail = 1.0 - alpha
    cum = np.cumsum(sorted_probs, axis=-1)
    mass_below = cum - sorted_probs
    weights = np.clip(tail - mass_below, 0.0, sorted_probs)
    weights /= weights.sum(axis=-1, keepdims=True)
    boundary = np.argmax(cum >= tail - _CUM_TOL, axis=-1)
    value_at_risk = np.take_along_axis(sorted_values, boundary[..., None], axis=-1)[..., 0]
    return order, sorted_values, weights, value_at_risk


def _scalar(x):
    return float(x) if np.ndim(x) == 0 else x


def var(values, probs=None, alpha=0.95):
    """Value at risk: the (1 - alpha) lower quantile, shape ``values.shape[:-1]``.

    ``values`` (..., m) are the returns of m atoms (any leading batch axes), ``probs`` (m,)
    their probabilities (uniform when None). A float for 1-D ``values``.
    ``ValueError`` when ``values`` is empty or not finite, ``probs`` is not a probability
    vector of length m, or ``alpha`` is not in [0, 1).
    """
    values, probs, alpha = _prepare(values, probs, alpha)
    return _scalar(_sorted_tail(values, probs, alpha)[3])


def cvar(values, probs=None, alpha=0.95):
    """Conditional value at risk: mean of the worst (1 - alpha) of the probability mass.

    ``values`` (..., m), ``probs`` (m,) (uniform when None); returns shape
    ``values.shape[:-1]`` (a float for 1-D ``values``). ``alpha = 0`` gives the mean.
    ``ValueError`` as ``var``.
    """
    values, probs, alpha = _prepare(values, probs, alpha)
    _, sorted_values, weights, _ = _sorted_tail(values, probs, alpha)
    return _scalar(np.sum(weights * sorted_values, axis=-1))


def tail_weights(values, probs=None, alpha=0.95):
    """The CVaR weights q (shape of ``values``, (..., m)): ``cvar == sum(q * values,
    axis=-1)``; ``probs`` (m,). ``ValueError`` as ``var``."""
    values, probs, alpha = _prepare(values, probs, alpha)
    order, _, weights, _ = _sorted_tail(values, probs, alpha)
    q = np.empty_like(weights)
    np.put_along_axis(q, order, weights, axis=-1)
    return q


def broil_mixture(mean_part, cvar_part, lam):
    """``lam * mean_part + (1 - lam) * cvar_part``: the one place BROIL's lam mixes the
    risk-neutral and the CVaR term (numbers, or weight vectors such as p and q, shape (m,)).
    lam = 1 is risk-neutral, lam = 0 pure CVaR; lam is not validated here (callers do)."""
    return lam * mean_part + (1.0 - lam) * cvar_part


def broil_weights(values, probs=None, alpha=0.95, lam=0.5):
    """Weights c with ``broil_objective == sum(c * values)``; a supergradient in values.

    ``c = lam * p + (1 - lam) * q`` with q the exact CVaR tail weights (the boundary atom
    gets only its share of the tail, unlike Eq. 9 of the paper). ``values`` (..., m),
    ``probs`` (m,); c has the shape of ``values``. ``ValueError`` as ``var``, or when
    ``lam`` is not in [0, 1].
    """
    lam = check_lam(lam)
    values, probs, alpha = _prepare(values, probs, alpha)
    order, _, weights, _ = _sorted_tail(values, probs, alpha)
    q = np.empty_like(weights)
    np.put_along_axis(q, order, weights, axis=-1)
    return broil_mixture(probs, q, lam)


def broil_objective(values, probs=None, alpha=0.95, lam=0.5):
    """``lam * E[values] + (1 - lam) * CVaR_alpha[values]``; lam = 1 is risk-neutral.

    ``values`` (..., m), ``probs`` (m,); returns shape ``values.shape[:-1]`` (a float for
    1-D ``values``). ``ValueError`` as ``broil_weights``.
    """
    lam = check_lam(lam)
    values, probs, alpha = _prepare(values, probs, alpha)
    _, sorted_values, weights, _ = _sorted_tail(values, probs, alpha)
    mean = values @ probs
    return _scalar(broil_mixture(mean, np.sum(weights * sorted_values, axis=-1), lam))


def summary(values, probs=None, alpha=0.95, lam=0.5) -> dict:
    """``{"expected_return", "cvar", "var", "objective"}`` of the returns ``values``
    (shape ``(m,)``, or ``(..., m)`` for arrays of summaries), from one sort: what every
    report of a policy's risk (exact, per training batch, per evaluation) shows.
    ``probs`` (m,); ``ValueError`` as ``broil_weights``."""
    lam = check_lam(lam)
    values, probs, alpha = _prepare(values, probs, alpha)
    _, sorted_values, weights, value_at_risk = _sorted_tail(values, probs, alpha)
    mean = values @ probs
    tail_mean = np.sum(weights * sorted_values, axis=-1)
    return {"expected_return": _scalar(mean), "cvar": _scalar(tail_mean),
            "var": _scalar(value_at_risk), "objective": _scalar(broil_mixture(mean, tail_mean,
                                                                             lam))}


def project_to_envelope(y, probs, alpha):
    """Euclidean projection of y onto the CVaR risk envelope
    ``{q : 0 <= q_i <= p_i / (1 - alpha), sum(q) = 1}``.

    CVaR is the minimum of ``q . values`` over this set (the tail weights attain it); a
    saddle-point method moves q by a gradient step and projects it back here. ``y`` and
    ``probs`` have shape (m,), and so does the result. ``ValueError`` when ``y`` is not a
    finite 1-D array, ``probs`` not a probability vector of its length, or ``alpha`` not
    in [0, 1).
    """
    y = as_finite_array(y, "y", ndim=1)
    probs = check_probabilities(probs, "probs", size=y.size)
    cap = probs / (1.0 - check_alpha(alpha))
    lo, hi = y.min() - 1.0, y.max()  # sum(clip(y - tau, 0, cap)) is 1 in between
    for _ in range(200):  # bisection on the shift tau
        tau = 0.5 * (lo + hi)
        if np.clip(y - tau, 0.0, cap).sum() > 1.0:
            lo = tau
        else:
            hi = tau
    return np.clip(y - 0.5 * (lo + hi), 0.0, cap)
