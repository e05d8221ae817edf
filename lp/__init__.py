"""Exact BROIL on tabular MDPs: the linear program of Eq. 7, column generation for large
MDPs, the lam-frontier, baselines."""

from lp.broil_lp import BroilLP, solve_broil, solve_maxmin
from lp.colgen import BroilColumnGeneration
from lp.frontier import DEFAULT_LAMS, Frontier, baselines, frontier
from lp.solution import BroilSolution, SolverError

__all__ = [
    "BroilLP", "BroilColumnGeneration", "BroilSolution", "SolverError", "solve_broil",
    "solve_maxmin",
    "Frontier", "frontier", "baselines", "DEFAULT_LAMS",
]
