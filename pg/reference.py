"""The paper's per-sample BROIL advantage (Eq. 9 and 13), kept as a reference for tests.

It computes one GAE per posterior sample, with rewards ``r_i = phi . w_i`` and values
``V_i = psi(s) . w_i``, and weights them: cost grows with m. ``pg.core.broil_advantage``
computes the same quantity with one k-channel GAE. With ``exact=False`` the weights are
the paper's ``p_i (lam + 1{sigma >= psi_i} (1 - lam) / (1 - alpha))`` (Eq. 9), which
over-weights the boundary atom; with ``exact=True`` they are ``broil.risk.broil_weights``.
"""

from __future__ import annotations

import numpy as np

from broil.posterior import RewardPosterior
from broil.risk import broil_weights, var
from pg.core import feature_gae


def paper_weights(psi, probs, alpha: float, lam: float) -> np.ndarray:
    """Eq. 9's weights: every atom at or below VaR gets the full tail weight.

    ``psi`` and ``probs`` have shape (m,), and so do the weights; they sum to more than 1
    where the tail boundary splits an atom (``broil.risk.broil_weights`` does not)."""
    sigma = var(psi, probs, alpha)
    return probs * (lam + (sigma >= psi) * (1 - lam) / (1 - alpha))


def per_sample_broil_advantage(features, successor, next_successor, terminated, done,
                               posterior: RewardPosterior, psi, alpha, lam, gamma,
                               gae_lambda, exact: bool = True) -> np.ndarray:
    """sum_i c_i A_GAE,i (Eq. 13), with one scalar GAE per posterior sample; (T, E).
    ``features``, ``successor``, ``next_successor`` (T, E, k), ``terminated`` and ``done``
    (T, E) as ``pg.core.feature_gae`` takes them; ``psi`` (m,) the returns the weights c
    come from (exact, or Eq. 9's with ``exact=False``)."""
    c = (broil_weights(psi, posterior.probs, alpha, lam) if exact
         else paper_weights(psi, posterior.probs, alpha, lam))
    total = np.zeros(features.shape[:2])
    for w_i, c_i in zip(posterior.weights, c, strict=True):
        adv_i, _ = feature_gae((features @ w_i)[..., None], (successor @ w_i)[..., None],
                               (next_successor @ w_i)[..., None], terminated, done, gamma,
                               gae_lambda)
        total += c_i * adv_i[..., 0]
    return total
