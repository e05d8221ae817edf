"""What every exact solver returns and raises: ``BroilSolution`` and ``SolverError``.

Both the LP (``lp.broil_lp``) and column generation (``lp.colgen``) import them from here,
so neither solver module needs the other's internals.
"""

from __future__ import annotations

from dataclasses import dataclass

from broil import TabularMDP
from broil.evaluation import PolicyEvaluation


class SolverError(RuntimeError):
    """The LP solver failed, or reported the problem infeasible or unbounded."""


@dataclass(frozen=True)
class BroilSolution(PolicyEvaluation):
    """The optimal BROIL policy with its exact evaluation and the solver's report.

    The fields of ``PolicyEvaluation`` (``policy`` and ``occupancy`` (S, A),
    ``feature_expectations`` (k,), ``returns`` (m,), the risk summary), then the solver's.
    """

    lp_objective: float = float("nan")  # the solver's optimal value
    status: str = ""
    solver: str = ""
    build_time: float = 0.0  # seconds to build and compile the cvxpy problem
    solve_time: float = 0.0  # seconds inside problem.solve (canonicalisation + solver)
    # column generation only: the certified relative optimality gap, the upper bound it
    # comes from, master iterations, and deterministic policies in the mixture
    certified_gap: float = float("nan")
    upper_bound: float = float("nan")
    iterations: int = 0
    columns: int = 0


def check_mdp(mdp) -> TabularMDP:
    """``ValueError`` unless ``mdp`` is a ``TabularMDP``."""
    if not isinstance(mdp, TabularMDP):
        raise ValueError(f"mdp must be a TabularMDP, got {type(mdp).__name__}")
    return mdp


def check_problem(mdp, posterior) -> None:
    """``ValueError`` unless ``mdp`` is a ``TabularMDP`` and ``posterior`` fits its features
    (``TabularMDP.check_posterior``)."""
    check_mdp(mdp).check_posterior(posterior)
