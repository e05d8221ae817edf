"""Exact evaluation of a policy under a reward posterior: the summary every method reports."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from broil import risk
from broil._validation import check_alpha, check_lam
from broil.mdp import TabularMDP
from broil.posterior import RewardPosterior


@dataclass(frozen=True)
class PolicyEvaluation:
    """A policy with its exactly computed returns and risk summary.

    ``policy`` and ``occupancy`` have shape (S, A), ``feature_expectations`` (k,),
    ``returns`` (m,): ``returns[i]`` is the discounted return under hypothesis i (not
    rescaled by 1-gamma); ``objective = lam * expected_return + (1 - lam) * cvar``.
    """

    policy: np.ndarray  # (S, A)
    occupancy: np.ndarray  # (S, A)
    feature_expectations: np.ndarray  # (k,)
    returns: np.ndarray  # (m,)
    expected_return: float
    cvar: float
    var: float
    objective: float
    alpha: float
    lam: float

    def summary(self) -> dict:
        """The scalar fields, for tables and JSON."""
        return {
            "alpha": self.alpha, "lam": self.lam, "expected_return": self.expected_return,
            "cvar": self.cvar, "var": self.var, "objective": self.objective,
        }


def evaluate_policy(mdp: TabularMDP, posterior: RewardPosterior, policy, alpha, lam):
    """Evaluate ``policy`` exactly (occupancy by a sparse solve, risk by ``broil.risk``).

    ``policy`` is (S, A) action probabilities or (S,) integer actions; returns a
    ``PolicyEvaluation``. ``ValueError`` when ``alpha`` is not in [0, 1), ``lam`` not in
    [0, 1], ``posterior`` does not fit the MDP's features or ``policy`` is not a policy of
    it (``TabularMDP.check_policy``).
    """
    alpha, lam = check_alpha(alpha), check_lam(lam)
    mdp.check_posterior(posterior)
    pi = mdp.check_policy(policy)
    u = mdp.occupancy(pi)
    mu = mdp.feature_expectations(occupancy=u)
    psi = posterior.returns(mu)
    return PolicyEvaluation(policy=pi, occupancy=u, feature_expectations=mu, returns=psi,
                            **risk.summary(psi, posterior.probs, alpha, lam),
                            alpha=alpha, lam=lam)
