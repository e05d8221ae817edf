"""Policy-gradient BROIL on gymnasium environments: RTG, VPG and PPO.

``train(config)`` trains one agent, ``train_batch(configs)`` K of them together (one loop:
``pg.trainer``); ``evaluate`` and ``run_policy`` reopen a run; ``sweep`` trains a grid of
(alpha, lam, seed); ``pg.tabular`` trains on tabular MDPs against the exact LP.
"""

from pg.config import Config
from pg.estimators import Estimator
from pg.evaluation import TabularPolicy, evaluate, run_episodes, run_policy
from pg.sweep import SweepSpec, sweep
from pg.trainer import TrainResult, load_policy, load_run, train, train_batch

__all__ = ["Config", "train", "train_batch", "TrainResult", "Estimator", "evaluate",
           "load_policy", "load_run", "run_policy", "run_episodes", "TabularPolicy",
           "SweepSpec", "sweep"]
