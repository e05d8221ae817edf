"""Scripted PointBot demonstrations for B-REX (paper section 6.3.1).

A waypoint-following controller drives the continuous PointBot dynamics either straight
through the obstacle to the goal or around it (above or below), with noise on the
waypoints and on the dynamics. Each demonstration's B-REX features are the paper's
two-element (inside, outside) obstacle counts: ``Phi_tau = sum_t [in(s_t), out(s_t)]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from broil.envs import pointbot_geometry as geo

ROUTES = ("through", "above", "below")
#: the collision cost the default ranking uses: the demonstrator dislikes the obstacle
RANKING_COST = geo.TRUE_COLLISION_COST
_MAX_SPEED = 4.0
_MARGIN = 6.0


@dataclass(frozen=True)
class Demo:
    """One demonstration: visited positions (T, 2) and whether each was in an obstacle."""

    route: str
    positions: np.ndarray
    inside: np.ndarray  # (T,) 0/1

    @property
    def features(self) -> np.ndarray:
        """B-REX features: (steps inside, steps outside) the obstacle(s)."""
        n_in = float(self.inside.sum())
        return np.array([n_in, len(self.inside) - n_in])

    def true_return(self, collision_cost: float) -> float:
        """Undiscounted environment return (Eq. 20) summed over the visited states."""
        distance = np.hypot(*(self.positions - np.asarray(geo.GOAL)).T)
        return float(np.sum(-distance + collision_cost * self.inside))


def _waypoints(route: str, obstacle: geo.Box, rng, jitter: float):
    if route == "through":
        points = []
    elif route == "above":
        points = [(obstacle.x_max + _MARGIN, obstacle.y_max + _MARGIN)]
    elif route == "below":
        points = [(obstacle.x_min - _MARGIN, obstacle.y_min - _MARGIN)]
    else:
        raise ValueError(f"route must be one of {ROUTES}, got {route!r}")
    points = [np.asarray(p) + rng.normal(0.0, jitter, 2) for p in points]
    return [*points, np.asarray(geo.GOAL, float)]


def scripted_demo(route: str, rng: np.random.Generator, obstacles=(geo.OBSTACLE,),
                  jitter: float = 2.0, noise: float = geo.STATE_NOISE,
                  horizon: int = geo.HORIZON) -> Demo:
    """Drive the PointBot along ``route`` ("through", "above" or "below" the obstacle)."""
    waypoints = _waypoints(route, obstacles[0], rng, jitter)
    start = np.asarray(geo.START) + rng.normal(0.0, 0.5, 2)
    state = np.array([start[0], 0.0, start[1], 0.0])
    positions = []
    for _ in range(horizon):
        pos = state[[0, 2]]
        positions.append(pos)
        if np.hypot(*(pos - np.asarray(geo.GOAL))) < geo.GOAL_RADIUS:
            break
        if len(waypoints) > 1 and np.hypot(*(pos - waypoints[0])) < _MARGIN:
            waypoints.pop(0)
        # aim for a velocity towards the waypoint; the force that reaches it in one step
        delta = waypoints[0] - pos
        desired = delta * min(1.0, _MAX_SPEED / max(np.hypot(*delta), 1e-9))
        force = desired - geo.VELOCITY_DECAY * state[[1, 3]]
        state = geo.step_dynamics(state, force, rng, noise)
    positions = np.array(positions)
    inside = geo.in_obstacles(positions[:, 0], positions[:, 1], obstacles)
    return Demo(route=route, positions=positions, inside=inside)


def demo_set(n_through: int, n_around: int, seed=0, obstacles=(geo.OBSTACLE,),
             **kwargs) -> list[Demo]:
    """``n_through`` demonstrations through the obstacle, then ``n_around`` around it
    (alternating above and below), from the generator seeded with ``seed``. Each
    ``Demo`` has ``positions`` (T, 2) and ``features`` (2,). ``ValueError`` when a count is
    negative or there are fewer than two demonstrations."""
    if n_through < 0 or n_around < 0 or n_through + n_around < 2:
        raise ValueError("need n_through, n_around >= 0 and at least 2 demonstrations")
    rng = np.random.default_rng(seed)
    routes = ["through"] * n_through + [("above", "below")[i % 2] for i in range(n_around)]
    return [scripted_demo(r, rng, obstacles, **kwargs) for r in routes]


def rank_by_return(demos, collision_cost: float = RANKING_COST) -> list[tuple[int, int]]:
    """All pairs (i, j) with true return of i below that of j (ties give no pair)."""
    returns = np.array([d.true_return(collision_cost) for d in demos])
    return [(i, j) for i in range(len(demos)) for j in range(len(demos))
            if returns[i] < returns[j]]
