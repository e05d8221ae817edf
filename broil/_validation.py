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
    alpha = as_scalar(alpha, "alpha")
    if not 0.0 <= alpha < 1.0:
        raise ValueError(f"alpha (the CVaR tail level) must be in [0, 1), got {alpha}")
    return alpha


def check_lam(lam) -> float:
    lam = as_scalar(lam, "lam")
    if not 0.0 <= lam <= 1.0:
        raise ValueError(
            f"lam must be in [0, 1] (1 = risk-neutral, 0 = pure CVaR), got {lam}"
        )
    return lam


def check_gamma(gamma) -> float:
    gamma = as_scalar(gamma, "gamma")
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma (the discount) must be in [0, 1), got {gamma}")
    return gamma


def as_scalar(value, name: str) -> float:
    if isinstance(value, str | bytes):  # float("0.5") would pass: a string is not a number
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number, got {plain(value)!r}") from exc
    if not np.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def plain(value):
    """``value`` with numpy scalars and arrays (also inside tuples and lists) turned into
    Python numbers and lists, so that a message shows ``0``, not ``np.int64(0)``."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple | list):
        return type(value)(plain(v) for v in value)
    return value


def check_positive(value, name: str) -> float:
    """A finite number > 0 (a learning rate, a step size, a clip range)."""
    out = as_scalar(value, name)
    if not out > 0:
        raise ValueError(f"{name} must be positive, got {out}")
    return out


def check_int(value, name: str, minimum: int | None = None) -> int:
    """An integer (``3`` or ``3.0``; not ``2.5``, ``True`` or ``"3"``), at least ``minimum``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.number):
        raise ValueError(f"{name} must be an integer, got {plain(value)!r}")
    if isinstance(value, float | np.floating) and not (np.isfinite(value)
                                                         and float(value).is_integer()):
        raise ValueError(f"{name} must be an integer, got {plain(value)}")
    out = int(value)
    if minimum is not None and out < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {out}")
    return out


def check_bool(value, name: str) -> bool:
    """``True`` or ``False`` (a numpy bool too; not ``0``, ``1`` or ``"no"``)."""
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be True or False, got {plain(value)!r}")
    return bool(value)


def check_env_id(env_id, name: str = "env") -> str:
    """A gymnasium environment id that ``gymnasium.make`` knows (``module:Id`` imports
    ``module`` first; an id without ``-vN`` stands for its latest version)."""
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"{name} must be a gymnasium environment id, got {plain(env_id)!r}")
    import importlib

    import gymnasium as gym

    spec_id = env_id
    if ":" in env_id:
        module, spec_id = env_id.split(":", 1)
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise ValueError(f"{name} {env_id!r}: cannot import module {module!r} ({exc})") from exc
    try:
        gym.spec(spec_id)
    except gym.error.Error as exc:
        try:  # gymnasium.make takes an id without -vN to mean the latest version
            namespace, env_name, version = gym.envs.registration.parse_env_id(spec_id)
        except gym.error.Error:
            version = -1
        if version is not None or not any(
                (spec.namespace, spec.name) == (namespace, env_name)
                for spec in gym.registry.values()):
            raise ValueError(f"{name} must be a registered gymnasium environment id, got "
                             f"{env_id!r} ({exc})") from exc
    return env_id
