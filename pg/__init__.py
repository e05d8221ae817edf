"""Policy-gradient BROIL on gymnasium environments: RTG, VPG and PPO (``pg.train``)."""

from pg.core import broil_advantage, broil_step_weights, feature_gae
from pg.evaluation import TabularPolicy, evaluate, run_episodes, run_policy
from pg.policy_gradient import Config, load_policy, load_run, train

__all__ = ["Config", "train", "evaluate", "load_policy", "load_run", "run_policy",
           "run_episodes", "TabularPolicy", "broil_advantage", "broil_step_weights",
           "feature_gae"]
