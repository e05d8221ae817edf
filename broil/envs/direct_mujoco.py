"""HalfCheetah-v5 stepped directly with MuJoCo: n copies as numpy arrays, no gymnasium
wrappers per copy (issue 15: where an epoch's time goes).

``HalfCheetahBatch(n)`` uses gymnasium's own model file, frame skip (5), reward terms
(``forward_reward_weight * x_velocity - ctrl_cost_weight * |a|^2``), observation (qpos
without x, then qvel), reset noise and seeding (``gymnasium.utils.seeding.np_random``), and
its 1,000-step time limit, so a copy reset with seed s and given the same actions produces
the same observations, rewards and ``info`` terms as ``gym.make("HalfCheetah-v5")`` reset
with seed s (tested for 1,000 steps, to the last bit). What it leaves out is gymnasium's
Python work per copy and step (the wrappers' checks, ``mj_rnePostConstraint``, which only
fills contact-force fields HalfCheetah never reads, and rendering); MuJoCo's ``mj_step``
is the same call. ``benchmarks/env_step_speed.py`` measures what that buys.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium
import mujoco
import numpy as np
from gymnasium.utils import seeding

#: gymnasium's HalfCheetah-v5 model file and constants (``half_cheetah_v5.py``)
MODEL_FILE = Path(gymnasium.__file__).parent / "envs" / "mujoco" / "assets" / "half_cheetah.xml"
FRAME_SKIP = 5
FORWARD_REWARD_WEIGHT = 1.0
CTRL_COST_WEIGHT = 0.1
RESET_NOISE_SCALE = 0.1
MAX_EPISODE_STEPS = 1000


class HalfCheetahBatch:
    """n copies of HalfCheetah-v5; ``reset(seeds)`` -> observations (n, 17);
    ``step(actions (n, 6))`` -> (observations (n, 17), rewards (n,), terminated (n,),
    truncated (n,), info), info holding (n,) arrays ``x_position``, ``x_velocity``,
    ``reward_forward``, ``reward_ctrl``. A copy past its time limit must be reset (``reset``
    with ``only=`` its indices) before it steps again. ``ValueError`` for a bad ``n``,
    seeds of the wrong length, or actions of the wrong shape."""

    def __init__(self, n: int, max_episode_steps: int = MAX_EPISODE_STEPS):
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        self.n = int(n)
        self.model = mujoco.MjModel.from_xml_path(str(MODEL_FILE))
        self.data = [mujoco.MjData(self.model) for _ in range(self.n)]
        self.init_qpos = self.data[0].qpos.copy()
        self.init_qvel = self.data[0].qvel.copy()
        self.dt = self.model.opt.timestep * FRAME_SKIP
        self.max_episode_steps = int(max_episode_steps)
        self.rngs = [seeding.np_random(None)[0] for _ in range(self.n)]
        self.steps = np.zeros(self.n, dtype=int)
        self.nu = self.model.nu

    def _observation(self, d: mujoco.MjData) -> np.ndarray:
        return np.concatenate((d.qpos[1:], d.qvel))

    def reset(self, seeds=None, only=None) -> np.ndarray:
        """Reset every copy (or the indices ``only``), copy i from ``seeds[i]`` when given
        (as ``env.reset(seed=...)``); returns every copy's observation (n, 17)."""
        indices = range(self.n) if only is None else [int(i) for i in only]
        if seeds is not None:
            seeds = list(seeds)
            if len(seeds) != len(indices):
                raise ValueError(f"seeds must hold one seed per copy reset ({len(indices)}), "
                                 f"got {len(seeds)}")
        for j, i in enumerate(indices):
            if seeds is not None:
                self.rngs[i] = seeding.np_random(seeds[j])[0]
            d, rng = self.data[i], self.rngs[i]
            mujoco.mj_resetData(self.model, d)
            d.qpos[:] = self.init_qpos + rng.uniform(-RESET_NOISE_SCALE, RESET_NOISE_SCALE,
                                                     size=self.model.nq)
            d.qvel[:] = self.init_qvel + RESET_NOISE_SCALE * rng.standard_normal(self.model.nv)
            mujoco.mj_forward(self.model, d)
            self.steps[i] = 0
        return np.stack([self._observation(d) for d in self.data])

    def step(self, actions):
        """One step of every copy; see the class docstring for what it returns."""
        actions = np.asarray(actions, dtype=float)
        if actions.shape != (self.n, self.nu):
            raise ValueError(f"actions must have shape ({self.n}, {self.nu}), got "
                             f"{actions.shape}")
        x_before = np.array([d.qpos[0] for d in self.data])
        for d, a in zip(self.data, actions, strict=True):
            d.ctrl[:] = a
            mujoco.mj_step(self.model, d, nstep=FRAME_SKIP)
        x_after = np.array([d.qpos[0] for d in self.data])
        x_velocity = (x_after - x_before) / self.dt
        reward_forward = FORWARD_REWARD_WEIGHT * x_velocity
        reward_ctrl = -CTRL_COST_WEIGHT * np.sum(np.square(actions), axis=1)
        self.steps += 1
        obs = np.stack([self._observation(d) for d in self.data])
        info = {"x_position": x_after, "x_velocity": x_velocity,
                "reward_forward": reward_forward, "reward_ctrl": reward_ctrl}
        return (obs, reward_forward + reward_ctrl, np.zeros(self.n, dtype=bool),
                self.steps >= self.max_episode_steps, info)
