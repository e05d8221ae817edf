"""Environments: tabular MDPs for the exact LP and the shared PointBot geometry."""

from broil.envs import pointbot, pointbot_geometry
from broil.envs.tabular import (
    TABULAR_ENVS,
    TabularEnv,
    grid_transitions,
    gridworld,
    lava_corridor,
    make_tabular,
    pointbot_grid,
    pointbot_posterior,
    random_gridworld,
    random_mdp,
)

__all__ = [
    "TabularEnv", "TABULAR_ENVS", "make_tabular", "grid_transitions", "gridworld",
    "random_gridworld", "random_mdp", "lava_corridor", "pointbot_grid", "pointbot_posterior",
    "pointbot_geometry", "pointbot",
]

pointbot.register()
