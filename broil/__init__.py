"""broil: risk-averse imitation learning under reward uncertainty (B-REX + BROIL).

Conventions (see docs/design.md): ``lam = 1`` is risk-neutral, ``lam = 0`` pure CVaR; ``alpha``
is the CVaR tail level (CVaR_alpha averages the worst 1 - alpha of the posterior mass).

What a user calls: the MDP and the posterior (``TabularMDP``, ``RewardPosterior``), exact
evaluation of a policy (``evaluate_policy``), the risk measures (``var``, ``cvar``,
``broil_objective``, ``broil_weights``) and B-REX (``sample_posterior``, ``to_posterior``,
loaded on first use: numba compiles its sampler). ``lp`` solves BROIL exactly, ``pg`` by
policy gradients.
"""

from broil.evaluation import PolicyEvaluation, evaluate_policy
from broil.mdp import PolicyIterationResult, TabularMDP
from broil.posterior import RewardPosterior
from broil.risk import broil_objective, broil_weights, cvar, var

__all__ = [
    "TabularMDP", "RewardPosterior", "PolicyEvaluation", "PolicyIterationResult",
    "evaluate_policy", "var", "cvar", "broil_objective", "broil_weights",
    "sample_posterior", "to_posterior",
]
__version__ = "0.1.0"

#: names loaded on first use, from the module that defines them
_LAZY = {"sample_posterior": "broil.brex", "to_posterior": "broil.brex"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'broil' has no attribute {name!r}")
