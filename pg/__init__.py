"""Policy-gradient BROIL on gymnasium environments: RTG, VPG and PPO (``pg.train``)."""

from pg.core import broil_advantage, broil_step_weights, feature_gae
from pg.policy_gradient import Config, evaluate, load_policy, train

__all__ = ["Config", "train", "evaluate", "load_policy", "broil_advantage",
           "broil_step_weights", "feature_gae"]
