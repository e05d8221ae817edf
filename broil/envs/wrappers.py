"""Posterior rewards on gymnasium environments: features per step, true reward kept apart.

The ``FeatureReward`` wrapper computes ``phi`` each step from a feature function
(``broil.envs.posteriors``) and puts it in ``info["features"]``, and keeps the
environment's own reward in ``info["true_reward"]`` ("true return as determined by the
environment"); the reward it returns is the posterior mean reward ``phi . w_bar`` (useful
for plain RL baselines), never used by BROIL itself.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from broil._validation import plain
from broil.envs.posteriors import FeatureFn, feature_function_name
from broil.posterior import RewardPosterior


class FeatureReward(gym.Wrapper):
    """Expose per-step features ``phi(s, a)`` in ``info["features"]``.

    ``info["true_reward"]`` is the wrapped environment's reward; the returned reward is
    ``phi . mean_weights`` of the posterior (or 0 when no posterior is given). ``phi`` is
    ``feature_fn(obs, action, next_obs, reward, info)``, a finite (k,) vector.
    """

    def __init__(self, env: gym.Env, feature_fn: FeatureFn,
                 posterior: RewardPosterior | None = None, name: str | None = None):
        super().__init__(env)
        self.feature_fn = feature_fn
        self.mean_weights = None if posterior is None else posterior.mean_weights
        self.name = name  # the posterior's, for messages
        self._obs = None

    def _features_of(self) -> str:
        fn = feature_function_name(self.feature_fn) or getattr(
            self.feature_fn, "__name__", type(self.feature_fn).__name__)
        return (f"posterior {self.name!r} (feature function {fn!r})" if self.name
                else f"feature function {fn!r}")

    def _env_name(self) -> str:
        spec = getattr(self.env, "spec", None)
        return spec.id if spec is not None else type(self.env.unwrapped).__name__

    def reset(self, **kwargs):
        """The wrapped environment's reset (the observation is kept for the next step's
        features)."""
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action):
        """The wrapped environment's step, with ``info["features"]`` (k,) and
        ``info["true_reward"]`` added. ``ValueError`` (naming the posterior, its feature
        function and the environment) when the feature function does not fit the
        environment or returns anything but a finite 1-D vector of the posterior's k."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        try:
            phi = np.asarray(self.feature_fn(self._obs, action, obs, reward, info),
                             dtype=float)
        except KeyError as exc:  # e.g. info["phi"] of PointBot, asked of CartPole
            raise ValueError(
                f"{self._features_of()} needs info[{plain(exc.args[0])!r}], which environment "
                f"{self._env_name()} does not provide: use a posterior made for this "
                "environment") from exc
        except (IndexError, TypeError) as exc:
            raise ValueError(f"{self._features_of()} does not fit environment "
                             f"{self._env_name()}: {exc}") from exc
        if phi.ndim != 1 or not np.all(np.isfinite(phi)):
            raise ValueError(f"{self._features_of()} must return a finite 1-D vector, got "
                             f"{plain(phi)} on environment {self._env_name()}")
        if self.mean_weights is not None and phi.shape != self.mean_weights.shape:
            raise ValueError(f"{self._features_of()} gives {phi.size} features on "
                             f"environment {self._env_name()}, the posterior's weights have "
                             f"{self.mean_weights.size}")
        self._obs = obs
        info = dict(info, features=phi, true_reward=float(reward))
        shaped = 0.0 if self.mean_weights is None else float(phi @ self.mean_weights)
        return obs, shaped, terminated, truncated, info
