"""The settings of ``broil pipeline``: ``PipelineConfig`` (PointBot, ``broil.app.pipeline``)
and ``LearnedPipelineConfig`` (HalfCheetah with learned features,
``broil.app.learned_pipeline``), one flag per field.

They live apart from the pipelines so that the command's parser (its flags, defaults and
help) needs none of what the pipelines run on (torch, cvxpy, matplotlib, MuJoCo).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from broil._validation import as_finite_array, check_alpha, check_int, check_lam, check_positive
from broil.active import ACQUISITIONS
from broil.app.stages import settings_through
from broil.choices import DIRECT_MUJOCO_ENVS, NOISE_LEVELS
from pg.config import Config
from pg.threads import check_threads

# ----------------------------------------------------------------- PointBot
#: the settings each stage's output depends on besides every earlier stage's, in stage order
POINTBOT_STAGE_SETTINGS = {"demos": ("seed", "n_through", "n_around", "active",
                            "active_demos"),
                  "brex": ("brex_steps", "brex_chains"),
                  "active": ("queries", "queries_per_round", "acquisition", "active_lams",
                             "rollouts", "active_beta", "active_brex_steps",
                             "oracle_rationality", "oracle_mistakes"),
                  "lp": ("cost_scale", "alpha", "lp_lams"),
                  "pg": ("lam", "pg_epochs", "pg_steps_per_epoch", "eval_episodes"),
                  "report": ()}


@dataclass
class PipelineConfig:
    """Settings of ``broil pipeline`` (one flag per field). The defaults finish in about
    3.5 minutes on 2 idle CPU cores."""

    seed: int = 0
    """seeds the demonstrations, the chains and PPO"""
    n_through: int = 5
    """demonstrations through the obstacle (Figure 6's set)"""
    n_around: int = 5
    """demonstrations around it"""
    brex_steps: int = 200_000
    """MCMC steps per chain"""
    brex_chains: int = 4
    """MCMC chains"""
    cost_scale: float = 100.0
    """Eq. 21 costs = this x the unit B-REX weights"""
    alpha: float = 0.95
    """CVaR tail level in [0, 1): CVaR averages the worst (1 - alpha) of the posterior;
    higher alpha = more risk-averse"""
    lam: float = 0.5
    """weight on the expected return in [0, 1] of the PPO policy: lam * E + (1 - lam) *
    CVaR; lam = 1 is risk-neutral"""
    lp_lams: int = 21
    """lam values of the exact frontier"""
    pg_epochs: int = 250
    """BROIL-PPO epochs (1M steps: about 3.5 minutes on 2 idle cores)"""
    pg_steps_per_epoch: int = 4000
    """environment steps per epoch"""
    eval_episodes: int = 20
    """episodes to evaluate the PPO policy"""
    threads: int = 1
    """torch threads of the PPO stage (more only help on an idle machine with big networks;
    on a busy one extra threads spin: benchmarks/threads_under_load.py)"""
    active: bool = False
    """ask about the learner's own routes (``broil.app.active_pointbot``): demonstrations
    that stay outside the obstacle, then rounds of exact BROIL on the arena, roll-outs and
    synthetic queries, instead of the demonstrations-only posterior"""
    active_demos: int = 8
    """demonstrations of the active pipeline (noisy roll-outs of the arena's optimum that
    never enter the obstacle; n_through and n_around are the other pipeline's)"""
    queries: int = 40
    """queries the oracle answers in all (active)"""
    queries_per_round: int = 5
    """most queries asked per round, chosen not alike (active)"""
    acquisition: str = field(default="information_gain", metadata={"choices": ACQUISITIONS})
    """how queries are chosen over the posterior (active)"""
    active_lams: tuple[float, ...] = (0.0, 0.5, 1.0)
    """lams of the learner's BROIL policies each round (active)"""
    rollouts: int = 2
    """roll-outs of each policy per round, the new query candidates (active)"""
    active_beta: float = 10.0
    """B-REX's confidence in the answers (active; 1 under-trusts a noiseless oracle: see
    docs/brex.md)"""
    active_brex_steps: int = 20_000
    """MCMC steps per chain each round, warm-started (active)"""
    oracle_rationality: float | None = None
    """the synthetic oracle's Boltzmann confidence (active; none: always the better one)"""
    oracle_mistakes: float = 0.0
    """probability that the synthetic oracle flips an answer (active)"""

    def __post_init__(self):
        self.alpha, self.lam = check_alpha(self.alpha), check_lam(self.lam)
        self.threads = check_threads(self.threads)
        for name in ("n_through", "n_around", "brex_steps", "brex_chains", "lp_lams",
                     "pg_epochs", "pg_steps_per_epoch", "eval_episodes", "queries",
                     "queries_per_round", "rollouts", "active_brex_steps"):
            setattr(self, name, check_int(getattr(self, name), name, minimum=1))
        self.active_demos = check_int(self.active_demos, "active_demos", minimum=2)
        lams = as_finite_array(self.active_lams, "active_lams", ndim=1)
        if lams.size == 0:
            raise ValueError("active_lams must hold at least one lam")
        self.active_lams = tuple(check_lam(v) for v in lams)
        _check_oracle(self)
        self.seed = check_int(self.seed, "seed", minimum=0)
        if self.n_through + self.n_around < 2:
            raise ValueError("need at least two demonstrations to rank")
        self.cost_scale = check_positive(self.cost_scale, "cost_scale")

    def stage_settings(self, stage: str) -> dict:
        """The settings a stage's output depends on (its own and every earlier stage's)."""
        return settings_through(self, POINTBOT_STAGE_SETTINGS, stage)


def _check_oracle(config) -> None:
    """The settings of the active rounds that both pipelines share: acquisition, B-REX's
    confidence and the synthetic oracle's; ``ValueError`` naming the first bad one."""
    if config.acquisition not in ACQUISITIONS:
        raise ValueError(f"acquisition must be one of {ACQUISITIONS}, got "
                         f"{config.acquisition!r}")
    config.active_beta = check_positive(config.active_beta, "active_beta")
    if config.oracle_rationality is not None:
        config.oracle_rationality = check_positive(config.oracle_rationality,
                                                   "oracle_rationality")
    if not 0.0 <= float(config.oracle_mistakes) <= 0.5:
        raise ValueError(f"oracle_mistakes must be in [0, 0.5], got {config.oracle_mistakes}")


# ----------------------------------------------------------------- HalfCheetah, learned features
#: the settings each stage's output depends on besides every earlier stage's, in stage order
LEARNED_STAGE_SETTINGS = {"policies": ("env", "seed", "anchor_epochs", "snapshot_epochs",
                               "backward_epochs", "steps_per_epoch", "max_episode_steps"),
                  "demos": ("noise_levels", "demo_episodes", "checkpoint_episodes",
                            "heldout_noise_levels", "heldout_episodes"),
                  "features": ("k", "encoders", "feature_steps"),
                  "brex": ("brex_steps", "brex_chains", "brex_beta", "posterior_size"),
                  "pg": ("alpha", "lams", "pg_epochs", "eval_episodes"),
                  "active": ("active", "queries", "queries_per_round", "acquisition",
                             "rollouts", "segment_steps", "round_epochs", "active_beta",
                             "active_brex_steps", "oracle_rationality", "oracle_mistakes",
                             "refit_every"),
                  "report": ()}
#: the environments this pipeline knows (its features of running backwards need
#: ``x_velocity`` and ``reward_ctrl`` in ``info``)
LEARNED_ENVS = ("HalfCheetah-v5",)


@dataclass
class LearnedPipelineConfig:
    """Settings of ``broil pipeline --env HalfCheetah-v5`` (one flag per field). The
    defaults take about 25 minutes on 2 idle CPU cores; ``--quick`` about a minute
    (``broil.app.commands.pipeline.QUICK``).
    ``noise_levels``, ``heldout_noise_levels`` and ``lams`` are tuples of shape (n,) of
    floats. ``ValueError`` naming the first bad setting."""

    env: str = "HalfCheetah-v5"
    """gymnasium environment (HalfCheetah-v5)"""
    seed: int = 0
    """seeds the policies, the demonstrations, the encoder and the chains"""
    anchor_epochs: int = 250
    """epochs of the PPO anchor on the true reward (250 x 4,000 = 1M steps)"""
    snapshot_epochs: tuple[int, ...] = (10, 25, 50, 100, 175)
    """epochs after which the anchor's policy is kept: with the final one, the snapshots
    whose roll-outs are ranked by training time (``checkpoint_episodes``)"""
    backward_epochs: int = 100
    """epochs of the backward-running PPO policy (held-out trajectories)"""
    steps_per_epoch: int = 4000
    """environment steps per PPO epoch"""
    max_episode_steps: int = 1000
    """episode length (the environment's own 1,000 by default)"""
    noise_levels: tuple[float, ...] = NOISE_LEVELS
    """epsilon-greedy noise levels of the demonstrations (noisier = ranked worse)"""
    demo_episodes: int = 10
    """demonstrations per noise level"""
    checkpoint_episodes: int = 4
    """noiseless roll-outs of each anchor snapshot (and of the final policy), a later
    snapshot ranked better (T-REX's checkpoints, ranked by training time, not return); 0:
    noise injection alone"""
    heldout_noise_levels: tuple[float, ...] = (0.9, 0.6, 0.35, 0.1)
    """noise levels of the held-out trajectories (not used in training)"""
    heldout_episodes: int = 3
    """held-out trajectories per noise level, and of the backward runner per level"""
    k: int = 32
    """learned features (of each encoder)"""
    encoders: int = 1
    """encoders trained alike from different seeds (a ``FeatureEnsemble``, k features
    each); B-REX samples each one's last layer and the posterior mixes them equally, so
    its hypotheses disagree where the encoders do"""
    feature_steps: int = 3000
    """gradient steps of feature learning"""
    brex_steps: int = 200_000
    """MCMC steps per chain"""
    brex_chains: int = 4
    """MCMC chains"""
    brex_beta: float = 1.0
    """confidence of the Boltzmann-rational demonstrator"""
    posterior_size: int = 200
    """hypotheses kept for BROIL (the chains' draws evenly thinned)"""
    alpha: float = 0.95
    """CVaR tail level in [0, 1) of the BROIL-PPO runs"""
    lams: tuple[float, ...] = (0.0, 0.5, 1.0)
    """lam of each BROIL-PPO run (1 = risk-neutral, 0 = pure CVaR)"""
    pg_epochs: int = 250
    """epochs of each BROIL-PPO run and of PPO on the MAP reward"""
    eval_episodes: int = 10
    """evaluation episodes of every trained policy"""
    threads: int = 1
    """torch threads"""
    active: bool = False
    """after the BROIL-PPO stage, rounds of queries on the policies' own roll-outs
    (``broil.app.active_learned``): continue BROIL-PPO, roll out, ask a synthetic oracle
    about segments, update the posterior"""
    queries: int = 500
    """queries the oracle answers in all (active)"""
    queries_per_round: int = 20
    """most queries asked per round (active)"""
    acquisition: str = field(default="information_gain", metadata={"choices": ACQUISITIONS})
    """how queries are chosen over the posterior (active)"""
    rollouts: int = 2
    """roll-outs of each lam's policy per round (active)"""
    segment_steps: int = 50
    """steps of a queried segment (active): roll-outs are cut into segments this long"""
    round_epochs: int = 10
    """BROIL-PPO epochs per round, each round warm-started from the last (active)"""
    active_beta: float = 1.0
    """B-REX's confidence in every preference during the rounds (active)"""
    active_brex_steps: int = 20_000
    """MCMC steps per chain each round, warm-started (active)"""
    oracle_rationality: float | None = None
    """the synthetic oracle's Boltzmann confidence (active; none: always the better one)"""
    oracle_mistakes: float = 0.0
    """probability that the synthetic oracle flips an answer (active)"""
    refit_every: int = 0
    """refit the encoder every this many rounds (0: never) on the demonstrations, every
    segment so far and every answer, and restart the chains (active)"""

    def __post_init__(self):
        if self.env not in LEARNED_ENVS:
            raise ValueError(f"env must be one of {LEARNED_ENVS} for the learned-feature pipeline, "
                             f"got {self.env!r}")
        for name in ("anchor_epochs", "backward_epochs", "steps_per_epoch",
                     "max_episode_steps", "demo_episodes", "heldout_episodes", "k", "encoders",
                     "feature_steps", "brex_steps", "brex_chains", "posterior_size",
                     "pg_epochs", "eval_episodes"):
            setattr(self, name, check_int(getattr(self, name), name, minimum=1))
        self.seed = check_int(self.seed, "seed", minimum=0)
        self.refit_every = check_int(self.refit_every, "refit_every", minimum=0)
        self.checkpoint_episodes = check_int(self.checkpoint_episodes, "checkpoint_episodes",
                                             minimum=0)
        epochs = [check_int(e, "snapshot_epochs", minimum=1) for e in self.snapshot_epochs]
        if epochs != sorted(set(epochs)) or (epochs and epochs[-1] >= self.anchor_epochs):
            raise ValueError(f"snapshot_epochs must increase and stay below anchor_epochs="
                             f"{self.anchor_epochs}, got {list(self.snapshot_epochs)}")
        if self.checkpoint_episodes and not epochs:
            raise ValueError("checkpoint_episodes needs at least one of snapshot_epochs")
        self.snapshot_epochs = tuple(epochs)
        self.threads = check_threads(self.threads)
        self.alpha = check_alpha(self.alpha)
        self.brex_beta = check_positive(self.brex_beta, "brex_beta")
        for name in ("noise_levels", "heldout_noise_levels"):
            levels = as_finite_array(getattr(self, name), name, ndim=1)
            if len(set(levels.tolist())) < 2 or np.any((levels < 0) | (levels > 1)):
                raise ValueError(f"{name} must hold at least two different levels in [0, 1], "
                                 f"got {levels.tolist()}")
            setattr(self, name, tuple(float(v) for v in levels))
        lams = as_finite_array(self.lams, "lams", ndim=1)
        if lams.size == 0:
            raise ValueError("lams must hold at least one lam")
        self.lams = tuple(check_lam(v) for v in lams)
        for name in ("queries", "queries_per_round", "rollouts", "segment_steps",
                     "round_epochs", "active_brex_steps"):
            setattr(self, name, check_int(getattr(self, name), name, minimum=1))
        _check_oracle(self)
        if self.active and self.encoders != 1:
            raise ValueError(f"active needs encoders=1 (its rounds sample one B-REX posterior "
                             f"over the encoder's last layer), got encoders={self.encoders}")

    def stage_settings(self, stage: str) -> dict:
        """The settings a stage's output depends on (its own and every earlier stage's)."""
        return settings_through(self, LEARNED_STAGE_SETTINGS, stage)

    def ppo(self, epochs: int, posterior: str, alpha: float = 0.95, lam: float = 1.0) -> Config:
        """The ``pg.Config`` of one PPO run of this pipeline."""
        backend = "direct-mujoco" if self.env in DIRECT_MUJOCO_ENVS else "gymnasium"
        return Config(env=self.env, posterior=posterior, algo="ppo", alpha=alpha, lam=lam,
                      epochs=epochs, steps_per_epoch=self.steps_per_epoch, seed=self.seed,
                      normalize_obs=True, max_episode_steps=self.max_episode_steps,
                      env_backend=backend)
