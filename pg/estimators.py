"""What the training loop asks of an estimator: the plug-in interface of ``pg.train``.

Each epoch ``pg.trainer`` rolls out the K agents, then calls its estimator:

1. ``returns(batch, agents)``: per agent, psi (m,), the return under each hypothesis, and
   the BROIL weights c and ``w_bar = W^T c`` (``pg.core.broil_step_weights``' dict);
2. ``objective(batch, steps, stats, agents)``: a ``PolicyObjective``, the policy loss the loop
   steps on (once for VPG and reward-to-go, up to ``train_pi_iters`` times for PPO) and
   the successor-feature critic's targets;
3. ``after_update(agents, epoch)`` once the policy and critic moved; ``finish(agents)``
   after the last epoch.

``Estimator`` is the general one: psi from the batch's episodes (Eq. 8), the sampled
action's advantage (feature GAE with the learned critic, or the feature reward-to-go), and
optionally iterate averaging (``average_last``). ``pg.tabular.CountModel`` is the tabular
one (a count model of the sampled transitions, the all-action gradient, surrogate weights).
An estimator's per-agent state goes into each checkpoint (``state``, ``load``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from broil._validation import as_scalar, check_bool
from broil.posterior import RewardPosterior
from pg.agents import StackedAgents, agent_major
from pg.core import (
    broil_step_weights,
    feature_advantages,
    scale_advantages,
    surrogate_feature_change,
    surrogate_step_weights,
)


@dataclass
class Steps:
    """The sampled steps of an epoch, agent-major: ``obs`` (K, N, obs_dim) float32,
    ``act`` (K, N) or (K, N, act_dim), ``logp_old`` (K, N) under the policy that collected
    them."""

    obs: torch.Tensor
    act: torch.Tensor
    logp_old: torch.Tensor

    @classmethod
    def of(cls, batch: dict) -> Steps:
        """The steps of ``pg.trainer.collect``'s (T, K, E, ...) batch."""
        return cls(torch.as_tensor(agent_major(batch["obs"]), dtype=torch.float32),
                   torch.as_tensor(agent_major(batch["act"])),
                   torch.as_tensor(agent_major(batch["logp"])))


class PolicyObjective:
    """The policy loss of one epoch for K agents.

    ``self(with_entropy)`` -> ``(loss (K,), kl (K,) or None, entropy (K,) or None)``:
    each agent's loss to minimise at the current weights, PPO's KL estimate to the policy
    that collected the batch (None without clipping), and the mean entropy of the rows the
    loss is taken over (when asked). ``targets`` (K, N, k): the critic's regression
    targets (None: no learned critic)."""

    targets: torch.Tensor | None = None

    def __call__(self, with_entropy: bool):
        raise NotImplementedError


class SampledActions(PolicyObjective):
    """The sampled action's policy gradient: ``-mean logp * A`` (VPG, reward-to-go) or
    PPO's clipped surrogate (``clip`` a number), A the BROIL advantages (K, N) of each
    agent's steps (already scaled)."""

    def __init__(self, agents: StackedAgents, steps: Steps, adv: np.ndarray,
                 clip: float | None, targets=None):
        self.agents, self.steps, self.clip = agents, steps, clip
        self.adv = torch.as_tensor(adv, dtype=torch.float32)
        self.targets = None if targets is None else torch.as_tensor(targets,
                                                                    dtype=torch.float32)

    def log_prob(self):
        """The distribution of every row and the log-probability of its action."""
        dist = self.agents.distribution(self.steps.obs)
        return dist, self.agents.log_prob(dist, self.steps.act)

    def loss(self, logp, adv):
        """Each agent's loss (K,) at log-probabilities ``logp`` and advantages ``adv``
        (K, N), and PPO's KL estimate (K,) (None without clipping)."""
        if self.clip is None:
            return -(logp * adv).mean(-1), None
        ratio = torch.exp(logp - self.steps.logp_old)
        clipped = torch.clamp(ratio, 1 - self.clip, 1 + self.clip) * adv
        return (-torch.min(ratio * adv, clipped).mean(-1),
                (self.steps.logp_old - logp).mean(-1))

    def __call__(self, with_entropy: bool):
        dist, logp = self.log_prob()
        loss, kl = self.loss(logp, self.adv)
        return loss, kl, self.agents.entropy(dist) if with_entropy else None


class SurrogateSampledActions(SampledActions):
    """PPO's clipped surrogate of the sampled actions, each step's advantage projected on
    the ``w_bar`` of ``pg.core.surrogate_step_weights`` at that step's policy."""

    def __init__(self, agents, steps, batch, stats, configs, posterior):
        config = configs[0]
        feature_adv, targets = batch_feature_advantages(
            batch, config.gamma, config.gae_lambda, "rtg" if config.algo == "rtg" else "gae")
        super().__init__(agents, steps, np.zeros(feature_adv.shape[:2]), config.clip_ratio,
                         targets)
        self.feature_adv, self.stats, self.configs = feature_adv, stats, configs
        self.posterior = posterior
        self.step_discount = agent_major(batch["discount"])
        self.n_episodes = [len(eps["features"]) for eps in batch["episodes"]]

    def __call__(self, with_entropy: bool):
        dist, logp = self.log_prob()
        ratio = torch.exp(logp.detach() - self.steps.logp_old).double().numpy()
        adv = []
        for i, config in enumerate(self.configs):
            moved = surrogate_feature_change(ratio[i], self.feature_adv[i],
                                             self.step_discount[i], self.n_episodes[i])
            w_bar = surrogate_step_weights(self.stats[i], moved, self.posterior,
                                           config.alpha, config.lam, config.risk,
                                           config.beta)["w_bar"]
            adv.append(scale_advantages(self.feature_adv[i] @ w_bar,
                                        config.advantage_scaling))
        loss, kl = self.loss(logp, torch.as_tensor(np.stack(adv), dtype=torch.float32))
        return loss, kl, self.agents.entropy(dist) if with_entropy else None



def batch_feature_advantages(batch: dict, gamma: float, gae_lambda: float, estimator: str):
    """``pg.core.feature_advantages`` of a (T, K, E, ...) batch, all K * E environments in
    one pass: (feature advantages (K, N, k), critic targets (K, N, k) or None), N = T * E
    in each agent's time-major order."""
    T, K, E = batch["done"].shape
    flat = {name: batch[name].reshape(T, K * E, *batch[name].shape[3:])
            for name in ("features", "successor", "next_successor", "terminated", "done")
            if name in batch}
    feature_adv, targets = feature_advantages(flat, gamma, gae_lambda, estimator)
    shape = (T, K, E, -1)
    return (agent_major(feature_adv.reshape(shape)),
            None if targets is None else agent_major(targets.reshape(shape)))


class Estimator:
    """The general estimator (module docstring), with two options:

    * ``average_last`` in [0, 1): the fraction of the epochs, the last ones, whose policy
      weights are averaged into the returned policy (Polyak-Ruppert averaging: a
      constant-step sampled gradient keeps bouncing around the optimum, and the mean of
      its iterates sits nearer it); 0 returns the last epoch's policy.
    * ``surrogate_weights`` (PPO): recompute the BROIL weights c before every policy step,
      at the returns the policy has moved to by then, estimated from the batch to first
      order (``pg.core.surrogate_feature_change``); False keeps the epoch's c. At a kink of
      the CVaR objective a fixed c points past the optimum for the whole epoch and the tail
      flips the next; re-weighting stops the steps where the hypotheses balance.

    * ``mu_smoothing`` in [0, 1): carry the last epoch's estimate of the expected
      discounted feature sums mu forward, moved by that epoch's update to first order
      (``pg.core.surrogate_feature_change`` at the updated policy's probability ratios),
      and blend it with the batch's episode mean: ``mu = s * (mu_prev + delta) + (1 - s) *
      mu_batch``. Near a CVaR optimum the hypotheses' returns tie, and one batch's episode
      mean is too noisy to rank them; the filter averages over about ``(1 + s) / (1 - s)``
      batches while the update's own estimate of its move keeps it from lagging. 0 takes
      each batch's mean alone.

    ``ValueError`` for an ``average_last`` or ``mu_smoothing`` outside [0, 1) or a
    ``surrogate_weights`` that is not a bool, and (from ``check``) for ``surrogate_weights``
    with other than PPO."""

    def __init__(self, average_last: float = 0.0, surrogate_weights: bool = False,
                 mu_smoothing: float = 0.0):
        self.average_last = as_scalar(average_last, "average_last")
        if not 0.0 <= self.average_last < 1.0:
            raise ValueError(f"average_last must be in [0, 1), got {self.average_last}")
        self.surrogate_weights = check_bool(surrogate_weights, "surrogate_weights")
        self.mu_smoothing = as_scalar(mu_smoothing, "mu_smoothing")
        if not 0.0 <= self.mu_smoothing < 1.0:
            raise ValueError(f"mu_smoothing must be in [0, 1), got {self.mu_smoothing}")

    # ------------------------------------------------------------- set-up
    def learned_critic(self, config) -> bool:
        """Whether the loop trains a successor-feature critic for ``config``."""
        return config.algo != "rtg"

    def check(self, config, envs) -> None:
        """``ValueError`` when the estimator cannot train ``config`` on ``envs``: called
        before anything is written."""
        if self.surrogate_weights and config.algo != "ppo":
            raise ValueError(f"surrogate_weights needs algo='ppo' (the only method with "
                             f"several policy steps per epoch), got {config.algo!r}")

    def start(self, configs, envs, posterior: RewardPosterior) -> None:
        """Called before the first epoch with the K configs, the environments (their
        spaces) and the posterior."""
        self.configs, self.posterior = configs, posterior
        self.averages = [PolicyAverage(self.average_last, c.epochs) for c in configs]
        # per agent: the smoothed mu after the last update (moved by it), None before the
        # first epoch; and what the update needs to estimate its move
        self.mu_carried: list[np.ndarray | None] = [None] * len(configs)
        self._move_inputs = None

    def record(self) -> dict:
        """The estimator's settings, as plain data: stored with every checkpoint, which
        resumes only under the same estimator."""
        record = {"estimator": type(self).__name__, "average_last": self.average_last,
                  "surrogate_weights": self.surrogate_weights}
        if self.mu_smoothing:  # absent when off: checkpoints written before it still match
            record["mu_smoothing"] = self.mu_smoothing
        return record

    def state(self, i: int) -> dict:
        """Agent i's state for its checkpoint (``load`` restores it)."""
        state = {"average": self.averages[i].state()}
        if self.mu_smoothing and self.mu_carried[i] is not None:
            state["mu_carried"] = self.mu_carried[i].tolist()
        return state

    def load(self, i: int, state: dict | None) -> None:
        """Go on from agent i's ``state()`` (None: from the start)."""
        if state is not None:
            self.averages[i].load(state.get("average"))
            if state.get("mu_carried") is not None:
                self.mu_carried[i] = np.asarray(state["mu_carried"], float)

    # ------------------------------------------------------------- every epoch
    def returns(self, batch: dict, agents: StackedAgents) -> list[dict]:
        """Per agent, ``broil_step_weights`` of the discounted feature sums of the batch's
        episodes (``batch["episodes"][i]["features"]``); with ``mu_smoothing``, of their
        mean blended with the carried estimate."""
        stats = []
        for i, (c, eps) in enumerate(zip(self.configs, batch["episodes"], strict=True)):
            features = np.asarray(eps["features"], float)
            if self.mu_smoothing:
                mu = features.mean(axis=0)
                if self.mu_carried[i] is not None:
                    s = self.mu_smoothing
                    mu = s * self.mu_carried[i] + (1.0 - s) * mu
                self.mu_carried[i] = mu
                features = mu[None]
            stats.append(broil_step_weights(features, self.posterior, c.alpha, c.lam, c.risk,
                                            c.beta))
        return stats

    def objective(self, batch: dict, steps: Steps, stats: list[dict],
                  agents: StackedAgents) -> PolicyObjective:
        """The sampled action's BROIL advantage, ``A_phi . w_bar`` of each agent's own
        ``w_bar`` (``pg.core.broil_advantage``), scaled over that agent's steps; with
        ``surrogate_weights``, ``w_bar`` recomputed before every step."""
        if self.surrogate_weights:
            objective = SurrogateSampledActions(agents, steps, batch, stats, self.configs,
                                                self.posterior)
            self._remember_move_inputs(steps, objective.feature_adv,
                                       objective.step_discount, objective.n_episodes)
            return objective
        config = self.configs[0]
        estimator = "rtg" if config.algo == "rtg" else "gae"
        feature_adv, targets = batch_feature_advantages(batch, config.gamma,
                                                        config.gae_lambda, estimator)
        if self.mu_smoothing:
            self._remember_move_inputs(steps, feature_adv, agent_major(batch["discount"]),
                                       [len(eps["features"]) for eps in batch["episodes"]])
        adv = np.stack([feature_adv[i] @ s["w_bar"] for i, s in enumerate(stats)])
        adv = scale_advantages(adv, config.advantage_scaling, axis=1)
        return SampledActions(agents, steps, adv,
                              config.clip_ratio if config.algo == "ppo" else None, targets)

    def _remember_move_inputs(self, steps: Steps, feature_adv, step_discount,
                              n_episodes) -> None:
        """What ``after_update`` needs to move the carried mu (with ``mu_smoothing``)."""
        if self.mu_smoothing:
            self._move_inputs = (steps, feature_adv, step_discount, n_episodes)

    def after_update(self, agents: StackedAgents, epoch: int) -> None:
        """After epoch ``epoch``'s (0-based) update: move the carried mu by the update's
        first-order change (with ``mu_smoothing``); fold the weights into the averages."""
        if self.mu_smoothing and self._move_inputs is not None:
            steps, feature_adv, step_discount, n_episodes = self._move_inputs
            with torch.no_grad():
                logp = agents.log_prob(agents.distribution(steps.obs), steps.act)
            ratio = torch.exp(logp - steps.logp_old).double().numpy()
            for i in range(len(self.configs)):
                self.mu_carried[i] = self.mu_carried[i] + surrogate_feature_change(
                    ratio[i], feature_adv[i], step_discount[i], n_episodes[i])
            self._move_inputs = None
        if any(a.first_epoch <= epoch for a in self.averages):
            agents.write_back()
            for actor, average in zip(agents.actors, self.averages, strict=True):
                average.add(actor, epoch)

    def finish(self, agents: StackedAgents) -> None:
        """After the last epoch, the modules written back: give each actor its averaged
        weights (nothing without averaging)."""
        for actor, average in zip(agents.actors, self.averages, strict=True):
            average.apply(actor)


class PolicyAverage:
    """The running mean of an actor's weights (its parameters; the observation
    normaliser's statistics are the last epoch's) over the last ``fraction`` of ``epochs``
    epochs, at least one epoch when ``fraction`` is above 0."""

    def __init__(self, fraction: float, epochs: int):
        window = max(1, round(fraction * epochs)) if fraction else 0
        self.first_epoch = epochs - window  # 0-based epochs from here on are averaged
        self.sums: dict | None = None
        self.count = 0

    def add(self, actor, epoch: int) -> None:
        """Fold the actor's weights after ``epoch``'s (0-based) update in, if it is in the
        window."""
        if epoch < self.first_epoch:
            return
        weights = {name: p.detach().clone() for name, p in actor.named_parameters()}
        if self.sums is None:
            self.sums = weights
        else:
            for name, value in weights.items():
                self.sums[name] += value
        self.count += 1

    def apply(self, actor) -> None:
        """Give ``actor`` the averaged weights (nothing when no epoch was averaged)."""
        if not self.count:
            return
        with torch.no_grad():
            for name, p in actor.named_parameters():
                p.copy_(self.sums[name] / self.count)

    def state(self) -> dict:
        """The running sum and count, as checkpoints store them."""
        return {"sums": self.sums, "count": self.count}

    def load(self, state: dict | None) -> None:
        """Go on from ``state`` (``state()`` of a checkpoint; None: nothing averaged yet)."""
        if state is not None:
            self.sums, self.count = state["sums"], int(state["count"])
