"""The expected-return-versus-CVaR frontier over lam, and the baselines it is compared to."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from broil import RewardPosterior, TabularMDP
from broil._validation import as_finite_array, check_lam
from broil.evaluation import PolicyEvaluation, evaluate_policy
from lp.broil_lp import BroilLP, choose_method, solve_maxmin
from lp.colgen import BroilColumnGeneration
from lp.solution import BroilSolution

DEFAULT_LAMS = tuple(np.round(np.linspace(0.0, 1.0, 21), 4))


@dataclass(frozen=True)
class Frontier:
    """One exact BROIL solution per lam, at a fixed alpha."""

    alpha: float
    lams: np.ndarray  # (n,)
    solutions: list[BroilSolution]

    @property
    def expected_returns(self) -> np.ndarray:
        return np.array([s.expected_return for s in self.solutions])

    @property
    def cvars(self) -> np.ndarray:
        return np.array([s.cvar for s in self.solutions])

    @property
    def objectives(self) -> np.ndarray:
        return np.array([s.objective for s in self.solutions])

    def rows(self) -> list[dict]:
        return [s.summary() | {"solve_time": s.solve_time} for s in self.solutions]


def frontier(mdp: TabularMDP, posterior: RewardPosterior, alpha: float = 0.95,
             lams=DEFAULT_LAMS, solver: str = "clarabel", progress=None,
             method: str = "auto", tol: float = 1e-6) -> Frontier:
    """Exact BROIL for every lam. With the LP, Eq. 7 is compiled once and re-solved per
    lam; with column generation, each lam starts from the columns of the previous ones.

    ``progress``, if given, is called as ``progress(i, n, solution)`` after each solve.
    """
    lams = as_finite_array(lams, "lams", ndim=1)
    if lams.size == 0:
        raise ValueError("lams must not be empty")
    for lam in lams:
        check_lam(lam)
    if choose_method(mdp, method) == "colgen":
        problem = BroilColumnGeneration(mdp, posterior, alpha, tol=tol)
    else:
        problem = BroilLP(mdp, posterior, alpha, solver)
    solutions = []
    for i, lam in enumerate(lams):
        solutions.append(problem.solve(float(lam)))
        if progress is not None:
            progress(i + 1, lams.size, solutions[-1])
    return Frontier(alpha=problem.alpha, lams=lams, solutions=solutions)


def baselines(mdp: TabularMDP, posterior: RewardPosterior, alpha: float = 0.95,
              lam: float = 0.5, solver: str = "clarabel") -> dict[str, PolicyEvaluation]:
    """The policies BROIL is compared with, each evaluated exactly at (alpha, lam).

    * ``mean``: optimal for the posterior-mean reward (lam = 1), by policy iteration;
    * ``map``: optimal for the most probable hypothesis alone, by policy iteration;
    * ``maxmin``: the worst-case robust policy, max over pi of min_i psi_i (an LP).
    """
    mean = mdp.policy_iteration(mdp.reward(posterior.mean_weights)).policy
    map_ = mdp.policy_iteration(mdp.reward(posterior.map_weights)).policy
    maxmin = solve_maxmin(mdp, posterior, solver=solver)
    return {name: evaluate_policy(mdp, posterior, pi, alpha, lam)
            for name, pi in (("mean", mean), ("map", map_), ("maxmin", maxmin))}
