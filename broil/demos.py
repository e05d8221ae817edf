"""Ranked demonstrations without a reward: noise injection (D-REX), or the user's own.

D-REX (Brown, Goo and Niekum 2019) ranks demonstrations without asking anyone: a policy
that does the task is rolled out with more and more noise, and a noisier roll-out is
assumed worse. Here the noise is epsilon-greedy, as D-REX's MuJoCo experiments: at each
step, with probability ``noise`` the action is drawn uniformly from the action box, else
it is the policy's. Trajectories are ranked by their noise level only; their true return
is kept for evaluation and never used to rank.

T-REX (Brown et al. 2019) ranked the snapshots of a learning agent instead; by training
time alone (a later snapshot is assumed better) that needs no reward either:
``checkpoint_demos``. Noise ranks many features at once (a noisy roll-out is also
jerkier), training time mostly speed; docs/learned.md measures both.

A ``Demonstrations`` set holds, per trajectory ``i`` of ``T_i`` steps, the observations
``(T_i + 1, d)`` (reset observation first), the actions ``(T_i, a)``, the noise level and
the true return (NaN where unknown), and the preferences ``(n_pairs, 2)`` of (worse,
better) indices. ``save`` / ``load`` use one ``.npz`` layout, also the way to bring your
own trajectories (``load`` documents it).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from broil._validation import as_finite_array, check_int
from broil.brex import check_preferences
from broil.choices import NOISE_LEVELS
from broil.io import read_npz, reading, save_npz

__all__ = ["Demonstrations", "NOISE_LEVELS", "preferences_by_noise", "noise_injection",
           "checkpoint_demos"]


@dataclass
class Demonstrations:
    """Trajectories and the preferences between them.

    ``observations[i]`` (T_i + 1, d), ``actions[i]`` (T_i, a), ``noise`` (n,) and
    ``true_returns`` (n,) (NaN where unknown), ``preferences`` (n_pairs, 2) of (worse,
    better) indices. ``ValueError`` when the shapes do not fit together or a preference is
    not a pair of distinct in-range indices.
    """

    observations: list[np.ndarray]
    actions: list[np.ndarray]
    noise: np.ndarray
    true_returns: np.ndarray
    preferences: np.ndarray

    def __post_init__(self):
        n = len(self.observations)
        if n < 2 or len(self.actions) != n:
            raise ValueError(f"demonstrations need at least 2 trajectories with one action "
                             f"sequence each, got {n} observation and {len(self.actions)} "
                             "action sequences")
        obs = [as_finite_array(o, f"observations[{i}]", ndim=2)
               for i, o in enumerate(self.observations)]
        acts = [as_finite_array(a, f"actions[{i}]", ndim=2) for i, a in enumerate(self.actions)]
        for i, (o, a) in enumerate(zip(obs, acts, strict=True)):
            if len(o) != len(a) + 1 or len(a) == 0:
                raise ValueError(f"trajectory {i} has {len(o)} observations and {len(a)} "
                                 "actions: need T + 1 observations for T >= 1 actions")
        if len({o.shape[1] for o in obs}) != 1 or len({a.shape[1] for a in acts}) != 1:
            raise ValueError("every trajectory must have the same observation and action size")
        self.observations, self.actions = obs, acts
        self.noise = np.asarray(self.noise, dtype=float).reshape(n)
        self.true_returns = np.asarray(self.true_returns, dtype=float).reshape(n)
        self.preferences = check_preferences(self.preferences, n)

    @property
    def n(self) -> int:
        """The number of trajectories."""
        return len(self.observations)

    @property
    def lengths(self) -> np.ndarray:
        """Steps T_i of each trajectory, shape (n,)."""
        return np.array([len(a) for a in self.actions])

    def subset(self, indices) -> Demonstrations:
        """The trajectories ``indices`` (in that order) with the preferences among them."""
        indices = [int(i) for i in indices]
        where = {old: new for new, old in enumerate(indices)}
        prefs = [(where[i], where[j]) for i, j in self.preferences if i in where and j in where]
        return Demonstrations([self.observations[i] for i in indices],
                              [self.actions[i] for i in indices], self.noise[indices],
                              self.true_returns[indices], np.array(prefs, dtype=np.int64))

    def join(self, other: Demonstrations, cross_preferences=()) -> Demonstrations:
        """This set followed by ``other`` (its indices shifted by ``self.n``), with both
        sets' preferences and ``cross_preferences`` (n_pairs, 2) of (worse, better)
        indices into the joined set. ``ValueError`` for a bad cross preference."""
        prefs = [self.preferences, other.preferences + self.n]
        if len(cross_preferences):
            prefs.append(check_preferences(cross_preferences, self.n + other.n))
        return Demonstrations(self.observations + other.observations,
                              self.actions + other.actions,
                              np.concatenate([self.noise, other.noise]),
                              np.concatenate([self.true_returns, other.true_returns]),
                              np.concatenate(prefs))

    def save(self, path):
        """Write the ``load`` layout atomically."""
        return save_npz(path, observations=np.concatenate(self.observations),
                        actions=np.concatenate(self.actions), lengths=self.lengths,
                        noise=self.noise, true_returns=self.true_returns,
                        preferences=self.preferences)

    @classmethod
    def load(cls, path) -> Demonstrations:
        """Read a demonstration set (``.npz``): ``observations`` (sum_i (T_i + 1), d),
        ``actions`` (sum_i T_i, a), ``lengths`` (n,) = T_i, and ``preferences`` (n_pairs,
        2) of (worse, better) indices, or instead of them ``noise`` (n,) (ranked by
        ``preferences_by_noise``); ``true_returns`` (n,) optional. ``ValueError`` naming
        ``path`` when it is missing, damaged or does not fit this layout."""
        with reading(path, "demonstration set (.npz)",
                     "write it with Demonstrations.save or the layout of Demonstrations.load"):
            data = read_npz(path, ("observations", "actions", "lengths"))
            with np.load(path) as archive:
                extra = {key: archive[key] for key in ("noise", "true_returns", "preferences")
                         if key in archive.files}
            lengths = np.asarray(data["lengths"])
            if lengths.ndim != 1 or np.any(lengths < 1) or np.any(lengths != np.round(lengths)):
                raise ValueError("lengths must be a 1-D array of positive integers")
            lengths = lengths.astype(np.int64)
            obs, acts = data["observations"], data["actions"]
            if len(obs) != int(np.sum(lengths + 1)) or len(acts) != int(np.sum(lengths)):
                raise ValueError(f"lengths sum to {int(lengths.sum())} steps: observations "
                                 f"needs {int(np.sum(lengths + 1))} rows (has {len(obs)}), "
                                 f"actions {int(lengths.sum())} (has {len(acts)})")
            obs_split = np.split(obs, np.cumsum(lengths + 1)[:-1])
            act_split = np.split(acts, np.cumsum(lengths)[:-1])
            n = len(lengths)
            noise = extra.get("noise", np.full(n, np.nan))
            if "preferences" in extra:
                prefs = extra["preferences"]
            elif "noise" in extra:
                prefs = preferences_by_noise(noise)
            else:
                raise ValueError("it has neither preferences nor noise levels to rank by")
            return cls(obs_split, act_split, noise, extra.get("true_returns", np.full(n, np.nan)),
                       prefs)


def preferences_by_noise(noise) -> np.ndarray:
    """Every pair of trajectories at different noise levels, the noisier one worse: shape
    (n_pairs, 2) of (worse, better) indices from ``noise`` (n,). ``ValueError`` when the
    noise levels are not finite or all equal (nothing to rank)."""
    noise = as_finite_array(noise, "noise", ndim=1)
    pairs = [(i, j) if noise[i] > noise[j] else (j, i)
             for i, j in itertools.combinations(range(len(noise)), 2) if noise[i] != noise[j]]
    if not pairs:
        raise ValueError("noise must hold at least two different levels to rank by")
    return np.array(pairs, dtype=np.int64)


def noise_injection(env_id: str, policy, noise_levels=NOISE_LEVELS, episodes_per_level: int = 5,
                    seed: int = 0, max_episode_steps: int | None = None,
                    progress: bool = False) -> Demonstrations:
    """Roll ``policy`` out with epsilon-greedy action noise at each of ``noise_levels``.

    ``policy(obs)`` maps observations (n, d) to actions (n, a) of the environment's
    (continuous, box) action space; all ``len(noise_levels) * episodes_per_level`` episodes
    advance together in one ``SyncVectorEnv``. Episode ``e`` starts from ``reset(seed=seed +
    e)``; the noise draws come from ``numpy.random.default_rng(seed)``. Ranked by
    ``preferences_by_noise``. ``ValueError`` when a noise level is not in [0, 1], there are
    fewer than two levels, the action space is not a box, or ``policy`` returns actions of
    the wrong shape.
    """
    levels = as_finite_array(noise_levels, "noise_levels", ndim=1)
    if len(set(levels.tolist())) < 2 or np.any((levels < 0) | (levels > 1)):
        raise ValueError(f"noise_levels must hold at least two different levels in [0, 1], "
                         f"got {levels.tolist()}")
    per_level = check_int(episodes_per_level, "episodes_per_level", minimum=1)
    seed = check_int(seed, "seed", minimum=0)
    noise = np.repeat(levels, per_level)
    observations, actions, rewards = _roll_out(env_id, policy, noise, seed, max_episode_steps,
                                               progress)
    return Demonstrations(observations, actions, noise, rewards, preferences_by_noise(noise))


def _roll_out(env_id, policy, noise, seed, max_episode_steps, progress):
    """One episode per entry of ``noise`` (n,), all in one vector environment, episode e
    from ``reset(seed=seed + e)``: observations, actions (lists of n arrays) and true
    returns (n,). Not ``pg``'s roll-out loops: ``broil`` does not import ``pg`` (the layers
    of docs/design.md), and a demonstrator is a plain function of observations."""
    n = len(noise)
    kwargs = {} if max_episode_steps is None else {"max_episode_steps": int(max_episode_steps)}
    envs = gym.vector.SyncVectorEnv([lambda: gym.make(env_id, **kwargs) for _ in range(n)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    space = envs.single_action_space
    if not isinstance(space, gym.spaces.Box):
        raise ValueError(f"noise injection needs a continuous (Box) action space, {env_id} "
                         f"has {space}")
    rng = np.random.default_rng(seed)
    obs, _ = envs.reset(seed=[seed + e for e in range(n)])
    observations, actions, rewards = [[o] for o in obs], [[] for _ in range(n)], np.zeros(n)
    running = np.ones(n, dtype=bool)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(desc=f"noise injection ({n} episodes)", unit="step")
    while running.any():
        act = np.asarray(policy(obs), dtype=np.float64)
        if act.shape != (n, *space.shape):
            raise ValueError(f"policy must map observations {obs.shape} to actions "
                             f"{(n, *space.shape)}, got {act.shape}")
        random = rng.uniform(space.low, space.high, size=act.shape)
        act = np.where((rng.random(n) < noise)[:, None], random, np.clip(act, space.low,
                                                                          space.high))
        next_obs, reward, terminated, truncated, info = envs.step(act)
        done = terminated | truncated
        for e in np.flatnonzero(running):
            actions[e].append(act[e])
            rewards[e] += reward[e]
            # at an episode's end SAME_STEP autoreset returns the next episode's first
            # observation; the true last one is in info["final_obs"]
            observations[e].append(info["final_obs"][e] if done[e] else next_obs[e])
        running &= ~done
        obs = next_obs
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    envs.close()
    return [np.array(o) for o in observations], [np.array(a) for a in actions], rewards


def checkpoint_demos(env_id: str, policies, episodes: int = 5, seed: int = 0,
                     max_episode_steps: int | None = None,
                     progress: bool = False) -> Demonstrations:
    """Roll out each of ``policies`` (snapshots of one learner, earliest first; each maps
    observations (n, d) to actions (n, a)) for ``episodes`` episodes without noise; a later
    snapshot's episode is preferred to every earlier snapshot's (training time, not
    return, ranks them). ``noise`` is NaN for these trajectories. ``ValueError`` for fewer
    than two policies (or as ``noise_injection``)."""
    policies = list(policies)
    if len(policies) < 2:
        raise ValueError(f"policies must hold at least two snapshots to rank, got "
                         f"{len(policies)}")
    episodes = check_int(episodes, "episodes", minimum=1)
    seed = check_int(seed, "seed", minimum=0)
    observations, actions, returns = [], [], []
    for i, policy in enumerate(policies):  # snapshot i's episodes from seeds seed + 1000 i
        o, a, r = _roll_out(env_id, policy, np.zeros(episodes), seed + 1000 * i,
                            max_episode_steps, progress)
        observations += o
        actions += a
        returns.append(r)
    order = np.repeat(np.arange(len(policies)), episodes)  # the snapshot of each episode
    prefs = np.array([(i, j) for i in range(len(order)) for j in range(len(order))
                      if order[i] < order[j]], dtype=np.int64)
    return Demonstrations(observations, actions, np.full(len(order), np.nan),
                          np.concatenate(returns), prefs)
