"""Input checks shared by every public entry point.

Each helper raises ``ValueError`` that names the argument and says what is wrong, so a
bad input is reported where it enters rather than deep inside a solver.
"""

from __future__ import annotations

import numpy as np

PROB_TOL = 1e-6


def as_finite_array(value, name: str, ndim: int | tuple[int, ...] | None = None) -> np.ndarray:
    """Return ``value`` as a float array, checking its number of dimensions and finiteness."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
    if ndim is not None:
        allowed = (ndim,) if isinstance(ndim, int) else ndim
        if arr.ndim not in allowed:
            want = " or ".join(str(d) for d in allowed)
            raise ValueError(f"{name} must have {want} dimensions, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must contain only finite numbers (found NaN or inf)")
    return arr


def check_probabilities(probs, name: str, size: int | None = None) -> np.ndarray:
    """Validate a probability vector (non-negative, sums to 1) and return it renormalised."""
    p = as_finite_array(probs, name, ndim=1)
    if size is not None and p.shape[0] != size:
        raise ValueError(f"{name} must have length {size}, got {p.shape[0]}")
    if p.size == 0:
        raise ValueError(f"{name} must not be empty")
    if np.any(p < 0):
        raise ValueError(f"{name} must be non-negative (min is {p.min():.3g})")
    total = p.sum()
    if abs(total - 1.0) > PROB_TOL:
        raise ValueError(f"{name} must sum to 1, sums to {total:.8g}")
    return p / total


def check_alpha(alpha) -> float:
    alpha = _as_scalar(alpha, "alpha")
    if not 0.0 <= alpha < 1.0:
        raise ValueError(f"alpha (the CVaR tail level) must be in [0, 1), got {alpha}")
    return alpha


def check_lam(lam) -> float:
    lam = _as_scalar(lam, "lam")
    if not 0.0 <= lam <= 1.0:
        raise ValueError(
            f"lam must be in [0, 1] (1 = risk-neutral, 0 = pure CVaR), got {lam}"
        )
    return lam


def check_gamma(gamma) -> float:
    gamma = _as_scalar(gamma, "gamma")
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma (the discount) must be in [0, 1), got {gamma}")
    return gamma


def _as_scalar(value, name: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number, got {value!r}") from exc
    if not np.isfinite(out):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return out
