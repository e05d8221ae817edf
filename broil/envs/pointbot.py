"""The continuous PointBot (paper section 6.3) as a gymnasium environment, ``PointBot-v0``.

State (x, vx, y, vy); action a 2-D force clipped to [-1, 1]; dynamics
``x' = x + vx``, ``vx' = 0.8 vx + fx`` (likewise y) plus Gaussian noise of standard
deviation 0.05 on the state (``pointbot_geometry.step_dynamics``). Episodes start near
(-100, 50), end once the position is within ``GOAL_RADIUS`` of the goal (0, 0), and are
truncated after 100 steps. Reward (Eq. 20): ``-||position - goal|| + collision_cost *
in_obstacle`` at the state a step leads to.

Every step's ``info`` holds ``phi = [distance_to_goal, inside, outside]`` (the BROIL
features, ``pointbot_geometry.features``), ``in_obstacle`` and ``position``. Start, goal,
obstacles and features are those of the discretised arena (``broil.envs.pointbot_grid``),
so the LP's answer there is a prediction for policies trained here.

    gym.make("PointBot-v0")                      # one obstacle, true collision cost -100
    gym.make("PointBot-v0", second_obstacle=True)  # Figure 11's extra obstacle, also
    gym.make("PointBotTwoObstacles-v0")            # registered under its own name
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from broil.envs import pointbot_geometry as geo

START_NOISE = 1.0
#: observation bound: generous, the arena is about 140 x 90 and speeds stay below 5
_OBS_LIMIT = np.array([1e3, 50.0, 1e3, 50.0], dtype=np.float32)


class PointBotEnv(gym.Env):
    """The continuous PointBot; see the module docstring.

    Observations (4,) float32 = (x, vx, y, vy); actions (2,) forces, clipped to
    [-1, 1]. ``ValueError`` when ``collision_cost`` is not finite or a noise is negative.
    """

    metadata = {"render_modes": []}

    def __init__(self, collision_cost: float = geo.TRUE_COLLISION_COST,
                 second_obstacle: bool = False, obstacles=None, noise: float = geo.STATE_NOISE,
                 start_noise: float = START_NOISE):
        if not np.isfinite(collision_cost):
            raise ValueError(f"collision_cost must be finite, got {collision_cost}")
        if noise < 0 or start_noise < 0:
            raise ValueError("noise and start_noise must be non-negative")
        if obstacles is None:
            obstacles = (geo.OBSTACLE, geo.SECOND_OBSTACLE) if second_obstacle \
                else (geo.OBSTACLE,)
        self.obstacles = tuple(obstacles)
        self.collision_cost = float(collision_cost)
        self.noise, self.start_noise = float(noise), float(start_noise)
        self.action_space = gym.spaces.Box(-geo.MAX_FORCE, geo.MAX_FORCE, (2,), np.float32)
        self.observation_space = gym.spaces.Box(-_OBS_LIMIT, _OBS_LIMIT, dtype=np.float32)
        self.state = np.zeros(4)

    def reset(self, *, seed=None, options=None):
        """gymnasium's reset: the start (-100, 50) with noise, at rest; ``info["position"]``
        is (x, y), shape (2,)."""
        super().reset(seed=seed)
        start = np.array([geo.START[0], 0.0, geo.START[1], 0.0])
        jitter = self.np_random.normal(0.0, self.start_noise, 4) * np.array([1, 0, 1, 0])
        self.state = start + jitter
        return self._obs(), {"position": self.position}

    def step(self, action):
        """gymnasium's step for a force (2,): the reward of Eq. 20, ``info["phi"]`` the
        features (3,) = (distance, inside, outside), terminated within 5 of the goal.
        ``ValueError`` when ``action`` is not finite."""
        action = np.asarray(action, dtype=float).reshape(2)
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action}")
        self.state = geo.step_dynamics(self.state, action, self.np_random, self.noise)
        x, y = self.state[0], self.state[2]
        phi = geo.features(x, y, self.obstacles)
        reward = float(phi @ geo.collision_weights(self.collision_cost))
        terminated = bool(phi[0] <= geo.GOAL_RADIUS)
        info = {"phi": phi, "in_obstacle": float(phi[1]), "position": self.position}
        return self._obs(), reward, terminated, False, info

    @property
    def position(self) -> np.ndarray:
        """The current (x, y), shape (2,)."""
        return np.array([self.state[0], self.state[2]])

    def _obs(self) -> np.ndarray:
        return self.state.astype(np.float32)


def register() -> None:
    """Register ``PointBot-v0`` and ``PointBotTwoObstacles-v0`` with gymnasium (done by
    ``import broil.envs``; calling it again does nothing)."""
    if "PointBot-v0" not in gym.registry:
        gym.register("PointBot-v0", entry_point=PointBotEnv,
                     max_episode_steps=geo.HORIZON)
    if "PointBotTwoObstacles-v0" not in gym.registry:
        gym.register("PointBotTwoObstacles-v0", entry_point=PointBotEnv,
                     max_episode_steps=geo.HORIZON, kwargs={"second_obstacle": True})
