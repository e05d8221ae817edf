"""Running a policy: the one roll-out loop for evaluation, reports and figures.

``run_episodes`` plays any policy with a ``distribution(obs)`` method (the actors of
``pg.core``, or ``TabularPolicy`` for an (S, A) table on ``TabularGymEnv``) in a
``FeatureReward`` environment, seeded: the same seed gives the same episodes, action sampling
included (drawn from a forked torch generator, so the caller's random state is untouched).
``evaluate`` reopens a run directory (``pg.trainer.load_run``) and summarises its
episodes: the true return and, under the run's own posterior, the expected return, CVaR,
VaR and objective of the undiscounted (``episode_*``) and the discounted
(``discounted_*``, what training optimises) feature sums.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import torch
from torch.distributions import Categorical

from broil.envs.posteriors import PosteriorSpec
from broil.posterior import RewardPosterior
from broil.risk import summary
from pg.core import CategoricalActor
from pg.threads import DEFAULT_THREADS, check_threads, torch_threads
from pg.trainer import load_run, make_feature_env


class TabularPolicy:
    """An (S, A) table of action probabilities as a policy on one-hot observations.

    ``ValueError`` unless ``table`` is 2-D with non-negative rows that sum to 1."""

    def __init__(self, table):
        table = np.asarray(table, dtype=float)
        if table.ndim != 2 or np.any(table < 0) or not np.allclose(table.sum(axis=1), 1.0):
            raise ValueError(f"table must be (S, A) rows of probabilities, got shape "
                             f"{table.shape}")
        self.probs = torch.as_tensor(table, dtype=torch.float64)

    def distribution(self, obs: torch.Tensor) -> Categorical:
        """The action distribution at one-hot observations (..., S): probabilities
        (..., A)."""
        return Categorical(probs=obs.to(torch.float64) @ self.probs, validate_args=False)


def _action(actor, dist, deterministic: bool) -> np.ndarray:
    if not deterministic:
        return dist.sample().numpy()
    if isinstance(actor, CategoricalActor | TabularPolicy):
        return dist.probs.argmax(-1).numpy()
    return dist.mean.numpy()


def run_episodes(actor, env: gym.Env, episodes: int, seed: int = 12345, gamma: float = 1.0,
                 deterministic: bool = False, record_obs: bool = False,
                 record_info: tuple[str, ...] = (), record_steps: bool = False) -> list[dict]:
    """Play ``episodes`` episodes; episode ``i`` starts from ``env.reset(seed=seed + i)``.

    Box actions are clipped to the action space.

    Parameters
    ----------
    actor : torch.nn.Module
        A policy with ``distribution(obs)`` (``pg.trainer.load_policy``'s actor, a
        ``TabularPolicy``).
    env : gymnasium.Env
        Puts the step's features in ``info["features"]`` and the environment's reward in
        ``info["true_reward"]`` (``broil.envs.wrappers.FeatureReward``).
    episodes : int
        Episodes to play, >= 1.
    seed : int
        The first episode's reset seed (and torch's, for the actions).
    gamma : float
        The discount of ``discounted_features``.
    deterministic : bool
        Take the most likely action (the mean of a Gaussian).
    record_obs : bool
        Keep each episode's observations.
    record_info : tuple of str
        Keys of ``info`` to keep, at the reset and after every step.
    record_steps : bool
        Keep each step's features, true reward, observation and action (what a segment of
        the episode sums, and what an encoder refitted on it reads).

    Returns
    -------
    list of dict
        Per episode: ``true_return`` (undiscounted), ``features`` (k,) the undiscounted and
        ``discounted_features`` (k,) the ``gamma``-discounted feature sums, ``length``;
        ``observations`` (T, obs_dim) with ``record_obs``; for each key of
        ``record_info``, its values (T + 1); with ``record_steps``, ``step_features``
        (T, k), ``step_true_rewards`` (T,), ``step_observations`` (T + 1, obs_dim) (the
        reset's and every step's) and ``step_actions`` (T, act_dim) (as taken, clipped).

    Raises
    ------
    ValueError
        When ``episodes`` < 1.
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    box = isinstance(env.action_space, gym.spaces.Box)
    out = []
    with torch.no_grad(), torch.random.fork_rng():
        torch.manual_seed(seed)
        for ep in range(int(episodes)):
            obs, info = env.reset(seed=seed + ep)
            recorded = {key: [info[key]] for key in record_info}
            features, discounted, discount = 0.0, 0.0, 1.0
            true_return, length, observations, done = 0.0, 0, [], False
            step_features, step_rewards, step_obs, step_actions = [], [], [obs], []
            while not done:
                dist = actor.distribution(torch.as_tensor(obs, dtype=torch.float32))
                act = _action(actor, dist, deterministic)
                if box:
                    act = np.clip(act, env.action_space.low, env.action_space.high)
                obs, _, terminated, truncated, info = env.step(act)
                features = features + info["features"]
                discounted = discounted + discount * info["features"]
                discount *= gamma
                true_return += info["true_reward"]
                length += 1
                if record_obs:
                    observations.append(obs)
                if record_steps:
                    step_features.append(info["features"])
                    step_rewards.append(info["true_reward"])
                    step_obs.append(obs)
                    step_actions.append(act)
                for key in record_info:
                    recorded[key].append(info[key])
                done = terminated or truncated
            episode = {"true_return": float(true_return), "features": np.asarray(features),
                       "discounted_features": np.asarray(discounted), "length": length}
            if record_obs:
                episode["observations"] = np.asarray(observations)
            if record_steps:
                episode["step_features"] = np.asarray(step_features, dtype=float)
                episode["step_true_rewards"] = np.asarray(step_rewards, dtype=float)
                episode["step_observations"] = np.asarray(step_obs, dtype=float).reshape(
                    length + 1, -1)
                episode["step_actions"] = np.asarray(step_actions, dtype=float).reshape(
                    length, -1)
            out.append(episode | {key: np.asarray(v) for key, v in recorded.items()})
    return out


def summarize_episodes(episodes: list[dict], posterior: RewardPosterior, alpha: float,
                       lam: float, risk: str = "cvar", beta: float = 1.0) -> dict:
    """The report of a policy from its episodes: true return (mean, std) and the
    ``broil.risk.summary`` of the posterior returns of the mean undiscounted
    (``episode_*``) and discounted (``discounted_*``) feature sums, with those returns
    (``episode_psi``, ``discounted_psi``, shape (m,))."""
    true_returns = np.array([e["true_return"] for e in episodes])
    out = {"episodes": len(episodes), "alpha": alpha, "lam": lam,
           "true_return": float(true_returns.mean()),
           "true_return_std": float(true_returns.std())}
    for kind, key in (("episode", "features"), ("discounted", "discounted_features")):
        psi = posterior.returns(np.mean([e[key] for e in episodes], axis=0))
        out |= {f"{kind}_{name}": value
                for name, value in summary(psi, posterior.probs, alpha, lam, risk,
                                           beta).items()}
        out[f"{kind}_psi"] = psi
    return out


def run_policy(path, episodes: int = 20, seed: int = 12345, spec: PosteriorSpec | None = None,
               env_fn=None, env_id: str | None = None, deterministic: bool = False,
               record_obs: bool = False, record_info: tuple[str, ...] = (),
               threads: int | None = DEFAULT_THREADS, record_steps: bool = False):
    """``run_episodes`` of the policy saved in ``path``, in its own environment with its own
    posterior.

    Parameters
    ----------
    path : path
        A run directory or a ``policy.pt``.
    episodes : int
        Episodes to play, >= 1.
    seed : int
        The first episode's reset seed.
    spec : PosteriorSpec or None
        The posterior to use instead of the run's.
    env_fn : callable or None
        Builds the environment instead of the run's.
    env_id : str or None
        A gymnasium id to play instead of the run's environment.
    deterministic : bool
        Take the most likely action, as ``run_episodes``.
    record_obs : bool
        Keep each episode's observations, as ``run_episodes``.
    record_info : tuple of str
        Keys of ``info`` to keep, as ``run_episodes``.
    threads : int or None
        Torch threads (``pg.threads``; None: as set).
    record_steps : bool
        Keep each step's features, true reward, observation and action, as
        ``run_episodes``.

    Returns
    -------
    tuple
        ``(episodes, config, spec)``: ``run_episodes``'s list, the run's ``Config`` and the
        ``PosteriorSpec`` used.

    Raises
    ------
    ValueError
        When ``threads`` is not a positive integer or None, or the run cannot be loaded
        (``load_run``: missing, damaged, or its feature function not registered).
    """
    check_threads(threads)
    actor, config, spec = load_run(path, spec)
    env_config = config if env_id is None else dataclasses.replace(config, env=env_id)
    env = make_feature_env(env_config, spec, env_fn)
    try:
        with torch_threads(threads):
            eps = run_episodes(actor, env, episodes, seed=seed, gamma=config.gamma,
                               deterministic=deterministic, record_obs=record_obs,
                               record_info=record_info, record_steps=record_steps)
    finally:
        env.close()
    return eps, config, spec


def evaluate(path, episodes: int = 20, seed: int = 12345, spec: PosteriorSpec | None = None,
             env_fn=None, deterministic: bool = False, record_obs: bool = False,
             threads: int | None = DEFAULT_THREADS) -> dict:
    """Run a saved policy for ``episodes`` seeded episodes and summarise them at the run's
    alpha and lam.

    Parameters
    ----------
    path : path
        A run directory (its ``policy.pt``) or the policy file itself.
    episodes : int
        Episodes to run, seeded from ``seed``.
    seed : int
        Episode i starts from ``env.reset(seed=seed + i)``.
    spec : PosteriorSpec or None
        The posterior to score them under (default: the run's own).
    env_fn : callable or None
        Makes one environment instead of ``gym.make(config.env)``.
    deterministic : bool
        Act by the mean (or most likely) action instead of sampling.
    record_obs : bool
        Also return every observation.
    threads : int or None
        torch threads (``pg.threads``).

    Returns
    -------
    dict
        ``summarize_episodes``'s: ``true_return`` (and its ``_std``), the posterior's
        ``episode_expected_return``, ``episode_cvar``, ``episode_var`` and
        ``episode_objective`` of the undiscounted episode sums, ``discounted_expected_return``
        and ``discounted_cvar`` of the discounted ones, ``episodes``, ``alpha``, ``lam``;
        with ``record_obs`` also ``observations`` (total steps, obs_dim).

    Raises
    ------
    ValueError
        As ``load_policy``: no policy at ``path``, a damaged or foreign file.
    """
    eps, config, spec = run_policy(path, episodes, seed, spec, env_fn,
                                   deterministic=deterministic, record_obs=record_obs,
                                   threads=threads)
    out = summarize_episodes(eps, spec.posterior, config.alpha, config.lam, config.risk,
                             config.beta)
    if record_obs:
        out["observations"] = np.concatenate([e["observations"] for e in eps])
    return out
