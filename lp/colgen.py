"""Exact BROIL by column generation over deterministic policies.

The BROIL objective depends on a policy only through its feature expectations mu (k,):

    f(mu) = lam * p^T W mu + (1 - lam) * CVaR_alpha(W mu)
          = min over q in Q of (lam p + (1 - lam) q)^T W mu,
      Q   = {q : 0 <= q_i <= p_i / (1 - alpha), sum q = 1}        (the CVaR envelope)

is concave and piecewise linear, and mu ranges over a polytope whose vertices are the
feature expectations mu_j of deterministic policies. So the optimum is a mixture of a few
of them. The master LP picks the mixture theta over the columns found so far,

    max_{theta in simplex, sigma, z >= 0}  lam p^T R theta + (1 - lam)(sigma - p^T z / (1 - alpha))
    s.t.                                   z >= sigma - R theta,       R = W [mu_1 ... mu_n]

(m + n + 1 variables: tiny next to the S*A of Eq. 7; solved in its dual form, which has
only n + 1 rows), and its duals give a direction c = lam p + (1 - lam) q with q in Q.
Pricing maximises the linear reward phi . W^T c over all policies, an ordinary MDP solve
(modified policy iteration, warm-started). Because f(mu) <= c^T W mu
for every mu, ``max_pi c^T W mu_pi`` bounds the optimum from above: the loop stops once
that bound and the exact value of the current mixture differ by at most ``tol``
(relative), the certified gap reported with the solution. The returned policy is the
stochastic policy of the mixed occupancy (Eq. 5), evaluated exactly, as for the LP.

With the entropic risk (``risk="erm"``) f is smooth and concave: the master maximises
``lam p^T R theta + (1 - lam) ERM_beta(R theta)`` over the simplex (SLSQP with its exact
gradient; the columns are few), the direction is f's gradient at the mixture,
``c = lam p + (1 - lam) w`` with w the tilted probabilities, and concavity gives the bound
``f(mu) <= f(mu_theta) + c^T W (mu - mu_theta)``, so ``f(mu_theta) + max_pi c^T W mu_pi -
c^T W mu_theta`` bounds the optimum from above.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from broil import RewardPosterior, TabularMDP
from broil._validation import check_alpha, check_lam
from broil.evaluation import evaluate_policy
from broil.risk import (
    RISKS,
    broil_mixture,
    broil_objective,
    broil_weights,
    check_beta,
    project_to_envelope,
)
from lp.solution import BroilSolution, SolverError, check_problem


@dataclass
class Column:
    """A deterministic policy: its actions (S,), state occupancy d (S,), feature
    expectations mu (k,) and returns psi = W mu (m,) under the posterior."""

    actions: np.ndarray
    state_occupancy: np.ndarray
    mu: np.ndarray
    psi: np.ndarray


class BroilColumnGeneration:
    """Column generation for one (mdp, posterior, alpha); ``solve(lam)`` may be called for
    many lams and keeps its columns (a frontier sweep warm-starts from the previous lam's).

    ``risk="erm"`` solves ERM-BROIL at ``beta`` instead (``alpha`` then only sets the
    tail level of the CVaR the solution reports). ``ValueError`` when ``mdp`` is not a
    ``TabularMDP``, ``posterior`` does not fit its k features, ``alpha`` is not in [0, 1),
    ``tol`` not in (0, 1), ``max_iterations`` < 1, ``risk`` not one of ``RISKS`` or beta
    not > 0 (ERM).
    """

    SWEEPS = 20  # evaluation sweeps between greedy steps of the pricing

    def __init__(self, mdp: TabularMDP, posterior: RewardPosterior, alpha: float,
                 tol: float = 1e-6, max_iterations: int = 500, risk: str = "cvar",
                 beta: float = 1.0):
        check_problem(mdp, posterior)
        if risk not in RISKS:
            raise ValueError(f"risk must be one of {RISKS}, got {risk!r}")
        self.risk, self.beta = risk, (check_beta(beta) if risk == "erm" else None)
        if not 0 < tol < 1:
            raise ValueError(f"tol must be in (0, 1), got {tol}")
        if int(max_iterations) < 1:
            raise ValueError(f"max_iterations must be at least 1, got {max_iterations}")
        self.mdp, self.posterior = mdp, posterior
        self.alpha = check_alpha(alpha)
        self.tol, self.max_iterations = float(tol), int(max_iterations)
        self.columns: list[Column] = []
        self._values = None  # the last pricing's value function (a warm start)
        self._highs, self._rows, self._lam = None, 0, None  # the master LP, kept warm

    # ------------------------------------------------------------- pricing: one MDP solve
    def _column(self, actions: np.ndarray) -> Column:
        mdp = self.mdp
        d = mdp.deterministic_state_occupancy(actions)
        if mdp.state_features is not None:
            mu = d @ mdp.state_features
        else:
            mu = d @ mdp.features[np.arange(mdp.n_states), actions]
        return Column(actions.astype(np.min_scalar_type(mdp.n_actions)), d, mu,
                      self.posterior.weights @ mu)

    def _price(self, direction: np.ndarray, accuracy: float):
        """Best policy for the reward ``phi . W^T c``: (its column, an upper bound on its
        value ``p0 . V*``), by ``TabularMDP.modified_policy_iteration`` warm-started from
        the previous pricing's values, to within ``accuracy``; the upper end of its
        Bellman-residual bracket is the certified bound."""
        reward = self.mdp.reward(self.posterior.weights.T @ direction)
        bracket = self.mdp.modified_policy_iteration(reward, accuracy, values=self._values,
                                                     sweeps=self.SWEEPS)
        self._values = bracket.values
        return self._column(bracket.actions), bracket.upper

    # ------------------------------------------------------------- the master LP
    def _master(self, lam: float):
        """theta (n,) and the direction c = lam p + (1 - lam) q (m,), from the master's dual.

        The master's dual is the small LP (n + 1 rows for m + 1 variables)

            min_{pi0, y}  pi0   s.t.  (lam p + y)^T R_j <= pi0  for every column j,
                                      sum y = 1 - lam,  0 <= y <= (1 - lam) p / (1 - alpha)

        so y / (1 - lam) is a point of the CVaR envelope Q by construction, and the mixture
        theta is read off the column constraints' duals. It lives in one HiGHS model: a new
        column adds a row, a new lam changes bounds, and the dual simplex restarts from the
        last basis.
        """
        import highspy

        p, alpha = self.posterior.probs, self.alpha
        m, inf = self.posterior.m, highspy.kHighsInf
        cap = (1.0 - lam) * p / (1.0 - alpha)
        h = self._highs
        if h is None:
            h = self._highs = highspy.Highs()
            h.setOptionValue("output_flag", False)
            h.addVars(m + 1, np.append(np.zeros(m), -inf), np.append(cap, inf))
            h.changeColCost(m, 1.0)
            h.addRow(1.0 - lam, 1.0 - lam, m, np.arange(m, dtype=np.int32), np.ones(m))
            self._rows, self._lam = 0, lam
        if self._lam != lam:
            h.changeColsBounds(m, np.arange(m, dtype=np.int32), np.zeros(m), cap)
            h.changeRowBounds(0, 1.0 - lam, 1.0 - lam)
            for j, column in enumerate(self.columns[: self._rows]):
                h.changeRowBounds(j + 1, -inf, -lam * (p @ column.psi))
            self._lam = lam
        index = np.arange(m + 1, dtype=np.int32)
        for column in self.columns[self._rows:]:
            h.addRow(-inf, -lam * (p @ column.psi), m + 1, index, np.append(column.psi, -1.0))
        self._rows = len(self.columns)
        h.run()
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            raise SolverError(f"HiGHS failed on the column-generation master LP: "
                              f"{h.modelStatusToString(h.getModelStatus())}")
        solution = h.getSolution()
        theta = np.abs(np.asarray(solution.row_dual[1:]))
        theta = theta / theta.sum() if theta.sum() > 0 else np.full(len(theta), 1 / len(theta))
        y = np.clip(np.asarray(solution.col_value[:m]), 0.0, cap)
        if lam >= 1.0:
            return theta, p.copy()
        # y lies in (1 - lam) Q up to round-off; the projection makes the bound exact
        q = project_to_envelope(y / (1.0 - lam), p, alpha)
        return theta, broil_mixture(p, q, lam)

    def _erm_master(self, lam: float):
        """ERM's master: theta (n,) maximising the smooth concave f over the simplex
        (SLSQP, warm-started from the last theta), and f's gradient c at the mixture."""
        from scipy.optimize import minimize

        p, beta = self.posterior.probs, self.beta
        R = np.stack([c.psi for c in self.columns], axis=1)  # (m, n)
        n = R.shape[1]

        def negative(theta):
            return -broil_objective(R @ theta, p, lam=lam, risk="erm", beta=beta)

        def gradient(theta):
            return -(R.T @ broil_weights(R @ theta, p, lam=lam, risk="erm", beta=beta))

        last = getattr(self, "_erm_theta", None)
        start = np.full(n, 1.0 / n)
        if last is not None and len(last) < n:  # the new columns get a little weight
            start = np.append(0.9 * last, np.full(n - len(last), 0.1 / (n - len(last))))
        result = minimize(negative, start, jac=gradient, method="SLSQP",
                          bounds=[(0.0, 1.0)] * n,
                          constraints=[{"type": "eq", "fun": lambda t: t.sum() - 1.0,
                                        "jac": lambda t: np.ones(n)}],
                          options={"ftol": 1e-15, "maxiter": 1000})
        theta = np.clip(result.x, 0.0, None)
        theta = theta / theta.sum()
        # SLSQP's answer is a feasible point whatever its status: the bound below is exact
        # for any theta, so a poor one only costs an iteration
        self._erm_theta = theta
        return theta, broil_weights(R @ theta, p, lam=lam, risk="erm", beta=beta)

    # ------------------------------------------------------------- the loop
    def solve(self, lam: float) -> BroilSolution:
        """The BROIL optimum at ``lam``: a ``BroilSolution`` whose policy (S, A) is the
        mixture's, evaluated exactly, with ``certified_gap``, ``upper_bound``,
        ``iterations`` and ``columns``. ``ValueError`` when ``lam`` is not in [0, 1];
        ``SolverError`` when the master LP fails or the gap does not reach ``tol`` within
        ``max_iterations``."""
        lam = check_lam(lam)
        start = time.perf_counter()
        p = self.posterior.probs
        if not self.columns:  # start from the risk-neutral optimum (loosely)
            self.columns.append(self._price(p, np.inf)[0])
        gap_abs = np.inf
        erm = self.risk == "erm"
        if erm and getattr(self, "_erm_lam", None) != lam:
            self._erm_theta, self._erm_lam = None, lam
        for iterations in range(1, self.max_iterations + 1):  # noqa: B007 (reported below)
            theta, direction = self._erm_master(lam) if erm else self._master(lam)
            psi = sum(t * c.psi for t, c in zip(theta, self.columns, strict=True))
            # exact value of the mixture
            lower = broil_objective(psi, p, self.alpha, lam, risk=self.risk,
                                    beta=self.beta or 1.0)
            scale = max(abs(lower), 1e-8)
            # price just accurately enough: a tenth of the tolerance, or of the last gap
            accuracy = max(0.1 * self.tol * scale, 0.01 * gap_abs)
            column, upper = self._price(direction, accuracy)
            if erm:  # concavity: f(mu) <= f(mu_theta) + c^T W (mu - mu_theta)
                upper = lower + upper - direction @ psi
            # CVaR: f(mu) <= c^T W mu <= upper for every policy; either way a certified
            # bound on the optimum
            upper = max(upper, lower)
            gap_abs = upper - lower
            gap = gap_abs / scale
            if gap <= self.tol:
                break
            if any(np.array_equal(column.actions, c.actions) for c in self.columns):
                if accuracy <= 0.1 * self.tol * scale:
                    break  # no new vertex even from an exact pricing: round-off
                gap_abs = 0.0  # price exactly next time
                continue
            self.columns.append(column)
        else:
            raise SolverError(f"column generation did not reach tol={self.tol:g} in "
                              f"{self.max_iterations} iterations (gap {gap:.2e})")
        self._theta = theta
        policy = self._mixed_policy(theta)
        exact = evaluate_policy(self.mdp, self.posterior, policy, self.alpha, lam,
                                risk=self.risk, beta=self.beta)
        return BroilSolution(
            **exact.__dict__, lp_objective=lower, status="optimal", solver="colgen",
            build_time=0.0, solve_time=time.perf_counter() - start,
            certified_gap=max(gap, 0.0), upper_bound=upper, iterations=iterations,
            columns=int(np.count_nonzero(theta > 0)),
        )

    def mixture(self) -> tuple[np.ndarray, np.ndarray]:
        """The last ``solve``'s optimum as a mixture of deterministic policies: their
        actions (C, S) and probabilities (C,) (those with positive weight). Following one
        of them, drawn at the start, has the mixture's feature expectations, as the
        stochastic policy of ``solve`` does. ``ValueError`` before the first solve."""
        theta = getattr(self, "_theta", None)
        if theta is None:
            raise ValueError("mixture() needs a solve() first")
        keep = np.flatnonzero(theta > 0)
        tables = np.stack([self.columns[j].actions for j in keep])
        return tables, theta[keep] / theta[keep].sum()

    def _mixed_policy(self, theta: np.ndarray) -> np.ndarray:
        """The policy (Eq. 5, ``mdp.policy_from_occupancy``) of the mixed occupancy
        sum_j theta_j u_j, where u_j(s, a) = d_j(s) 1{a = a_j(s)}."""
        u = np.zeros((self.mdp.n_states, self.mdp.n_actions))
        rows = np.arange(self.mdp.n_states)
        for t, c in zip(theta, self.columns, strict=True):
            if t > 0:
                u[rows, c.actions] += t * c.state_occupancy
        return self.mdp.policy_from_occupancy(u)
