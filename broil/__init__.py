"""broil: risk-averse imitation learning under reward uncertainty (B-REX + BROIL).

Conventions (see docs/design.md): ``lam = 1`` is risk-neutral, ``lam = 0`` pure CVaR; ``alpha``
is the CVaR tail level (CVaR_alpha averages the worst 1 - alpha of the posterior mass).
"""

from broil.evaluation import PolicyEvaluation, evaluate_policy
from broil.mdp import PolicyIterationResult, TabularMDP
from broil.posterior import RewardPosterior

__all__ = [
    "TabularMDP", "RewardPosterior", "PolicyEvaluation", "PolicyIterationResult",
    "evaluate_policy",
]
__version__ = "0.1.0"
