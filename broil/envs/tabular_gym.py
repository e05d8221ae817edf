"""A gymnasium view of a ``TabularMDP``: one-hot observations, discrete actions.

Each step's features ``phi(s, a)`` are returned in ``info["phi"]`` (the feature function of
``tabular_posterior_spec``, ``info_phi_features``, reads them), so the same ``FeatureReward``
wrapper and the same policy-gradient code as on any gymnasium environment apply. Entering
an absorbing state whose features are all zero terminates the episode (nothing more can be
earned); otherwise the episode is truncated after ``horizon`` steps.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from broil.envs.posteriors import PosteriorSpec, info_phi_features
from broil.mdp import TabularMDP
from broil.posterior import RewardPosterior


def terminal_states(mdp: TabularMDP) -> np.ndarray:
    """(S,) bool: absorbing states (every action stays, with probability 1) whose features
    are zero. Entering one ends an episode: nothing more can be earned there."""
    S, A = mdp.n_states, mdp.n_actions
    rows = np.arange(S * A)
    stay = np.asarray(mdp.transition_matrix[rows, rows // A]).reshape(S, A)
    return np.all(np.isclose(stay, 1.0), axis=1) & np.all(mdp.features == 0, axis=(1, 2))


class TabularGymEnv(gym.Env):
    """One ``TabularMDP`` as a gymnasium environment: observations (S,) one-hot float32,
    ``Discrete(A)`` actions, reward 0 (the posterior's reward comes from ``info["phi"]``,
    the step's features (k,), through ``FeatureReward``); an episode ends on entering a
    terminal state (``terminal_states``) and is truncated after ``horizon`` steps.
    ``ValueError`` when ``horizon`` < 1."""

    metadata = {"render_modes": []}

    def __init__(self, mdp: TabularMDP, horizon: int = 1000):
        if horizon < 1:
            raise ValueError(f"horizon must be at least 1, got {horizon}")
        self.mdp, self.horizon = mdp, int(horizon)
        self.observation_space = gym.spaces.Box(0.0, 1.0, (mdp.n_states,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(mdp.n_actions)
        self._terminal = terminal_states(mdp)
        T = mdp.transition_matrix
        # per (s, a): the successor states and their cumulative probabilities
        self._next = [(T.indices[T.indptr[r]:T.indptr[r + 1]],
                       np.cumsum(T.data[T.indptr[r]:T.indptr[r + 1]]))
                      for r in range(T.shape[0])]
        self._state, self._t = 0, 0

    def _obs(self) -> np.ndarray:
        obs = np.zeros(self.mdp.n_states, dtype=np.float32)
        obs[self._state] = 1.0
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._state = int(self.np_random.choice(self.mdp.n_states, p=self.mdp.initial))
        self._t = 0
        return self._obs(), {"state": self._state}

    def step(self, action):
        s, a = self._state, int(action)
        phi = self.mdp.features[s, a]
        states, cum = self._next[s * self.mdp.n_actions + a]
        pick = np.searchsorted(cum, self.np_random.random() * cum[-1], side="right")
        self._state = int(states[min(pick, len(states) - 1)])
        self._t += 1
        terminated = bool(self._terminal[self._state])
        truncated = not terminated and self._t >= self.horizon
        return self._obs(), 0.0, terminated, truncated, {"phi": phi.copy(),
                                                         "state": self._state}


class TransitionSampler:
    """Successor states of many (state, action) pairs at once, drawn from ``mdp``'s sparse
    transitions by one ``searchsorted``: the vectorised core of tabular roll-outs.

    Row ``r = s * A + a`` of the transition matrix holds P(. | s, a); its cumulative sums,
    offset by r, form one increasing array, so ``r + u`` (u uniform in [0, 1)) falls in
    row r's segment at the entry of the sampled successor.
    """

    def __init__(self, mdp: TabularMDP):
        T = mdp.transition_matrix.tocsr()
        self.mdp, self.n_actions = mdp, mdp.n_actions
        counts = np.diff(T.indptr)
        total = np.cumsum(T.data)
        before = np.repeat(np.concatenate([[0.0], total])[T.indptr[:-1]], counts)
        row_sums = np.repeat(np.add.reduceat(T.data, T.indptr[:-1]), counts)
        # row + P(successor <= this entry | row); the last entry of row r is exactly r + 1
        self._keys = np.repeat(np.arange(T.shape[0]), counts) + (total - before) / row_sums
        self._indices, self._row_end = T.indices, T.indptr[1:] - 1
        self._initial_cum = np.cumsum(mdp.initial)

    def initial(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n,) start states drawn from ``mdp.initial``."""
        pick = np.searchsorted(self._initial_cum, rng.random(n) * self._initial_cum[-1],
                               side="right")
        return np.minimum(pick, self.mdp.n_states - 1)

    def step(self, states: np.ndarray, actions: np.ndarray,
             rng: np.random.Generator) -> np.ndarray:
        """(n,) successor states of the pairs ``(states[i], actions[i])``."""
        rows = states * self.n_actions + actions
        entry = np.searchsorted(self._keys, rows + rng.random(len(rows)), side="right")
        return self._indices[np.minimum(entry, self._row_end[rows])]


class TabularVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` copies of ``TabularGymEnv`` stepped together as numpy arrays.

    The same episodes in distribution as a ``SyncVectorEnv`` of ``FeatureReward``-wrapped
    ``TabularGymEnv`` (one-hot observations, termination on entering a terminal state,
    truncation after ``horizon`` steps, same-step autoreset), without gymnasium's per-step
    Python loop: ``info["features"]`` (E, k) holds each step's phi(s, a) and
    ``info["true_reward"]`` zeros, as the wrapper puts them, and an environment that ended
    reports its last observation in ``info["final_obs"]`` and its step in
    ``info["final_info"]``. ``reset(seed=...)`` seeds one generator for all copies (a list
    of seeds, as ``pg.train`` passes, is one seed sequence). Observations are (E, S), actions
    (E,). ``ValueError`` when ``num_envs`` or ``horizon`` is below 1.
    """

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}
    # every observation is a row of the identity: a policy may be a table over states
    one_hot_observations = True

    def __init__(self, mdp: TabularMDP, num_envs: int, horizon: int = 1000):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        if int(horizon) < 1:
            raise ValueError(f"horizon must be at least 1, got {horizon}")
        self.mdp, self.num_envs, self.horizon = mdp, int(num_envs), int(horizon)
        self.single_observation_space = gym.spaces.Box(0.0, 1.0, (mdp.n_states,),
                                                       dtype=np.float32)
        self.single_action_space = gym.spaces.Discrete(mdp.n_actions)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space,
                                                              self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space,
                                                         self.num_envs)
        self._sampler, self._terminal = TransitionSampler(mdp), terminal_states(mdp)
        # phi of row s * A + a: one gather per step instead of a 2-d fancy index
        self._features = mdp.features.reshape(mdp.n_states * mdp.n_actions, mdp.k)
        self._rows = np.arange(self.num_envs)
        self._rng = np.random.default_rng()
        self._state = np.zeros(self.num_envs, dtype=np.int64)
        self._t = np.zeros(self.num_envs, dtype=np.int64)

    def _one_hot(self, states) -> np.ndarray:
        obs = np.zeros((len(states), self.mdp.n_states), dtype=np.float32)
        obs[self._rows, states] = 1.0
        return obs

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._state = self._sampler.initial(self.num_envs, self._rng)
        self._t[:] = 0
        return self._one_hot(self._state), {"state": self._state.copy()}

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        phi = self._features[self._state * self.mdp.n_actions + actions]
        state = self._sampler.step(self._state, actions, self._rng)
        self._t += 1
        terminated = self._terminal[state]
        truncated = ~terminated & (self._t >= self.horizon)
        done = terminated | truncated
        final_obs = self._one_hot(state)
        obs = final_obs.copy()
        if done.any():  # same-step autoreset
            state = state.copy()
            state[done] = self._sampler.initial(int(done.sum()), self._rng)
            self._t[done] = 0
            obs[done] = 0.0
            obs[self._rows[done], state[done]] = 1.0
        self._state = state
        step_info = {"features": phi, "true_reward": np.zeros(self.num_envs)}
        info = dict(step_info, state=state.copy(), final_obs=final_obs,
                    final_info=step_info, _final_obs=done, _final_info=done)
        return obs, np.zeros(self.num_envs), terminated, truncated, info


def tabular_posterior_spec(posterior: RewardPosterior) -> PosteriorSpec:
    """A ``PosteriorSpec`` whose feature function reads ``info["phi"]`` of the tabular env."""
    return PosteriorSpec(name="tabular", feature_fn=info_phi_features,
                         posterior=posterior,
                         feature_names=tuple(f"phi{i}" for i in range(posterior.k)))
