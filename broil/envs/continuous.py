"""The continuous tasks of the figures as models an approximating chain can be built from
(``broil.chain``): ``PointBot-v0`` (and its two-obstacle arena) and ``CartPole-v1``.

A model states the continuous problem exactly: its vectorised dynamics (the same
equations as the gymnasium environment's step, checked against it in the tests), its
noise, the BROIL features of a step (at the state it leads to, as the policy gradient's
feature functions compute them), when an episode ends, a quadrature of the start
distribution, the box the chain's grid covers and what a resolution means. The reference
problem is the discounted one the policy gradient optimises (``pg.Config.gamma``, 0.99)
with no episode limit: the discount, not the environment's time limit, ends what counts
(at gamma = 0.99 the steps after 1,800 weigh less than 1e-8 of the first).

    model = get_model("PointBot-v0")
    chain = model.chain(resolution=2, gamma=0.99)     # a broil.chain.Chain
    returns = model.simulate(policy_fn, episodes=1000, gamma=0.99, seed=0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from broil.chain import Chain, Grid, build_chain, gauss_hermite
from broil.choices import CONTINUOUS_ENVS
from broil.envs import pointbot_geometry as geo
from broil.envs.pointbot import START_NOISE

#: Monte Carlo episodes stop once gamma^t falls below this (the rest weighs less)
DISCOUNT_FLOOR = 1e-8


class ContinuousModel:
    """What every continuous model provides; see the module docstring.

    ``state_names`` (d,), ``noise`` (d,), ``reward_dims`` (the coordinates ``features``
    and ``ends`` read), ``coordinates`` None or M (d, d), the grid's linear coordinates
    ``M s`` of a state s (``broil.chain``), ``lower`` / ``upper`` (d,) the chain's box
    in those coordinates, ``posterior`` the name of the posterior its figures use,
    ``initial_points`` (n0, d) and ``initial_weights`` (n0,).
    """

    coordinates = None
    #: the chain matches each grid coordinate's noise's mean and variance
    #: (``build_chain(noise_moments=True)``) instead of integrating it exactly
    noise_moments = False

    name: str
    posterior: str
    state_names: tuple[str, ...]
    reward_dims: tuple[int, ...]
    noise: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    discrete_actions: bool

    # ------------------------------------------------------------- for the chain
    def step_mean(self, states: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The noise-free successor (n, d) of ``states`` (n, d) under one ``action``
        (action_dim,) or one action per state (n, action_dim)."""
        raise NotImplementedError

    def features(self, states: np.ndarray) -> np.ndarray:
        """BROIL features (n, k) of a step that leads to ``states`` (n, d)."""
        raise NotImplementedError

    def ends(self, states: np.ndarray) -> np.ndarray:
        """Whether a step that leads to ``states`` (n, d) ends the episode, (n,) float."""
        raise NotImplementedError

    def grid(self, resolution: int) -> Grid:
        """The chain's grid at refinement level ``resolution`` (1 the coarsest)."""
        raise NotImplementedError

    def actions(self, levels: int | None = None) -> np.ndarray:
        """The finite action set (A, action_dim); ``levels`` per axis where the action set
        is continuous (PointBot)."""
        raise NotImplementedError

    def chain(self, resolution: int, gamma: float = 0.99, levels: int | None = None,
              quadrature: int = 3, grid=None) -> Chain:
        """The approximating chain at ``resolution`` (``broil.chain.build_chain``), or on
        ``grid`` (a ``Grid`` or a locally refined ``FiberGrid``) when given."""
        resolution = _check_resolution(resolution)
        grid = self.grid(resolution) if grid is None else grid
        return build_chain(self, grid, self.actions(levels), gamma, quadrature,
                           noise_moments=self.noise_moments)

    # ------------------------------------------------------------- for Monte Carlo
    def sample_initial(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` start states (n, d), drawn as the gymnasium environment's reset does."""
        raise NotImplementedError

    def step(self, states: np.ndarray, actions: np.ndarray,
             rng: np.random.Generator) -> np.ndarray:
        """Successors (n, d) of ``states`` under ``actions`` (n, action_dim), with the
        environment's noise."""
        out = self.step_mean(states, actions)
        if np.any(self.noise > 0):
            out = out + rng.normal(0.0, 1.0, out.shape) * self.noise
        return out

    def simulate(self, act, episodes: int, gamma: float, seed: int = 0,
                 start=None, observe=None) -> np.ndarray:
        """Discounted feature sums (episodes, k) of ``episodes`` episodes on the continuous
        system, every episode run until it ends or gamma^t < ``DISCOUNT_FLOOR``.

        ``act(states (n, d), alive (n,) episode indices, rng) -> actions (n, action_dim)``
        chooses the actions of the live episodes; ``start(episodes, rng)`` is called once
        before the first step (a policy that mixes over episodes draws there);
        ``observe(states (n, d), alive (n,))`` after every step, with the successors of
        the episodes that were live.
        """
        rng = np.random.default_rng(seed)
        if start is not None:
            start(int(episodes), rng)
        states = self.sample_initial(int(episodes), rng)
        alive = np.arange(int(episodes))
        sums, discount = None, 1.0
        horizon = math.ceil(math.log(DISCOUNT_FLOOR) / math.log(gamma)) if gamma > 0 else 1
        for _ in range(horizon):
            actions = np.asarray(act(states, alive, rng), float).reshape(alive.size, -1)
            states = self.step(states, actions, rng)
            phi = self.features(states)
            if sums is None:
                sums = np.zeros((int(episodes), phi.shape[1]))
            sums[alive] += discount * phi
            if observe is not None:
                observe(states, alive)
            keep = self.ends(states) < 0.5
            states, alive = states[keep], alive[keep]
            discount *= gamma
            if alive.size == 0:
                break
        return sums


def _check_resolution(resolution) -> int:
    if isinstance(resolution, bool) or int(resolution) != resolution or resolution < 1:
        raise ValueError(f"resolution must be an integer >= 1, got {resolution!r}")
    return int(resolution)


@dataclass
class PointBotModel(ContinuousModel):
    """``PointBot-v0``: state (x, vx, y, vy), force (fx, fy) in [-1, 1]^2, Gaussian noise
    0.05 on every coordinate (``pointbot_geometry.step_dynamics``); the episode ends within
    ``GOAL_RADIUS`` of the goal.

    The chain's grid is over (zx, vx, zy, vy), where ``z = x + v / (1 - decay)`` (5 v) is
    the resting position, where the point would stop with no more force: ``z' = z + 5 f``
    moves by whole grid steps, so interpolation spreads only the speed, which decays, and
    the spread does not accumulate along a path (a grid over (x, v) spreads the position
    by up to h^2 / 4 every step, and that adds up; docs/references.md). The box: resting
    positions zx in [-120, 30], zy in [-35, 70] (every arena position at rest; the goal
    approached at full speed) and speeds in [-5, 5] (the most ``|v'| = 0.8 |v| + 1``
    reaches); a successor beyond is projected onto it, as by a wall in resting position.
    Resolution r: level 1 spaces resting positions 5 apart (one unit force's step) and
    speeds 2.5; each level halves one spacing, the speed's up to level 4 (a speed's
    interpolation moves the position by 5 times as much: the obstacle's edge needs it),
    then the resting position's and the speed's in turn (``spacings``). Actions:
    ``levels`` evenly spaced forces per axis (default 3: -1, 0, 1), their
    product."""

    name: str = "PointBot-v0"
    obstacles: tuple = (geo.OBSTACLE,)
    posterior: str = "pointbot"
    state_names: tuple = ("x", "vx", "y", "vy")
    reward_dims: tuple = (0, 2)
    discrete_actions: bool = False
    noise: np.ndarray = field(default_factory=lambda: np.full(4, geo.STATE_NOISE))
    speed_limit: float = geo.MAX_FORCE / (1.0 - geo.VELOCITY_DECAY)
    resting_box: tuple = (-120.0, 30.0, -35.0, 70.0)

    @property
    def coordinates(self):
        """M (4, 4): the grid's coordinates (zx, vx, zy, vy) = M (x, vx, y, vy)."""
        rest = 1.0 / (1.0 - geo.VELOCITY_DECAY)
        return np.array([[1.0, rest, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, rest], [0, 0, 0, 1.0]])

    @property
    def lower(self):
        """The grid box's lower corner (4,), in the grid's coordinates."""
        return np.array([self.resting_box[0], -self.speed_limit, self.resting_box[2],
                         -self.speed_limit])

    @property
    def upper(self):
        """The grid box's upper corner (4,), in the grid's coordinates."""
        return np.array([self.resting_box[1], self.speed_limit, self.resting_box[3],
                         self.speed_limit])

    @staticmethod
    def spacings(resolution: int) -> tuple[float, float]:
        """(resting position, speed) spacing of ``resolution``: (5, 2.5) at level 1, each
        level halving one of them (the speed's at levels 2-4, then the resting
        position's and the speed's in turn)."""
        position, speed = 5.0, 2.5
        for level in range(2, _check_resolution(resolution) + 1):
            if level <= 4 or level % 2 == 0:
                speed /= 2
            else:
                position /= 2
        return position, speed

    def step_mean(self, states, action):
        return geo.step_dynamics(states, np.broadcast_to(action, states.shape[:-1] + (2,)))

    def features(self, states):
        return geo.features(states[:, 0], states[:, 2], self.obstacles)

    def ends(self, states):
        distance = np.hypot(states[:, 0] - geo.GOAL[0], states[:, 2] - geo.GOAL[1])
        return (distance <= geo.GOAL_RADIUS).astype(float)

    def grid(self, resolution):
        position, speed = self.spacings(resolution)
        span = self.upper - self.lower
        spacing = np.array([position, speed, position, speed])
        return Grid.regular(self.lower, self.upper, np.round(span / spacing).astype(int) + 1)

    def actions(self, levels=None):
        """``levels``^2 forces (A, 2), ``levels`` evenly spaced in [-1, 1] per axis
        (default 3); ``ValueError`` when ``levels`` < 2."""
        levels = 3 if levels is None else int(levels)
        if levels < 2:
            raise ValueError(f"levels must be at least 2, got {levels}")
        force = np.linspace(-geo.MAX_FORCE, geo.MAX_FORCE, levels)
        fx, fy = np.meshgrid(force, force, indexing="ij")
        return np.stack([fx.ravel(), fy.ravel()], axis=-1)

    @property
    def initial_points(self):
        """A 5 x 5 Gauss-Hermite rule (25, 4) for the start (-100, 50) + N(0, 1) in
        position, at rest."""
        z, _ = gauss_hermite(5)
        dx, dy = np.meshgrid(z, z, indexing="ij")
        n = dx.size
        return np.stack([geo.START[0] + START_NOISE * dx.ravel(), np.zeros(n),
                         geo.START[1] + START_NOISE * dy.ravel(), np.zeros(n)], axis=-1)

    @property
    def initial_weights(self):
        """The rule's weights (25,)."""
        _, w = gauss_hermite(5)
        return np.outer(w, w).ravel()

    def sample_initial(self, n, rng):
        jitter = rng.normal(0.0, START_NOISE, (n, 4)) * np.array([1, 0, 1, 0])
        return np.array([geo.START[0], 0.0, geo.START[1], 0.0]) + jitter


@dataclass
class CartPoleModel(ContinuousModel):
    """``CartPole-v1``: state (x, x_dot, theta, theta_dot), push left (0) or right (1) with
    force 10, Euler steps of 0.02 s (gymnasium's equations, no noise); the episode ends
    when |x| > 2.4 or |theta| > 12 degrees. Features (left, right) = 1{x' < 0}, 1{x' >= 0}
    at the successor (``posteriors.cartpole_features``). The chain's box is the
    non-terminal one in x and theta, x_dot in [-3, 3] and theta_dot in [-3.5, 3.5] (the
    speeds are clipped there). Resolution r: 4 r + 5 nodes per coordinate, evenly spaced in
    x and packed towards 0 in the other three (``b sinh(4 u) / sinh(4)`` for u evenly
    spaced in [-1, 1]: 5.5 times finer at the upright pole than evenly spaced nodes, and
    there one push changes theta_dot by 0.3 rad/s; evenly spaced, 13 nodes per
    coordinate reached 99 of the lam = 1 optimum's ~175, packed 156)."""

    STRETCH = 4.0

    name: str = "CartPole-v1"
    posterior: str = "cartpole"
    state_names: tuple = ("x", "x_dot", "theta", "theta_dot")
    reward_dims: tuple = (0, 2)
    discrete_actions: bool = True
    noise: np.ndarray = field(default_factory=lambda: np.zeros(4))
    gravity: float = 9.8
    masscart: float = 1.0
    masspole: float = 0.1
    length: float = 0.5
    force_mag: float = 10.0
    tau: float = 0.02
    x_threshold: float = 2.4
    theta_threshold: float = 12 * 2 * math.pi / 360
    speed_bounds: tuple = (3.0, 3.5)

    @property
    def lower(self):
        """The box's lower corner (4,), ``-upper``."""
        return -self.upper

    @property
    def upper(self):
        """The box's upper corner (4,): the thresholds in x and theta, the speed bounds."""
        return np.array([self.x_threshold, self.speed_bounds[0], self.theta_threshold,
                         self.speed_bounds[1]])

    def step_mean(self, states, action):
        x, x_dot, theta, theta_dot = np.moveaxis(np.asarray(states, float), -1, 0)
        push = np.broadcast_to(np.asarray(action, float), states.shape[:-1] + (1,))[..., 0]
        force = np.where(push == 1, self.force_mag, -self.force_mag)
        total_mass = self.masspole + self.masscart
        polemass_length = self.masspole * self.length
        cos, sin = np.cos(theta), np.sin(theta)
        temp = (force + polemass_length * np.square(theta_dot) * sin) / total_mass
        theta_acc = (self.gravity * sin - cos * temp) / (
            self.length * (4.0 / 3.0 - self.masspole * np.square(cos) / total_mass))
        x_acc = temp - polemass_length * theta_acc * cos / total_mass
        return np.stack([x + self.tau * x_dot, x_dot + self.tau * x_acc,
                         theta + self.tau * theta_dot, theta_dot + self.tau * theta_acc],
                        axis=-1)

    def features(self, states):
        # the policy gradient reads the float32 observation: x' < 0 there
        left = (states[:, 0].astype(np.float32) < 0).astype(float)
        return np.stack([left, 1.0 - left], axis=-1)

    def ends(self, states):
        x, theta = states[:, 0], states[:, 2]
        return ((np.abs(x) > self.x_threshold) | (np.abs(theta) > self.theta_threshold)
                ).astype(float)

    def grid(self, resolution):
        n = 4 * _check_resolution(resolution) + 5
        u = np.linspace(-1.0, 1.0, n)
        stretched = np.sinh(self.STRETCH * u) / np.sinh(self.STRETCH)
        return Grid((self.upper[0] * u,) + tuple(b * stretched for b in self.upper[1:]))

    def actions(self, levels=None):
        """Push left (0) or right (1), (2, 1); ``ValueError`` unless ``levels`` is None."""
        if levels is not None:
            raise ValueError(f"levels must be None for CartPole (its two pushes are discrete; "
                             f"levels refines PointBot's forces), got {levels}")
        return np.array([[0.0], [1.0]])

    @property
    def initial_points(self):
        """A 3^4 Gauss-Legendre rule (81, 4) for the uniform start on [-0.05, 0.05]^4."""
        z, _ = np.polynomial.legendre.leggauss(3)
        grids = np.meshgrid(*([0.05 * z] * 4), indexing="ij")
        return np.stack([g.ravel() for g in grids], axis=-1)

    @property
    def initial_weights(self):
        """The rule's weights (81,)."""
        _, w = np.polynomial.legendre.leggauss(3)
        return np.prod(np.meshgrid(*([w / 2] * 4), indexing="ij"), axis=0).ravel()

    def sample_initial(self, n, rng):
        return rng.uniform(-0.05, 0.05, (n, 4))


#: the models by environment id
MODELS = dict(zip(CONTINUOUS_ENVS, (
    PointBotModel(),
    PointBotModel(name="PointBotTwoObstacles-v0", obstacles=(geo.OBSTACLE, geo.SECOND_OBSTACLE)),
    CartPoleModel(),
), strict=True))


def get_model(env: str) -> ContinuousModel:
    """The continuous model of gymnasium id ``env``; ``ValueError`` naming the choices."""
    if env not in MODELS:
        raise ValueError(f"env must be one of {sorted(MODELS)}, got {env!r}")
    return MODELS[env]
