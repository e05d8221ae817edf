"""Pieces shared by BROIL reward-to-go, VPG and PPO: networks, GAE, the BROIL advantage.

Shapes: T time steps, E parallel environments, k features, m posterior samples.

Because every posterior reward is linear in the same features, ``r_i = phi . w_i``, the
BROIL advantage ``sum_i c_i A_i(s, a)`` equals ``A_phi(s, a) . w_bar`` with
``w_bar = W^T c``, where ``A_phi`` is the GAE of the feature stream computed with a critic
that predicts the k discounted feature sums (successor features). One critic, one GAE of
k channels: the cost of an update does not depend on m; only ``psi = W mu`` (m x k per
epoch) does.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical, Normal

from broil.posterior import RewardPosterior
from broil.risk import broil_weights, summary


# ----------------------------------------------------------------- networks
def mlp(sizes, activation=nn.Tanh, output_activation=nn.Identity) -> nn.Sequential:
    """A multilayer perceptron with layer widths ``sizes`` (input, hidden..., output):
    maps (..., sizes[0]) to (..., sizes[-1]); ``activation`` after every hidden layer,
    ``output_activation`` after the last."""
    layers = []
    for i in range(len(sizes) - 1):
        act = activation if i < len(sizes) - 2 else output_activation
        layers += [nn.Linear(sizes[i], sizes[i + 1]), act()]
    return nn.Sequential(*layers)


class ObservationNormalizer(nn.Module):
    """Running mean / variance of observations (buffers, so checkpoints carry them);
    ``forward`` standardises and clips to [-clip, clip]. ``update`` merges a batch
    (Chan et al.'s parallel variance)."""

    def __init__(self, obs_dim: int, clip: float = 10.0):
        super().__init__()
        self.register_buffer("mean", torch.zeros(obs_dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(obs_dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))
        self.clip = clip

    def update(self, obs) -> None:
        """Merge a batch of observations (..., obs_dim) into the running statistics."""
        x = torch.as_tensor(np.asarray(obs, dtype=float).reshape(-1, self.mean.numel()))
        n, batch_mean, batch_var = len(x), x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        self.var.copy_((self.var * self.count + batch_var * n
                        + delta ** 2 * self.count * n / total) / total)
        self.mean.copy_(self.mean + delta * n / total)
        self.count.copy_(total)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Standardised, clipped observations, the shape of ``obs`` (..., obs_dim)."""
        z = (obs - self.mean.to(obs.dtype)) / torch.sqrt(self.var.to(obs.dtype) + 1e-8)
        return torch.clamp(z, -self.clip, self.clip)


class CategoricalActor(nn.Module):
    """A softmax policy over ``n_actions`` discrete actions: an MLP from observations
    (..., obs_dim) to logits (..., n_actions), after the optional observation normaliser."""

    def __init__(self, obs_dim: int, n_actions: int, hidden=(64, 64), obs_norm=None):
        super().__init__()
        self.logits = mlp([obs_dim, *hidden, n_actions])
        self.obs_norm = obs_norm if obs_norm is not None else nn.Identity()

    def distribution(self, obs: torch.Tensor):
        """The action distribution at observations (..., obs_dim): batch shape (...)."""
        return Categorical(logits=self.logits(self.obs_norm(obs)), validate_args=False)

    def log_prob(self, dist, act: torch.Tensor) -> torch.Tensor:
        """log pi(act | obs) of integer actions (...,), shape (...)."""
        return dist.log_prob(act)


class GaussianActor(nn.Module):
    """Diagonal Gaussian policy with a state-independent log standard deviation."""

    def __init__(self, obs_dim: int, act_dim: int, hidden=(64, 64), obs_norm=None):
        super().__init__()
        self.mu = mlp([obs_dim, *hidden, act_dim])
        self.log_std = nn.Parameter(-0.5 * torch.ones(act_dim))
        self.obs_norm = obs_norm if obs_norm is not None else nn.Identity()

    def distribution(self, obs: torch.Tensor):
        """The action distribution at observations (..., obs_dim): a Normal of shape
        (..., act_dim)."""
        return Normal(self.mu(self.obs_norm(obs)), torch.exp(self.log_std),
                      validate_args=False)

    def log_prob(self, dist, act: torch.Tensor) -> torch.Tensor:
        """log pi(act | obs) of actions (..., act_dim), summed over dimensions: (...)."""
        return dist.log_prob(act).sum(axis=-1)


class SuccessorCritic(nn.Module):
    """psi(s): the k discounted feature sums from s, so V_i(s) = psi(s) . w_i for every i."""

    def __init__(self, obs_dim: int, k: int, hidden=(64, 64), obs_norm=None):
        super().__init__()
        self.net = mlp([obs_dim, *hidden, k])
        self.obs_norm = obs_norm if obs_norm is not None else nn.Identity()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """psi at observations (..., obs_dim): shape (..., k)."""
        return self.net(self.obs_norm(obs))


# ----------------------------------------------------------------- advantages
def feature_gae(features, values, next_values, terminated, done, gamma: float, lam: float):
    """GAE(lambda) of the feature stream, vectorised over environments and features.

    features (T, E, k): phi of step t; values (T, E, k): psi(s_t); next_values (T, E, k):
    psi of the state after step t (the true final state when an episode was truncated);
    terminated (T, E): the episode ended in a terminal state (no bootstrap); done (T, E):
    the episode ended for any reason (GAE does not run across it).
    Returns (advantages, returns), both (T, E, k); returns are the critic's targets.
    """
    not_terminal = (1.0 - terminated)[..., None]
    deltas = features + gamma * not_terminal * next_values - values
    carry = (1.0 - done)[..., None]
    adv = np.zeros_like(deltas)
    last = np.zeros_like(deltas[0])
    for t in range(len(deltas) - 1, -1, -1):
        last = deltas[t] + gamma * lam * carry[t] * last
        adv[t] = last
    return adv, adv + values


def reward_to_go(features, done, gamma: float):
    """Discounted feature reward-to-go within episodes, (T, E, k); no bootstrap."""
    rtg = np.zeros_like(features)
    last = np.zeros_like(features[0])
    carry = (1.0 - done)[..., None]
    for t in range(len(features) - 1, -1, -1):
        last = features[t] + gamma * carry[t] * last
        rtg[t] = last
    return rtg


ESTIMATORS = ("gae", "rtg")


def feature_advantages(batch: dict, gamma: float, gae_lambda: float = 0.97,
                       estimator: str = "gae"):
    """The advantage of every feature channel at every step, and the critic's targets.

    ``batch`` holds ``features`` (T, E, k) and ``done`` (T, E); for ``estimator="gae"``
    also ``values`` and ``next_values`` (T, E, k) and ``terminated`` (T, E), as
    ``feature_gae`` takes them. ``"gae"``: the feature GAE(``gae_lambda``) with the
    successor-feature critic; ``"rtg"``: the discounted feature reward-to-go (no critic).
    Returns ``(feature advantages (T, E, k), targets (T, E, k) or None for rtg)``.
    ``ValueError`` for an unknown ``estimator`` or a batch array that is missing or of the
    wrong shape.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    features = _batch_array(batch, "features", ndim=3)
    T, E, k = features.shape
    done = _batch_array(batch, "done", shape=(T, E))
    if estimator == "rtg":
        return reward_to_go(features, done, gamma), None
    values = _batch_array(batch, "values", shape=(T, E, k))
    next_values = _batch_array(batch, "next_values", shape=(T, E, k))
    terminated = _batch_array(batch, "terminated", shape=(T, E))
    return feature_gae(features, values, next_values, terminated, done, gamma, gae_lambda)


def broil_advantage(batch: dict, w_bar, gamma: float, gae_lambda: float = 0.97,
                    estimator: str = "gae", normalize: bool = True):
    """The BROIL advantage of every step of a batch, and the critic's targets.

    ``batch`` and ``estimator`` as for ``feature_advantages``; ``w_bar`` (k,) is ``W^T c``
    for the BROIL weights c. The feature advantage is projected on ``w_bar``, which equals
    ``sum_i c_i A_i`` (Eq. 13 with the exact weights of docs/design.md) because each A_i is the
    same linear function of its reward ``phi . w_i``.

    Returns ``(advantages (T, E), targets)``: advantages standardised over the batch when
    ``normalize``; targets (T, E, k) are the critic's regression targets (None for rtg).
    ``ValueError`` when ``w_bar`` is not (k,), or as ``feature_advantages``.
    """
    w_bar = np.asarray(w_bar, dtype=float)
    k = _batch_array(batch, "features", ndim=3).shape[-1]
    if w_bar.shape != (k,):
        raise ValueError(f"w_bar must have shape ({k},) (the k features), got {w_bar.shape}")
    feature_adv, targets = feature_advantages(batch, gamma, gae_lambda, estimator)
    adv = feature_adv @ w_bar
    return (standardize(adv) if normalize else adv), targets


def standardize(adv: np.ndarray) -> np.ndarray:
    """``(adv - mean) / (std + 1e-8)`` over the whole batch, any shape."""
    return (adv - adv.mean()) / (adv.std() + 1e-8)


def surrogate_feature_change(ratio, feature_adv, step_discount, n_episodes: int) -> np.ndarray:
    """The first-order change of the expected discounted feature sums mu when the policy
    that collected a batch moves to one whose probability ratios on its steps are
    ``ratio``: ``sum_t gamma^t (ratio_t - 1) A_phi(s_t, a_t) / n_episodes``, the
    performance-difference lemma with the old policy's states (Kakade and Langford 2002;
    TRPO's surrogate, per feature; the -1 is a zero-mean control variate).

    ratio (N,), feature_adv (N, k), step_discount (N,): gamma^t of each step's time t in
    its episode; ``n_episodes``: the episodes the batch's mu averages. Returns (k,).
    """
    weight = np.asarray(step_discount, float) * (np.asarray(ratio, float) - 1.0)
    return weight @ np.asarray(feature_adv, float) / n_episodes


def surrogate_step_weights(stats: dict, delta_mu, posterior: RewardPosterior, alpha: float,
                           lam: float) -> dict:
    """``broil_step_weights`` at the surrogate returns ``psi + W delta_mu`` of a policy
    that moved by ``delta_mu`` (k,) (``surrogate_feature_change``) from the one whose
    batch gave ``stats``: ``psi`` (m,), the BROIL weights c (m,) and ``w_bar`` (k,)."""
    psi = stats["psi"] + posterior.returns(delta_mu)
    c = broil_weights(psi, posterior.probs, alpha, lam)
    return {"psi": psi, "c": c, "w_bar": posterior.weights.T @ c}


def _batch_array(batch: dict, key: str, ndim: int | None = None, shape=None) -> np.ndarray:
    if key not in batch:
        raise ValueError(f"batch has no {key!r}")
    arr = np.asarray(batch[key], dtype=float)
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"batch[{key!r}] must have {ndim} dimensions, got shape {arr.shape}")
    if shape is not None and arr.shape != shape:
        raise ValueError(f"batch[{key!r}] must have shape {shape}, got {arr.shape}")
    return arr


def broil_step_weights(episode_features, posterior: RewardPosterior, alpha: float,
                       lam: float) -> dict:
    """Per-epoch BROIL statistics from the episodes of the batch (Eq. 8).

    episode_features (n_episodes, k): discounted feature sums of each episode. Returns psi
    (m,) (the estimated return under each hypothesis), the exact BROIL weights c (m,) from
    ``broil.risk``, ``w_bar = W^T c`` (k,), and ``broil.risk.summary`` of psi (expected
    return, CVaR, VaR, objective; of discounted returns).
    """
    mu = np.mean(np.asarray(episode_features, float), axis=0)
    psi = posterior.returns(mu)
    c = broil_weights(psi, posterior.probs, alpha, lam)
    return {"psi": psi, "c": c, "w_bar": posterior.weights.T @ c,
            **summary(psi, posterior.probs, alpha, lam)}


def ppo_policy_loss(logp, logp_old, advantages, clip_ratio: float):
    """The clipped surrogate (to minimise) and the approximate KL, as in Spinning Up.

    ``logp``, ``logp_old`` and ``advantages`` are tensors of one shape (N,), one entry per
    step; both results are scalars."""
    ratio = torch.exp(logp - logp_old)
    clipped = torch.clamp(ratio, 1 - clip_ratio, 1 + clip_ratio) * advantages
    loss = -torch.min(ratio * advantages, clipped).mean()
    approx_kl = (logp_old - logp).mean()
    return loss, approx_kl
