"""The PointBot arena: one home for its geometry.

The discretised PointBot (an exact LP target) and the continuous PointBot (a gymnasium
environment for policy gradients) both read their start, goal, obstacles and reward from
here, so that the LP's answer is a prediction for the policy-gradient one.

Environment reward (paper Eq. 20): ``-||position - goal|| + collision_cost * in_obstacle``.
BROIL features: ``[distance_to_goal, inside_obstacle, outside_obstacle]`` so that a
collision cost c is the weight vector ``[-1, c, 0]`` (and Eq. 21's inside / outside costs
``[-1, c_in, c_out]``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

START = (-100.0, 50.0)
GOAL = (0.0, 0.0)
#: the arena drawn in figures and used as the discretised grid's extent
ARENA = (-120.0, 20.0, -20.0, 70.0)  # x_min, x_max, y_min, y_max
#: continuous dynamics (AUTOLab PointBot): x' = x + vx, vx' = 0.8 vx + fx, |f| <= 1
VELOCITY_DECAY = 0.8
MAX_FORCE = 1.0
STATE_NOISE = 0.05
HORIZON = 100
#: an episode ends once the position is this close to the goal
GOAL_RADIUS = 5.0
FEATURE_NAMES = ("distance_to_goal", "inside_obstacle", "outside_obstacle")

#: the collision cost of the environment's own ("true") reward, and of the default
#: ranking of demonstrations: the demonstrator dislikes the obstacle
TRUE_COLLISION_COST = -100.0
#: the hand-crafted posterior over the collision cost (paper section 6.3.3; mean 5.5)
COLLISION_COSTS = (20.0, 10.0, 0.0, -10.0, -100.0)
COLLISION_PROBS = (0.4, 0.3, 0.2, 0.05, 0.05)


@dataclass(frozen=True)
class Box:
    """An axis-aligned rectangle, closed on every side; ``ValueError`` unless
    ``x_min < x_max`` and ``y_min < y_max``."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    def __post_init__(self):
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError("Box needs x_min < x_max and y_min < y_max, got " + ", ".join(
                f"{k}={float(getattr(self, k)):g}" for k in ("x_min", "x_max", "y_min",
                                                             "y_max")))

    def contains(self, x, y) -> np.ndarray:
        """Whether each point (x, y) lies in the box: a boolean array of the broadcast shape
        of ``x`` and ``y`` (scalars or arrays)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        return (x >= self.x_min) & (x <= self.x_max) & (y >= self.y_min) & (y <= self.y_max)


#: the square obstacle between start and goal, centred on the straight line joining them
OBSTACLE = Box(-65.0, -35.0, 10.0, 40.0)
#: the extra obstacle of Figure 11, which blocks the wide detour below the first one
SECOND_OBSTACLE = Box(-65.0, -35.0, -20.0, -5.0)


#: the line x = CROSSING_X through the obstacles' centres, where a path's route is read
CROSSING_X = -50.0


class Routes:
    """Where episodes of the continuous PointBot cross x = ``CROSSING_X``: an ``observe``
    callback for ``ContinuousModel.simulate`` (``routes(states (n, 4), alive (n,))`` after
    every step), which also keeps the first ``keep`` episodes' paths for plotting.

    ``fractions(episodes)``: above the obstacle, through it, below it, never crossed (with
    the second obstacle: below = between the two, through_second, under_second);
    ``paths()``: the kept paths, each (steps + 1, 2) from the start."""

    def __init__(self, obstacles=(OBSTACLE,), keep: int = 0):
        self.obstacles, self.keep = tuple(obstacles), int(keep)
        self._y = np.empty(0)
        self._paths = [[START] for _ in range(self.keep)]

    def __call__(self, states, alive) -> None:
        if self._y.size <= alive.max():
            self._y = np.r_[self._y, np.full(int(alive.max()) + 1 - self._y.size, np.nan)]
        new = np.isnan(self._y[alive]) & (states[:, 0] >= CROSSING_X)
        self._y[alive[new]] = states[new, 2]
        for row in np.flatnonzero(alive < self.keep):
            self._paths[alive[row]].append((states[row, 0], states[row, 2]))

    def crossing_y(self, episodes: int) -> np.ndarray:
        """The y at which each of ``episodes`` episodes first reached x = CROSSING_X (nan:
        never)."""
        y = np.full(int(episodes), np.nan)
        y[: min(self._y.size, int(episodes))] = self._y[: int(episodes)]
        return y

    def fractions(self, episodes: int) -> dict:
        """The fraction of the first ``episodes`` episodes on each route (see the class)."""
        y = self.crossing_y(episodes)
        top, bottom = OBSTACLE.y_max, OBSTACLE.y_min
        out = {"above": np.mean(y > top), "through": np.mean((y >= bottom) & (y <= top)),
               "below": np.mean(y < bottom), "never": np.mean(np.isnan(y))}
        if SECOND_OBSTACLE in self.obstacles:
            second = SECOND_OBSTACLE
            out["below"] = np.mean((y < bottom) & (y > second.y_max))
            out["through_second"] = np.mean((y >= second.y_min) & (y <= second.y_max))
            out["under_second"] = np.mean(y < second.y_min)
        return {k: float(v) for k, v in out.items()}

    def paths(self) -> list[np.ndarray]:
        """The kept episodes' paths, each (steps + 1, 2): the start, then every position."""
        return [np.array(path, float) for path in self._paths]


def main_route(fractions: dict) -> str:
    """The route most episodes take (a key of ``Routes.fractions``)."""
    return max(fractions, key=fractions.get)


def in_obstacles(x, y, obstacles=(OBSTACLE,)) -> np.ndarray:
    """1.0 where (x, y) lies inside any obstacle, else 0.0 (vectorised)."""
    inside = np.zeros(np.broadcast(np.asarray(x), np.asarray(y)).shape, dtype=bool)
    for box in obstacles:
        inside |= box.contains(x, y)
    return inside.astype(float)


def features(x, y, obstacles=(OBSTACLE,)) -> np.ndarray:
    """BROIL features ``[distance_to_goal, inside, outside]``, shape ``x.shape + (3,)``."""
    inside = in_obstacles(x, y, obstacles)
    distance = np.hypot(np.asarray(x, float) - GOAL[0], np.asarray(y, float) - GOAL[1])
    return np.stack([distance, inside, 1.0 - inside], axis=-1)


def collision_weights(collision_cost: float, outside_cost: float = 0.0) -> np.ndarray:
    """Weights on ``features``: ``-distance + collision_cost * inside + outside_cost * outside``."""
    return np.array([-1.0, float(collision_cost), float(outside_cost)])


def reward(x, y, collision_cost: float, obstacles=(OBSTACLE,)) -> np.ndarray:
    """The environment reward of Eq. 20 at positions (x, y): ``-distance to the goal +
    collision_cost * inside``, an array of the broadcast shape of ``x`` and ``y``."""
    return features(x, y, obstacles) @ collision_weights(collision_cost)


def step_dynamics(state, force, rng: np.random.Generator | None = None,
                  noise: float = STATE_NOISE) -> np.ndarray:
    """One PointBot step for states ``(..., 4)`` = (x, vx, y, vy) and forces ``(..., 2)``.

    ``x' = x + vx``, ``vx' = 0.8 vx + fx`` (likewise y), force clipped to [-1, 1], plus
    Gaussian noise of standard deviation ``noise`` on every state coordinate.
    """
    state = np.asarray(state, float)
    f = np.clip(np.asarray(force, float), -MAX_FORCE, MAX_FORCE)
    x, vx, y, vy = np.moveaxis(state, -1, 0)
    out = np.stack([x + vx, VELOCITY_DECAY * vx + f[..., 0],
                    y + vy, VELOCITY_DECAY * vy + f[..., 1]], axis=-1)
    if rng is not None and noise > 0:
        out = out + rng.normal(0.0, noise, size=out.shape)
    return out
