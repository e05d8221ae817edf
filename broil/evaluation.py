"""Exact evaluation of a policy under a reward posterior: the summary every method reports."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from broil import risk as risk_measures
from broil._validation import check_alpha, check_lam
from broil.mdp import TabularMDP
from broil.posterior import RewardPosterior


@dataclass(frozen=True)
class PolicyEvaluation:
    """A policy with its exactly computed returns and risk summary.

    ``policy`` and ``occupancy`` have shape (S, A), ``feature_expectations`` (k,),
    ``returns`` (m,): ``returns[i]`` is the discounted return under hypothesis i (not
    rescaled by 1-gamma); ``objective = lam * expected_return + (1 - lam) * cvar``, or with
    ``risk == "erm"`` ``lam * expected_return + (1 - lam) * erm`` (the entropic risk at
    ``beta``; the CVaR and VaR at alpha are still reported).
    """

    policy: np.ndarray
    """(S, A): the probability of each action in each state."""
    occupancy: np.ndarray
    """(S, A): the discounted state-action occupancy from the initial distribution."""
    feature_expectations: np.ndarray
    """(k,): the discounted feature counts, ``occupancy`` summed against the features."""
    returns: np.ndarray
    """(m,): the discounted return under each hypothesis (not rescaled by 1 - gamma)."""
    expected_return: float
    """The posterior mean of ``returns``."""
    cvar: float
    """CVaR at ``alpha`` of ``returns`` (the mean of the worst 1 - alpha tail)."""
    var: float
    """VaR at ``alpha`` of ``returns`` (the tail's threshold)."""
    objective: float
    """The BROIL objective ``lam * expected_return + (1 - lam) * risk``."""
    alpha: float
    """The CVaR tail level, in [0, 1)."""
    lam: float
    """The weight on the expected return, in [0, 1] (1 risk-neutral, 0 pure risk)."""
    risk: str = "cvar"
    """The risk measure in ``objective``: ``"cvar"`` or ``"erm"`` (entropic risk)."""
    beta: float | None = None
    """The entropic risk's risk aversion (``risk="erm"`` only)."""
    erm: float | None = None
    """The entropic risk of ``returns`` at ``beta`` (``risk="erm"`` only)."""

    def summary(self) -> dict:
        """The scalar fields, for tables and JSON (the entropic risk's with ``risk="erm"``)."""
        out = {
            "alpha": self.alpha, "lam": self.lam, "expected_return": self.expected_return,
            "cvar": self.cvar, "var": self.var, "objective": self.objective,
        }
        if self.risk == "erm":
            out |= {"risk": self.risk, "beta": self.beta, "erm": self.erm}
        return out


def evaluate_policy(mdp: TabularMDP, posterior: RewardPosterior, policy, alpha, lam,
                    risk: str = "cvar", beta: float | None = None):
    """Evaluate ``policy`` exactly (occupancy by a sparse solve, risk by ``broil.risk``).

    Parameters
    ----------
    mdp : TabularMDP
        S states, A actions, k features.
    posterior : RewardPosterior
        m hypotheses over the k weights.
    policy : array_like
        (S, A) action probabilities or (S,) integer actions.
    alpha : float
        The CVaR tail level, in [0, 1).
    lam : float
        The weight of the mean, in [0, 1].
    risk : str
        ``"cvar"`` (the objective mixes the CVaR at alpha) or ``"erm"`` (the entropic risk
        at ``beta``), ``broil.risk.RISKS``.
    beta : float or None
        The entropic risk's aversion, > 0 (``risk="erm"`` only).

    Returns
    -------
    PolicyEvaluation
        ``occupancy`` (S, A), ``feature_expectations`` (k,), ``returns`` (m,) and the
        ``expected_return``, ``cvar``, ``var`` and ``objective`` at (alpha, lam).

    Raises
    ------
    ValueError
        When ``alpha`` is not in [0, 1), ``lam`` not in [0, 1], ``posterior`` does not fit
        the MDP's features or ``policy`` is not a policy of it (``TabularMDP.check_policy``),
        ``risk`` is not one of ``broil.risk.RISKS`` or beta not > 0 (``risk="erm"``).
    """
    alpha, lam = check_alpha(alpha), check_lam(lam)
    if risk == "erm" and beta is None:
        raise ValueError("beta (the entropic risk's aversion) is needed with risk='erm'")
    mdp.check_posterior(posterior)
    pi = mdp.check_policy(policy)
    u = mdp.occupancy(pi)
    mu = mdp.feature_expectations(occupancy=u)
    psi = posterior.returns(mu)
    return PolicyEvaluation(policy=pi, occupancy=u, feature_expectations=mu, returns=psi,
                            **risk_measures.summary(psi, posterior.probs, alpha, lam,
                                                    risk=risk,
                                                    beta=1.0 if beta is None else beta),
                            alpha=alpha, lam=lam, risk=risk,
                            beta=None if risk == "cvar" else float(beta))


#: the normal quantile of a two-sided 95% interval
Z_95 = 1.959963984540054


def seed_interval(values) -> dict:
    """What a figure reports of a quantity over training seeds, ``values`` (n,): ``mean``, the
    sample standard deviation ``sd`` (n - 1 in the denominator) and ``ci95``, the half
    width of the 95% Student-t interval of the mean; ``sd`` and ``ci95`` are None for
    one seed (no spread is measured). ``ValueError`` for no values or a non-finite one."""
    from scipy import stats

    values = np.asarray(values, float).ravel()
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise ValueError(f"values must be one or more finite numbers, got {values.tolist()}")
    if values.size == 1:
        return {"mean": float(values[0]), "sd": None, "ci95": None}
    sd = float(values.std(ddof=1))
    return {"mean": float(values.mean()), "sd": sd,
            "ci95": float(stats.t.ppf(0.975, values.size - 1) * sd / np.sqrt(values.size))}


def monte_carlo_summary(feature_sums, posterior: RewardPosterior, alpha, lam) -> dict:
    """The BROIL report of a policy from its episodes' feature sums (E, k), with 95%
    intervals.

    The estimate is ``risk.summary`` of the posterior returns ``W mu`` of the mean feature
    sums mu. The objective is piecewise linear in mu, so its interval comes from the
    delta method: with ``c = risk.broil_weights(W mu)`` (a supergradient), the episodes'
    ``c . W mu_e`` have the variance the objective's estimate inherits. Returns
    ``objective``, ``expected_return``, ``cvar`` (floats), their ``*_half_width`` (the
    interval's half width), ``returns`` (m,) and ``episodes``. ``ValueError`` when
    ``feature_sums`` is not a finite (E, k) array with E >= 2 or does not fit
    ``posterior``.
    """
    alpha, lam = check_alpha(alpha), check_lam(lam)
    sums = np.asarray(feature_sums, float)
    if sums.ndim != 2 or sums.shape[0] < 2 or not np.all(np.isfinite(sums)):
        raise ValueError(f"feature_sums must be a finite (E, k) array with E >= 2, got "
                         f"shape {sums.shape}")
    if sums.shape[1] != posterior.k:
        raise ValueError(f"feature_sums has k={sums.shape[1]} features, the posterior "
                         f"k={posterior.k}")
    per_episode = sums @ posterior.weights.T  # (E, m)
    psi = per_episode.mean(axis=0)
    out = dict(risk_measures.summary(psi, posterior.probs, alpha, lam))
    directions = {"objective": risk_measures.broil_weights(psi, posterior.probs, alpha, lam),
                  "expected_return": posterior.probs,
                  "cvar": risk_measures.broil_weights(psi, posterior.probs, alpha, 0.0)}
    for name, c in directions.items():
        sd = float(np.std(per_episode @ c, ddof=1))
        out[f"{name}_half_width"] = Z_95 * sd / np.sqrt(sums.shape[0])
    return out | {"returns": psi, "episodes": int(sums.shape[0])}


def best_of_sweep(expected_returns, risks, lams) -> np.ndarray:
    """For each lam of ``lams`` (n_lam,), the index of the policy, of ``n`` with
    ``expected_returns`` and ``risks`` (n,) (say the runs of one lam sweep, each with its
    posterior mean and risk term, CVaR or entropic risk, measured once), whose BROIL
    objective ``lam * E + (1 - lam) * risk`` at that lam is the largest: neither term
    depends on lam, so every policy of a sweep has an objective at every lam of it, and a
    run that stopped at a worse local optimum than another lam's run is replaced by that
    one. Ties go to the lower index. Returns (n_lam,) int. ``ValueError`` for no policies,
    lengths that differ, a value that is not finite or a lam outside [0, 1]."""
    expected = np.asarray(expected_returns, float).ravel()
    risk = np.asarray(risks, float).ravel()
    if expected.size == 0 or expected.shape != risk.shape:
        raise ValueError(f"expected_returns and risks must be one value per policy, got "
                         f"{expected.size} and {risk.size}")
    if not (np.all(np.isfinite(expected)) and np.all(np.isfinite(risk))):
        raise ValueError("expected_returns and risks must be finite")
    lams = np.array([check_lam(x) for x in np.ravel(lams)], float)
    objectives = risk_measures.broil_mixture(expected[None, :], risk[None, :], lams[:, None])
    return np.argmax(objectives, axis=1)
