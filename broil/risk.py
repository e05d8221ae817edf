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

The entropic risk measure (``risk="erm"``) with aversion ``beta > 0`` is

    ERM_beta[X] = -(1 / beta) log sum_i p_i exp(-beta x_i),

the mean as beta -> 0 and the minimum over the support as beta -> infinity; it is smooth
and concave in the values, with gradient the tilted probabilities
``w_i = p_i exp(-beta x_i) / sum_j p_j exp(-beta x_j)`` (``erm_weights``). Both are
computed about the support's minimum (log-sum-exp), so returns of any scale and large beta
stay finite. ``broil_weights``, ``broil_objective`` and ``summary`` take ``risk`` (one of
``RISKS``) and ``beta``: BROIL's mixture ``lam * E + (1 - lam) * risk`` is the same for both.
"""

from __future__ import annotations

import numpy as np

from broil._validation import (
    as_finite_array,
    check_alpha,
    check_lam,
    check_positive,
    check_probabilities,
)

__all__ = ["var", "cvar", "erm", "erm_weights", "broil_objective", "broil_weights",
           "broil_mixture", "summary", "tail_weights", "worst_case_alpha",
           "same_objective_alpha",
           "project_to_envelope", "RISKS"]

#: the risk measures BROIL mixes with the mean: CVaR at a tail level alpha, entropic risk
#: at an aversion beta
RISKS = ("cvar", "erm")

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
    """Value at risk: the (1 - alpha) lower quantile of the returns.

    Parameters
    ----------
    values : array_like
        (..., m): the returns of m atoms (any leading batch axes).
    probs : array_like or None
        (m,): the atoms' probabilities; uniform when None.
    alpha : float
        The tail level, in [0, 1).

    Returns
    -------
    float or numpy.ndarray
        Shape ``values.shape[:-1]``; a float for 1-D ``values``.

    Raises
    ------
    ValueError
        When ``values`` is empty or not finite, ``probs`` is not a probability vector of
        length m, or ``alpha`` is not in [0, 1).
    """
    values, probs, alpha = _prepare(values, probs, alpha)
    return _scalar(_sorted_tail(values, probs, alpha)[3])


def cvar(values, probs=None, alpha=0.95):
    """Conditional value at risk: the mean of the worst (1 - alpha) of the probability mass.

    ``alpha = 0`` gives the mean; the boundary atom counts with its share of the tail.

    Parameters
    ----------
    values : array_like
        (..., m): the returns of m atoms (any leading batch axes).
    probs : array_like or None
        (m,): the atoms' probabilities; uniform when None.
    alpha : float
        The tail level, in [0, 1).

    Returns
    -------
    float or numpy.ndarray
        Shape ``values.shape[:-1]``; a float for 1-D ``values``.

    Raises
    ------
    ValueError
        As ``var``.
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


def worst_case_alpha(probs) -> float:
    """The tail level from which on CVaR is the worst atom's value, whatever the values:
    ``1 - min(probs[probs > 0])`` (the worst (1 - alpha) of the mass then lies inside
    the worst atom), so every alpha at or above it is one objective. ``ValueError``
    unless ``probs`` (m,) is a probability vector."""
    probs = check_probabilities(probs, "probs")
    return float(1.0 - probs[probs > 0].min())


def same_objective_alpha(alpha, probs) -> float:
    """The smallest tail level with ``alpha``'s CVaR objective under ``probs`` (m,):
    ``alpha`` itself, or ``worst_case_alpha(probs)`` when it is at least that (runs and
    exact references of such alphas are one). ``ValueError`` for an alpha outside [0, 1)
    or ``probs`` not a probability vector."""
    return min(check_alpha(alpha), worst_case_alpha(probs))


def check_beta(beta) -> float:
    """The entropic risk's aversion: a finite number > 0; ``ValueError`` naming it."""
    return check_positive(beta, "beta (the entropic risk's aversion)")


def check_risk(risk: str) -> str:
    """One of ``RISKS``; ``ValueError`` naming the choices."""
    if risk not in RISKS:
        raise ValueError(f"risk must be one of {RISKS}, got {risk!r}")
    return risk


def _tilted(values, probs, beta):
    """``(low, log_mass, z)``: the support's minimum (...,), ``log sum_i p_i exp(-beta
    (x_i - low))`` (...,) and the unnormalised tilted weights ``p_i exp(-beta (x_i -
    low))`` (..., m), every exponent <= 0 on the support (atoms of probability 0 get 0)."""
    support = probs > 0
    low = np.min(np.where(support, values, np.inf), axis=-1)
    gap = np.where(support, values - low[..., None], 0.0)
    z = np.where(support, probs * np.exp(-beta * gap), 0.0)
    # near the mean (small beta * gap) log1p of the expm1 sum keeps the digits that
    # log(sum z), a number close to 1, would lose
    near = np.sum(np.where(support, probs * np.expm1(-beta * gap), 0.0), axis=-1)  # mass - 1
    log_mass = np.where(near > -0.5, np.log1p(np.maximum(near, -0.5)), np.log(z.sum(axis=-1)))
    return low, log_mass, z


def erm(values, probs=None, beta=1.0):
    """The entropic risk ``-(1 / beta) log sum_i p_i exp(-beta x_i)`` of the returns.

    ``values`` (..., m), ``probs`` (m,) (uniform when None); returns shape
    ``values.shape[:-1]`` (a float for 1-D ``values``). Between the minimum over the
    support and the mean; ``ERM(x + c) = ERM(x) + c``. ``ValueError`` as ``var``, or when
    ``beta`` is not a finite number > 0.
    """
    values, probs, _ = _prepare(values, probs, 0.0)
    return _scalar(_erm_value(values, probs, check_beta(beta)))


def erm_weights(values, probs=None, beta=1.0):
    """The gradient of ``erm`` in the values (shape of ``values``, (..., m)): the tilted
    probabilities ``p_i exp(-beta x_i) / sum_j p_j exp(-beta x_j)``, summing to 1 and
    putting more weight on the worse atoms. ``ValueError`` as ``erm``."""
    values, probs, _ = _prepare(values, probs, 0.0)
    return _risk_weights(values, probs, 0.0, "erm", check_beta(beta))


def _erm_value(values, probs, beta):
    """``erm`` of checked arguments."""
    low, log_mass, _ = _tilted(values, probs, beta)
    return low - log_mass / beta


def _risk_weights(values, probs, alpha, risk, beta):
    """The weights of the risk term (shape of ``values``): CVaR's tail weights q or the
    entropic risk's tilted probabilities."""
    if risk == "erm":
        _, _, z = _tilted(values, probs, beta)
        return z / z.sum(axis=-1, keepdims=True)
    order, _, weights, _ = _sorted_tail(values, probs, alpha)
    q = np.empty_like(weights)
    np.put_along_axis(q, order, weights, axis=-1)
    return q


def _risk_inputs(values, probs, alpha, lam, risk, beta):
    """The checked arguments of the BROIL functions; beta is checked for ERM only."""
    lam = check_lam(lam)
    risk = check_risk(risk)
    values, probs, alpha = _prepare(values, probs, alpha)
    return values, probs, alpha, lam, risk, (check_beta(beta) if risk == "erm" else beta)


def broil_mixture(mean_part, cvar_part, lam):
    """``lam * mean_part + (1 - lam) * cvar_part``: the one place BROIL's lam mixes the
    risk-neutral and the CVaR term (numbers, or weight vectors such as p and q, shape (m,)).
    lam = 1 is risk-neutral, lam = 0 pure CVaR; lam is not validated here (callers do)."""
    return lam * mean_part + (1.0 - lam) * cvar_part


def broil_weights(values, probs=None, alpha=0.95, lam=0.5, risk="cvar", beta=1.0):
    """Weights c of the BROIL objective's (super)gradient in the values.

    ``c = lam * p + (1 - lam) * q`` with q the exact CVaR tail weights (the boundary atom
    gets only its share of the tail, unlike Eq. 9 of the paper), so that
    ``broil_objective == sum(c * values)``; with ``risk="erm"`` q is ``erm_weights`` (the
    gradient of a smooth objective, not a decomposition of its value).

    Parameters
    ----------
    values : array_like
        (..., m): the returns of m atoms (any leading batch axes).
    probs : array_like or None
        (m,): the atoms' probabilities; uniform when None.
    alpha : float
        The CVaR tail level, in [0, 1).
    lam : float
        The weight on the expected return, in [0, 1] (1 risk-neutral).
    risk : str
        ``"cvar"`` or ``"erm"`` (``RISKS``).
    beta : float
        The entropic risk's risk aversion, > 0 (``risk="erm"`` only).

    Returns
    -------
    numpy.ndarray
        c, the shape of ``values``.

    Raises
    ------
    ValueError
        As ``var``, or when ``lam`` is not in [0, 1], ``risk`` is not one of ``RISKS`` or
        ``beta`` is not > 0 (ERM).
    """
    values, probs, alpha, lam, risk, beta = _risk_inputs(values, probs, alpha, lam, risk,
                                                         beta)
    return broil_mixture(probs, _risk_weights(values, probs, alpha, risk, beta), lam)


def broil_objective(values, probs=None, alpha=0.95, lam=0.5, risk="cvar", beta=1.0):
    """``lam * E[values] + (1 - lam) * CVaR_alpha[values]``; lam = 1 is risk-neutral.

    With ``risk="erm"`` the entropic risk ``ERM_beta`` takes the CVaR's place.

    Parameters
    ----------
    values : array_like
        (..., m): the returns of m atoms (any leading batch axes).
    probs : array_like or None
        (m,): the atoms' probabilities; uniform when None.
    alpha : float
        The CVaR tail level, in [0, 1).
    lam : float
        The weight on the expected return, in [0, 1].
    risk : str
        ``"cvar"`` or ``"erm"`` (``RISKS``).
    beta : float
        The entropic risk's risk aversion, > 0 (``risk="erm"`` only).

    Returns
    -------
    float or numpy.ndarray
        Shape ``values.shape[:-1]``; a float for 1-D ``values``.

    Raises
    ------
    ValueError
        As ``broil_weights``.
    """
    values, probs, alpha, lam, risk, beta = _risk_inputs(values, probs, alpha, lam, risk,
                                                         beta)
    mean = values @ probs
    if risk == "erm":
        return _scalar(broil_mixture(mean, _erm_value(values, probs, beta), lam))
    _, sorted_values, weights, _ = _sorted_tail(values, probs, alpha)
    return _scalar(broil_mixture(mean, np.sum(weights * sorted_values, axis=-1), lam))


def summary(values, probs=None, alpha=0.95, lam=0.5, risk="cvar", beta=1.0) -> dict:
    """``{"expected_return", "cvar", "var", "objective"}`` of the returns ``values``
    (shape ``(m,)``, or ``(..., m)`` for arrays of summaries), from one sort: what every
    report of a policy's risk (exact, per training batch, per evaluation) shows. With
    ``risk="erm"`` also ``"erm"``, and the objective is ``lam * E + (1 - lam) * ERM_beta``
    (the CVaR and VaR at alpha are still reported). ``probs`` (m,); ``ValueError`` as
    ``broil_weights``."""
    values, probs, alpha, lam, risk, beta = _risk_inputs(values, probs, alpha, lam, risk,
                                                         beta)
    _, sorted_values, weights, value_at_risk = _sorted_tail(values, probs, alpha)
    mean = values @ probs
    tail_mean = np.sum(weights * sorted_values, axis=-1)
    out = {"expected_return": _scalar(mean), "cvar": _scalar(tail_mean),
           "var": _scalar(value_at_risk), "objective": _scalar(broil_mixture(mean, tail_mean,
                                                                            lam))}
    if risk == "erm":
        entropic = _erm_value(values, probs, beta)
        out |= {"erm": _scalar(entropic), "objective": _scalar(broil_mixture(mean, entropic,
                                                                            lam))}
    return out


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
