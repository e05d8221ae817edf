"""HalfCheetah-v5 and Ant-v5 stepped directly with MuJoCo: n copies as numpy arrays, no
gymnasium wrappers per copy (issue 15: where an epoch's time goes).

``HalfCheetahBatch(n)`` and ``AntBatch(n)`` use gymnasium's own model files, frame skip
(5), reward terms, observations, reset noise and seeding
(``gymnasium.utils.seeding.np_random``), termination (Ant: unhealthy torso height) and the
1,000-step time limit, so a copy reset with seed s and given the same actions produces the
same observations, rewards and ``info`` terms as ``gym.make(ENV_ID)`` reset with seed s
(tested for 1,000 steps, to the last bit). What it leaves out is gymnasium's Python work
per copy and step (the wrappers' checks, rendering); MuJoCo's ``mj_step`` is the same
call, and Ant also calls ``mj_rnePostConstraint`` as gymnasium does (its contact forces
``cfrc_ext`` are in Ant's observation and contact cost; HalfCheetah never reads them, so
it skips the call). ``benchmarks/env_step_speed.py`` measures what that buys.

* HalfCheetah-v5: reward ``forward_reward_weight * x_velocity - ctrl_cost_weight * |a|^2``,
  observation qpos without x, then qvel (17); never terminates.
* Ant-v5: reward ``x_velocity + healthy - 0.5 |a|^2 - 5e-4 |clip(cfrc_ext, -1, 1)|^2``
  (healthy 1 while the torso's height is in [0.2, 1] and the state finite, else 0 and the
  episode terminates), x_velocity of the torso's body position; observation qpos without
  x and y, qvel, and the clipped contact forces of every body but the world (105).
"""

from __future__ import annotations

from pathlib import Path

import gymnasium
import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.utils import seeding

from broil.choices import DIRECT_MUJOCO_ENVS

ASSETS = Path(gymnasium.__file__).parent / "envs" / "mujoco" / "assets"
#: gymnasium's HalfCheetah-v5 model file and constants (``half_cheetah_v5.py``)
MODEL_FILE = ASSETS / "half_cheetah.xml"
FRAME_SKIP = 5
FORWARD_REWARD_WEIGHT = 1.0
CTRL_COST_WEIGHT = 0.1
RESET_NOISE_SCALE = 0.1
MAX_EPISODE_STEPS = 1000
#: gymnasium's Ant-v5 constants (``ant_v5.py``; its frame skip, forward weight, reset
#: noise and time limit are HalfCheetah's)
ANT_MODEL_FILE = ASSETS / "ant.xml"
ANT_CTRL_COST_WEIGHT = 0.5
ANT_CONTACT_COST_WEIGHT = 5e-4
ANT_HEALTHY_REWARD = 1.0
ANT_HEALTHY_Z_RANGE = (0.2, 1.0)
ANT_CONTACT_FORCE_RANGE = (-1.0, 1.0)
ANT_MAIN_BODY = 1  # the torso


class _LocomotionBatch:
    """n copies of one MuJoCo locomotion task: the model, seeding, reset and time limit
    that HalfCheetah-v5 and Ant-v5 share; subclasses give ``_observation`` and ``step``."""

    ENV_ID = ""
    MODEL = MODEL_FILE

    def __init__(self, n: int, max_episode_steps: int = MAX_EPISODE_STEPS):
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        self.n = int(n)
        self.model = mujoco.MjModel.from_xml_path(str(self.MODEL))
        self.data = [mujoco.MjData(self.model) for _ in range(self.n)]
        self.init_qpos = self.data[0].qpos.copy()
        self.init_qvel = self.data[0].qvel.copy()
        self.dt = self.model.opt.timestep * FRAME_SKIP
        self.max_episode_steps = int(max_episode_steps)
        self.rngs = [seeding.np_random(None)[0] for _ in range(self.n)]
        self.steps = np.zeros(self.n, dtype=int)
        self.nu = self.model.nu

    def _observation(self, d: mujoco.MjData) -> np.ndarray:
        raise NotImplementedError

    def reset(self, seeds=None, only=None) -> np.ndarray:
        """Reset every copy (or the indices ``only``), copy i from ``seeds[i]`` when given
        (as ``env.reset(seed=...)``); returns every copy's observation (n, obs_dim).
        ``ValueError`` unless ``seeds`` holds one seed per copy reset."""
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

    def _actions(self, actions) -> np.ndarray:
        actions = np.asarray(actions)  # its dtype kept: the control cost is in it, as gym's
        if actions.shape != (self.n, self.nu):
            raise ValueError(f"actions must have shape ({self.n}, {self.nu}), got "
                             f"{actions.shape}")
        return actions


class HalfCheetahBatch(_LocomotionBatch):
    """n copies of HalfCheetah-v5; ``reset(seeds)`` -> observations (n, 17);
    ``step(actions (n, 6))`` -> (observations (n, 17), rewards (n,), terminated (n,),
    truncated (n,), info), info holding (n,) arrays ``x_position``, ``x_velocity``,
    ``reward_forward``, ``reward_ctrl``. A copy past its time limit must be reset (``reset``
    with ``only=`` its indices) before it steps again. ``ValueError`` for a bad ``n``,
    seeds of the wrong length, or actions of the wrong shape."""

    ENV_ID = "HalfCheetah-v5"
    MODEL = MODEL_FILE

    def _observation(self, d: mujoco.MjData) -> np.ndarray:
        return np.concatenate((d.qpos[1:], d.qvel))

    def step(self, actions):
        """One step of every copy with ``actions`` of shape (n, 6) (their dtype kept, as
        gymnasium's control cost keeps it); see the class docstring for what it returns.
        ``ValueError`` for actions of another shape."""
        actions = self._actions(actions)
        x_before = np.array([d.qpos[0] for d in self.data])
        for d, a in zip(self.data, actions, strict=True):
            d.ctrl[:] = a
            mujoco.mj_step(self.model, d, nstep=FRAME_SKIP)
        x_after = np.array([d.qpos[0] for d in self.data])
        x_velocity = (x_after - x_before) / self.dt
        reward_forward = FORWARD_REWARD_WEIGHT * x_velocity
        # gymnasium's arithmetic, copy by copy: a float32 action's cost stays float32
        ctrl_cost = [CTRL_COST_WEIGHT * np.sum(np.square(a)) for a in actions]
        reward = np.array([f - c for f, c in zip(reward_forward, ctrl_cost, strict=True)])
        self.steps += 1
        obs = np.stack([self._observation(d) for d in self.data])
        info = {"x_position": x_after, "x_velocity": x_velocity,
                "reward_forward": reward_forward,
                "reward_ctrl": np.array([-c for c in ctrl_cost], dtype=float)}
        return (obs, reward, np.zeros(self.n, dtype=bool),
                self.steps >= self.max_episode_steps, info)


class AntBatch(_LocomotionBatch):
    """n copies of Ant-v5; ``reset(seeds)`` -> observations (n, 105); ``step(actions (n,
    8))`` -> (observations (n, 105), rewards (n,), terminated (n,), truncated (n,), info),
    info holding gymnasium's terms as (n,) arrays: ``x_position``, ``y_position``,
    ``distance_from_origin``, ``x_velocity``, ``y_velocity``, ``reward_forward``,
    ``reward_ctrl``, ``reward_contact``, ``reward_survive``. A copy that terminated or
    reached its time limit must be reset before it steps again. ``ValueError`` as
    ``HalfCheetahBatch``."""

    ENV_ID = "Ant-v5"
    MODEL = ANT_MODEL_FILE

    def _contact_forces(self, d: mujoco.MjData) -> np.ndarray:
        return np.clip(d.cfrc_ext, *ANT_CONTACT_FORCE_RANGE)

    def _observation(self, d: mujoco.MjData, forces: np.ndarray | None = None) -> np.ndarray:
        forces = self._contact_forces(d) if forces is None else forces
        return np.concatenate((d.qpos.flatten()[2:], d.qvel.flatten(), forces[1:].flatten()))

    def step(self, actions):
        """One step of every copy with ``actions`` of shape (n, 8) (their dtype kept, as
        gymnasium's control cost keeps it); see the class docstring for what it returns.
        ``ValueError`` for actions of another shape."""
        actions = self._actions(actions)
        low, high = ANT_HEALTHY_Z_RANGE
        columns = {key: [] for key in (
            "x_position", "y_position", "distance_from_origin", "x_velocity", "y_velocity",
            "reward_forward", "reward_ctrl", "reward_contact", "reward_survive")}
        obs, rewards, terminated = [], [], []
        for d, a in zip(self.data, actions, strict=True):
            before = d.xpos[ANT_MAIN_BODY, :2].copy()
            d.ctrl[:] = a
            mujoco.mj_step(self.model, d, nstep=FRAME_SKIP)
            mujoco.mj_rnePostConstraint(self.model, d)  # fills cfrc_ext, as gymnasium
            x_velocity, y_velocity = (d.xpos[ANT_MAIN_BODY, :2].copy() - before) / self.dt
            forces = self._contact_forces(d)  # the observation's and the cost's
            obs.append(self._observation(d, forces))
            # gymnasium's arithmetic, in its order (a float32 action's cost stays float32)
            state = np.concatenate([d.qpos.flat, d.qvel.flat])
            healthy = np.isfinite(state).all() and low <= state[2] <= high
            forward = x_velocity * FORWARD_REWARD_WEIGHT
            survive = healthy * ANT_HEALTHY_REWARD
            ctrl = ANT_CTRL_COST_WEIGHT * np.sum(np.square(a))
            contact = ANT_CONTACT_COST_WEIGHT * np.sum(np.square(forces))
            rewards.append(forward + survive - (ctrl + contact))
            terminated.append(not healthy)
            for key, value in (("x_position", d.qpos[0]), ("y_position", d.qpos[1]),
                               ("distance_from_origin", np.linalg.norm(d.qpos[0:2], ord=2)),
                               ("x_velocity", x_velocity), ("y_velocity", y_velocity),
                               ("reward_forward", forward), ("reward_ctrl", -ctrl),
                               ("reward_contact", -contact), ("reward_survive", survive)):
                columns[key].append(value)
        self.steps += 1
        info = {key: np.array(values, dtype=float) for key, values in columns.items()}
        return (np.stack(obs), np.array(rewards, dtype=float), np.array(terminated),
                self.steps >= self.max_episode_steps, info)


#: the batches by gymnasium id: the environments ``env_backend="direct-mujoco"`` steps
BATCHES = dict(zip(DIRECT_MUJOCO_ENVS, (HalfCheetahBatch, AntBatch), strict=True))


class DirectMujocoVectorEnv(gym.vector.VectorEnv):
    """A batch of ``BATCHES[env_id]`` as the vector environment pg trains on: what a
    ``SyncVectorEnv`` (same-step autoreset) of ``FeatureReward(gym.make(env_id),
    feature_fn, posterior)`` returns, step for step (tested), for n copies:
    ``info["features"]`` (n, k), ``info["true_reward"]`` (n,), and for the copies whose
    episode ended at this step their last observation in ``info["final_obs"]`` and their
    step's terms in ``info["final_info"]``, the observation returned being the reset's.
    ``reset(seed=...)`` takes a list of n seeds, one int (copy i gets seed + i, as
    gymnasium's) or None. ``ValueError`` for an ``env_id`` not in ``BATCHES``, as the
    batch, and for a feature function that does not return a finite vector of the
    posterior's length."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(self, n: int, feature_fn, posterior=None,
                 max_episode_steps: int | None = None, env_id: str = "HalfCheetah-v5"):
        if env_id not in BATCHES:
            raise ValueError(f"env_id must be one of {tuple(BATCHES)}, got {env_id!r}")
        self.batch = BATCHES[env_id](n, max_episode_steps or MAX_EPISODE_STEPS)
        template = gymnasium.make(env_id)
        self.single_observation_space = template.observation_space
        self.single_action_space = template.action_space
        template.close()
        self.num_envs = self.batch.n
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, n)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, n)
        self.feature_fn = feature_fn
        self.mean_weights = None if posterior is None else posterior.mean_weights
        self.k = None if posterior is None else posterior.k
        self._obs = None

    def reset(self, *, seed=None, options=None):
        """Reset every copy: ``seed`` a list of n seeds, an int (copy i: seed + i) or None;
        returns (observations (n, obs_dim), {})."""
        if isinstance(seed, int | np.integer):
            seed = [int(seed) + i for i in range(self.num_envs)]
        self._obs = self.batch.reset(seed)
        return self._obs.copy(), {}

    def step(self, actions):
        """One step of the n copies, actions (n, action_dim): observations (n, obs_dim),
        the posterior mean's reward (n,), terminated and truncated (n,) and the info above;
        the copies whose episode ended are reset (their random streams go on, as
        gymnasium's).
        ``ValueError`` for actions of another shape or a feature function that does not
        fit."""
        obs, reward, terminated, truncated, terms = self.batch.step(actions)
        features = []
        for i in range(self.num_envs):  # the feature function of FeatureReward, per copy
            info_i = {key: value[i] for key, value in terms.items()}
            phi = np.asarray(self.feature_fn(self._obs[i], actions[i], obs[i], reward[i],
                                             info_i), dtype=float)
            if phi.ndim != 1 or (self.k is not None and phi.size != self.k) or not np.all(
                    np.isfinite(phi)):
                raise ValueError(f"the feature function must return a finite vector of "
                                 f"{self.k} numbers, got {phi!r}")
            features.append(phi)
        features = np.stack(features)
        info = dict(terms, features=features, true_reward=reward)
        # copy by copy, as FeatureReward's ``phi @ w``: the batched (n, k) @ (k,) is
        # another BLAS kernel, whose last bit differed on an AMD EPYC machine
        shaped = (np.array([phi @ self.mean_weights for phi in features])
                  if self.mean_weights is not None else np.zeros(self.num_envs))
        done = terminated | truncated
        if done.any():
            info["final_obs"] = np.empty(self.num_envs, dtype=object)
            for i in np.flatnonzero(done):
                info["final_obs"][i] = obs[i].copy()
            info["final_info"] = dict(info)
            obs = self.batch.reset(only=np.flatnonzero(done))  # rng continues, as gym's
        self._obs = obs
        return obs.copy(), shaped, terminated, truncated, info

    def close(self, **kwargs):
        """Let the copies go."""
        self.batch = None
