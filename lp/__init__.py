"""Exact BROIL on tabular MDPs: the linear program of Eq. 7, its lam-frontier, baselines."""

from lp.broil_lp import BroilLP, BroilSolution, SolverError, solve_broil, solve_maxmin
from lp.frontier import DEFAULT_LAMS, Frontier, baselines, frontier

__all__ = [
    "BroilLP", "BroilSolution", "SolverError", "solve_broil", "solve_maxmin",
    "Frontier", "frontier", "baselines", "DEFAULT_LAMS",
]
