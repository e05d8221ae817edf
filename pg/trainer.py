"""Policy-gradient BROIL: reward-to-go (Eq. 9-10), VPG (Eq. 11-13) and PPO, in one loop.

``train_batch(configs)`` trains K agents together; ``train(config)`` is its K = 1 case.
The agents share the environment, the networks' shapes and every hyper-parameter but
(alpha, lam, seed), and nothing of one reaches another's numbers. Each epoch:

  1. ``collect``: roll out ``steps_per_epoch`` steps per agent on its ``n_envs``
     environments (agent i owns copies i E .. i E + E - 1 of one vector environment),
     recording the per-step features phi (``info["features"]``) and the true reward;
  2. the estimator (``pg.estimators``) gives psi_i, the return of each posterior sample,
     and the exact BROIL weights c and ``w_bar = W^T c`` (``broil.risk``): by default from
     the batch's episodes (Eq. 8);
  3. ``update``: the estimator's policy objective (by default the BROIL advantage, the
     feature advantage projected on w_bar: feature GAE with the successor-feature critic
     for VPG and PPO, the feature reward-to-go for RTG), one gradient step for RTG and VPG,
     PPO's clipped surrogate with KL early stopping agent by agent; the critic fits the
     feature returns.

The K agents' networks are stacked (``pg.agents``): one batched matrix product per layer
for all of them, and for K = 1 the modules' own operation. Agent i's networks are built
right after ``torch.manual_seed(seed_i)``, its actions drawn from its own generator, its
environments seeded by (seed_i, epoch), so every epoch starts from freshly reset
environments and a run killed and resumed from its checkpoint continues exactly as the
uninterrupted one. Each agent's run directory (``pg.runs``: config.json, metrics.csv,
checkpoint.pt, policy.pt) is the same whatever K trained it. Metrics of the posterior are
of discounted feature sums (``discounted_*``); ``true_return`` is the undiscounted episode
sum of the environment's reward.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from broil._validation import check_env_id
from broil.envs.direct_mujoco import DirectMujocoVectorEnv
from broil.envs.posteriors import PosteriorSpec, get_posterior
from broil.envs.wrappers import FeatureReward
from broil.io import exclusive_directory, reading
from pg import runs
from pg.agents import StackedAdam, StackedAgents
from pg.config import Config, config_record
from pg.core import (
    CategoricalActor,
    GaussianActor,
    ObservationNormalizer,
    StateTables,
    SuccessorCritic,
)
from pg.estimators import Estimator, Steps
from pg.threads import DEFAULT_THREADS, check_threads, torch_threads

#: the Config fields in which the agents of one batch may differ
AGENT_FIELDS = ("alpha", "lam", "seed")


# ----------------------------------------------------------------- checks
def check_batch(configs) -> list[Config]:
    """``configs`` as a list of Configs that may differ only in ``AGENT_FIELDS``;
    ``ValueError`` naming the first field that differs."""
    if isinstance(configs, Config) or not hasattr(configs, "__iter__"):
        raise ValueError(f"configs must be a list of pg.Config, got {type(configs).__name__}")
    configs = list(configs)
    if not configs:
        raise ValueError("configs must hold at least one pg.Config, got none")
    for i, config in enumerate(configs):
        if not isinstance(config, Config):
            raise ValueError(f"configs[{i}] must be a pg.Config, got {type(config).__name__}")
    first = dataclasses.asdict(configs[0])
    for i, config in enumerate(configs[1:], start=1):
        for name, value in dataclasses.asdict(config).items():
            if name not in AGENT_FIELDS and value != first[name]:
                raise ValueError(
                    f"configs[{i}].{name} is {value!r} but configs[0].{name} is "
                    f"{first[name]!r}: the agents of one batch may differ only in "
                    f"{', '.join(AGENT_FIELDS)}")
    return configs


def check_run_dirs(run_dirs, n_agents: int) -> list[Path | None]:
    """One run directory per agent (or None for none at all), all different.

    ``ValueError`` when ``run_dirs`` is a single path or not a sequence, when it does not
    hold ``n_agents`` entries, or when two of the directories given are the same."""
    if run_dirs is None:
        return [None] * n_agents
    if isinstance(run_dirs, (str, Path)) or not hasattr(run_dirs, "__iter__"):
        raise ValueError(f"run_dirs must be a list of {n_agents} directories (one per "
                         f"agent) or None, got {run_dirs!r}")
    run_dirs = [None if d is None else Path(d) for d in run_dirs]
    if len(run_dirs) != n_agents:
        raise ValueError(f"run_dirs must hold one directory per agent ({n_agents}), got "
                         f"{len(run_dirs)}")
    given = [d.resolve() for d in run_dirs if d is not None]
    if len(set(given)) != len(given):
        raise ValueError(f"run_dirs must all be different, got {[str(d) for d in run_dirs]}")
    return run_dirs


# ----------------------------------------------------------------- environments, networks
def make_feature_env(config: Config, spec: PosteriorSpec,
                     env_fn: Callable[[], gym.Env] | None = None) -> gym.Env:
    """One environment: ``env_fn()``, else ``gym.make(config.env,
    max_episode_steps=config.max_episode_steps)``, wrapped in ``FeatureReward`` with
    ``spec``'s feature function and posterior (the step's features in ``info``)."""
    env = env_fn() if env_fn is not None else gym.make(
        config.env, max_episode_steps=config.max_episode_steps)
    return FeatureReward(env, spec.feature_fn, spec.posterior, spec.name)


def make_vector_env(config: Config, spec: PosteriorSpec, env_fn=None,
                    n_envs: int | None = None) -> gym.vector.VectorEnv:
    """``n_envs`` (default ``config.n_envs``) environments of ``make_feature_env`` in a
    ``gym.vector.SyncVectorEnv`` with same-step autoreset (a finished episode's last step
    and the reset come in one ``step``; ``step_features`` reads the features of such a
    step); with ``config.env_backend == "direct-mujoco"`` the same steps from
    ``broil.envs.direct_mujoco.DirectMujocoVectorEnv``."""
    n = n_envs or config.n_envs
    if config.env_backend == "direct-mujoco" and env_fn is None:
        return DirectMujocoVectorEnv(n, spec.feature_fn, spec.posterior,
                                     config.max_episode_steps, env_id=config.env)
    return gym.vector.SyncVectorEnv(
        [lambda: make_feature_env(config, spec, env_fn) for _ in range(n)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def make_actor(space: gym.Space, obs_dim: int, hidden, normalize_obs: bool = False
               ) -> torch.nn.Module:
    """The policy network for the action space ``space`` on observations of ``obs_dim``
    numbers: a ``CategoricalActor`` over a ``Discrete`` space's actions, a ``GaussianActor``
    over a ``Box`` (its flattened size); ``hidden`` are the layer widths (() a linear map),
    and ``normalize_obs`` gives it an ``ObservationNormalizer``. ``ValueError`` for any
    other kind of action space."""
    obs_norm = ObservationNormalizer(obs_dim) if normalize_obs else None
    if isinstance(space, gym.spaces.Discrete):
        return CategoricalActor(obs_dim, int(space.n), hidden, obs_norm)
    if isinstance(space, gym.spaces.Box):
        return GaussianActor(obs_dim, int(np.prod(space.shape)), hidden, obs_norm)
    raise ValueError(f"unsupported action space {space}: pg trains Discrete and Box actions")


def step_features(info: dict, done: np.ndarray, key: str = "features") -> np.ndarray:
    """The value of ``info[key]`` of every environment after one vector step
    (``"features"`` (E, k), ``"true_reward"`` (E,)); for the environments that just reset,
    ``done`` (E,) bool (same-step autoreset), it lives in ``info["final_info"]``."""
    if key in info:
        value = np.array(info[key], dtype=float)
    else:  # every environment reset at this step
        value = np.zeros_like(np.asarray(info["final_info"][key], dtype=float))
    if done.any():
        value[done] = np.asarray(info["final_info"][key], dtype=float)[done]
    return value


# ----------------------------------------------------------------- one epoch of experience
def collect(envs, agents: StackedAgents, generators, configs: list[Config], epoch: int,
            k: int) -> dict:
    """Roll out one epoch of every agent. Returns arrays of shape (T, K, E, ...): ``obs``,
    ``act``, ``logp``, ``features`` (k), ``successor`` and ``next_successor`` (k, the
    critic's successor features at s_t and at the state after step t, the true final
    state where an episode ended), ``terminated``, ``done`` and ``discount`` (gamma^t of
    each step's time t in its episode); and ``episodes``, per agent: the discounted
    feature sums of every episode the window started (``features``; the ones still open
    at its end bootstrapped by the critic) and the true return and length of the finished
    ones (``true_return``, ``length``: what the metrics report).

    On an environment whose observations are one-hot states (``envs.one_hot_observations``)
    with discrete actions, each agent's actor and critic are evaluated once for the epoch
    and looked up per step (``pg.core.StateTables``, the actions drawn by a numpy generator
    spawned from the agent's environment seeds); otherwise agent i's actions come from
    ``generators[i]``."""
    config = configs[0]
    K, E, T = len(configs), config.n_envs, config.steps_per_epoch // config.n_envs
    seeds = [[c.seed * 1_000_003 + epoch * E + e for e in range(E)] for c in configs]
    obs, _ = envs.reset(seed=[s for agent in seeds for s in agent])
    space = envs.single_action_space
    buf = {name: [] for name in ("obs", "act", "logp", "features", "successor",
                                 "next_successor", "terminated", "done", "discount")}
    running_features = np.zeros((K * E, k))  # discounted feature sums of the open episodes
    discount = np.ones(K * E)
    running_true, lengths = np.zeros(K * E), np.zeros(K * E, dtype=int)
    episodes = [{"features": [], "true_return": [], "length": []} for _ in range(K)]

    # the networks' input: the (K * n, S) arrays themselves for the state tables, else the
    # (K, n, d) float32 tensor, made once per step (s_{t+1}'s serves the next draw too)
    if getattr(envs, "one_hot_observations", False) and agents.discrete:
        tables = state_tables(agents, obs.shape[-1], k, seeds)
        as_input = np.asarray

        def sample(x):  # (K * E, S) one-hot to actions and log-probabilities (K * E,)
            drawn = [tables[i].sample(x[i * E:(i + 1) * E]) for i in range(K)]
            return (np.concatenate([a for a, _ in drawn]),
                    np.concatenate([logp for _, logp in drawn]))

        def successor_of(x):  # (n, S), agent-major blocks of n / K rows
            n = len(x) // K
            return np.concatenate([tables[i].successor(x[i * n:(i + 1) * n])
                                   for i in range(K)])
    else:
        def as_input(x):
            return torch.as_tensor(x, dtype=torch.float32).reshape(K, -1, x.shape[-1])

        def sample(x):
            act, logp = agents.sample(x, generators)
            return act.numpy().reshape(K * E, *act.shape[2:]), logp.numpy().reshape(K * E)

        def successor_of(x):
            if agents.vf is None:
                return np.zeros((K * x.shape[1], k))
            return agents.values(x).numpy().reshape(-1, k)

    with torch.no_grad():
        obs_in = as_input(obs)
        successor = successor_of(obs_in)
        for _ in range(T):
            act_np, logp = sample(obs_in)
            env_act = np.clip(act_np, space.low, space.high) if isinstance(
                space, gym.spaces.Box) else act_np
            next_obs, _, terminated, truncated, info = envs.step(env_act)
            done = terminated | truncated
            phi = step_features(info, done)
            true_r = step_features(info, done, "true_reward")
            # the successor features of s_{t+1} (after a reset, of the new start), and
            # where an episode ended of its true final state: each call of one shape
            # (every agent's E rows) whatever the other agents' environments did, so agent
            # i's numbers never depend on theirs
            next_in = as_input(next_obs)
            upcoming = successor_of(next_in)
            next_successor = upcoming
            if done.any():
                final_obs = next_obs.copy()
                final_obs[done] = np.stack(info["final_obs"][done])
                next_successor = np.where(done[:, None], successor_of(as_input(final_obs)),
                                          upcoming)
            for name, value in (("obs", obs), ("act", act_np), ("logp", logp),
                                ("features", phi), ("successor", successor),
                                ("next_successor", next_successor),
                                ("terminated", terminated.astype(float)),
                                ("done", done.astype(float)), ("discount", discount.copy())):
                buf[name].append(value)
            running_features += discount[:, None] * phi
            discount *= config.gamma
            running_true += true_r
            lengths += 1
            for j in np.flatnonzero(done):
                eps = episodes[j // E]
                eps["features"].append(running_features[j].copy())
                eps["true_return"].append(running_true[j])
                eps["length"].append(lengths[j])
                running_features[j] = 0.0
                discount[j], running_true[j], lengths[j] = 1.0, 0.0, 0
            obs, obs_in, successor = next_obs, next_in, upcoming
    batch = {name: np.asarray(v).reshape(T, K, E, *np.shape(v[0])[1:])
             for name, v in buf.items()}
    # the last step of each environment ends the segment: GAE stops and bootstraps there
    batch["done"][-1] = 1.0
    # psi comes from every episode the window started: those still open at its end count
    # too, bootstrapped by the critic. Dropping them over-represents short episodes (the
    # inspection paradox), and an episode's length correlates with its return. Without a
    # critic the open ones count, unbootstrapped, only when no episode finished.
    tail = discount[:, None] * batch["next_successor"][-1].reshape(K * E, k)
    for i, eps in enumerate(episodes):
        mine = slice(i * E, (i + 1) * E)
        open_ = lengths[mine] > 0
        if agents.vf is not None:
            eps["features"].extend(running_features[mine][open_] + tail[mine][open_])
        elif not eps["features"]:
            eps["features"] = list(running_features[mine])
    batch["episodes"] = [{name: np.asarray(v) for name, v in eps.items()} for eps in episodes]
    return batch


def state_tables(agents: StackedAgents, n_states: int, k: int, seeds) -> list[StateTables]:
    """Each agent's ``StateTables`` at the ``n_states`` one-hot observations, its actions'
    generator spawned from its environments' seeds."""
    eye = torch.eye(n_states)
    tables = []
    with torch.no_grad():
        for i in range(len(agents)):
            x = eye if not agents.normalize else agents.actors[i].obs_norm(eye)
            logits = agents.pi.agent(x, i)
            successor = (agents.vf.agent(x, i).numpy() if agents.vf is not None
                         else np.zeros((n_states, k), dtype=np.float32))
            rng = np.random.default_rng(np.random.SeedSequence(seeds[i]).spawn(1)[0])
            tables.append(StateTables(logits, successor, rng))
    return tables


# ----------------------------------------------------------------- the update
def update(agents: StackedAgents, pi_opt: StackedAdam, vf_opt: StackedAdam | None,
           steps: Steps, objective, config: Config, epoch: int) -> list[dict]:
    """One epoch's update of every agent from its sampled ``steps`` and the estimator's
    ``objective`` (``pg.estimators.PolicyObjective``). The policy takes one gradient step
    (rtg, vpg) or up to ``config.train_pi_iters`` steps of PPO's clipped surrogate, each
    agent stopping once its KL to the old policy exceeds 1.5 x ``config.target_kl``, with
    the entropy bonus ``entropy_coefficient(config, epoch)``; the critic (if any) takes
    ``config.train_v_iters`` steps on the squared error to ``objective.targets``. Returns
    per agent ``pi_loss`` (of the last iteration computed), ``v_loss`` (nan without a
    critic), ``kl`` and ``entropy`` after the update (of the sampled actions), and
    ``pi_iters`` (policy steps taken). ``FloatingPointError`` for a non-finite loss,
    raised before the step that would apply it."""
    K = len(agents)
    ppo = config.algo == "ppo"
    ent_coef = entropy_coefficient(config, epoch)
    active = np.ones(K, dtype=bool)  # the agents whose policy updates go on this epoch
    n_updates = np.zeros(K, dtype=int)
    pi_loss = np.full(K, np.nan)
    for _ in range(config.train_pi_iters if ppo else 1):
        loss, kl, entropy = objective(with_entropy=bool(ent_coef))
        if ppo:
            stop = kl.detach().double().numpy() > 1.5 * config.target_kl
            pi_loss[active & stop] = loss.detach().numpy()[active & stop]
            active &= ~stop  # early stop, agent by agent
            if not active.any():
                break
        if ent_coef:
            loss = loss - ent_coef * entropy
        pi_loss[active] = loss.detach().numpy()[active]
        stop_if_not_finite(loss.detach().numpy(), active, "policy loss", epoch)
        pi_opt.zero_grad()
        loss.sum().backward()  # disjoint parameters: agent i's gradient is its loss's
        pi_opt.step(active)
        n_updates += active
    with torch.no_grad():
        dist = agents.distribution(steps.obs)
        entropy = agents.entropy(dist).numpy()
        kl = (steps.logp_old - agents.log_prob(dist, steps.act)).mean(-1).numpy()

    v_loss = np.full(K, np.nan)
    if vf_opt is not None:
        everyone = np.ones(K, dtype=bool)
        for _ in range(config.train_v_iters):
            loss = ((agents.values(steps.obs) - objective.targets) ** 2).mean((1, 2))
            v_loss = loss.detach().numpy()
            stop_if_not_finite(v_loss, everyone, "value loss", epoch)
            vf_opt.zero_grad()
            loss.sum().backward()
            vf_opt.step(everyone)
    return [{"pi_loss": float(pi_loss[i]), "v_loss": float(v_loss[i]), "kl": float(kl[i]),
             "entropy": float(entropy[i]), "pi_iters": int(n_updates[i])} for i in range(K)]


def entropy_coefficient(config: Config, epoch: int) -> float:
    """``config.ent_coef`` decayed linearly to 0: its value at ``epoch`` (0-based)."""
    return config.ent_coef * (1.0 - epoch / config.epochs)


def stop_if_not_finite(losses: np.ndarray, active: np.ndarray, what: str, epoch: int) -> None:
    """``FloatingPointError`` naming the agents whose loss is not finite."""
    bad = np.flatnonzero(active & ~np.isfinite(losses))
    if bad.size:
        agents = "" if len(losses) == 1 else f" of agent(s) {bad.tolist()}"
        raise FloatingPointError(
            f"non-finite {what}{agents} at epoch {epoch}: stopping before it reaches the "
            "weights (the run directory keeps the last checkpoint; try a lower learning "
            "rate)")


# ----------------------------------------------------------------- the training loop
@dataclass
class TrainResult:
    """One agent's trained ``actor`` and ``critic`` (None without one), its ``history``
    (a metrics row per epoch), its ``run_dir`` (None: nothing written) and ``config``."""

    actor: torch.nn.Module
    """the trained policy network (``pg.agents``' actor: ``actor.distribution(obs)``)"""
    critic: torch.nn.Module | None
    """the successor-feature critic (k outputs), None for reward-to-go"""
    history: list[dict]
    """one metrics row per epoch, as in ``metrics.csv`` (``true_return``,
    ``discounted_expected_return``, ``discounted_cvar``, ``kl``, ...)"""
    run_dir: Path | None
    """where the run was written (None: nothing written)"""
    config: Config
    """the run's settings"""


def train(config: Config, run_dir=None, spec: PosteriorSpec | None = None,
          env_fn: Callable[[], gym.Env] | None = None, progress: bool = True,
          resume: bool = False, epoch_callback=None,
          vector_env_fn: Callable[[int], gym.vector.VectorEnv] | None = None,
          threads: int | None = DEFAULT_THREADS,
          estimator: Estimator | None = None, warm_start=None) -> TrainResult:
    """Train one BROIL policy: ``train_batch([config], [run_dir], ...)``'s one result.

    Parameters
    ----------
    config : Config
        The run's settings (``pg.Config``: environment, posterior, algorithm, alpha, lam,
        budget, ...).
    run_dir : path or None
        Where the run is written (``config.json``, ``metrics.csv``, ``checkpoint.pt``,
        ``policy.pt``); None writes nothing.
    spec : PosteriorSpec or None
        Overrides ``config.posterior``.
    env_fn : callable or None
        ``env_fn()`` builds the environment instead of ``gym.make(config.env)``.
    progress : bool
        Show a progress bar.
    resume : bool
        Continue from the checkpoint in ``run_dir`` (``ValueError`` without one).
    epoch_callback : callable or None
        ``epoch_callback(actor, epoch)`` after every epoch's update, ``epoch`` from 1.
    vector_env_fn : callable or None
        ``vector_env_fn(n_envs)`` builds all environments at once, as ``train_batch``.
    threads : int or None
        Torch threads (``pg.threads``; None: as set).
    estimator : Estimator or None
        The returns and policy objective's plug-in, as ``train_batch``.
    warm_start : path or None
        A saved run whose networks this one starts from, as ``train_batch``.

    Returns
    -------
    TrainResult
        The trained ``actor`` and ``critic``, the ``history`` (one metrics row per epoch),
        the ``run_dir`` and the ``config``.

    Raises
    ------
    ValueError
        As ``train_batch``: a bad setting, environment or posterior, a damaged checkpoint.
    """
    if resume and (run_dir is None or not (Path(run_dir) / "checkpoint.pt").exists()):
        raise ValueError(f"cannot resume: no checkpoint in {run_dir}")
    callback = None if epoch_callback is None else (
        lambda actors, epoch: epoch_callback(actors[0], epoch))
    [result] = train_batch([config], None if run_dir is None else [run_dir], spec=spec,
                           env_fn=env_fn, vector_env_fn=vector_env_fn, progress=progress,
                           resume=resume, epoch_callback=callback, threads=threads,
                           estimator=estimator, warm_start=[warm_start])
    return result


def train_batch(configs: list[Config], run_dirs=None, spec: PosteriorSpec | None = None,
                env_fn: Callable[[], gym.Env] | None = None,
                vector_env_fn: Callable[[int], gym.vector.VectorEnv] | None = None,
                progress: bool = False, resume: bool = False, epoch_callback=None,
                threads: int | None = DEFAULT_THREADS,
                estimator: Estimator | None = None, warm_start=None) -> list[TrainResult]:
    """Train K BROIL agents together, one batched network per layer.

    ``configs`` may differ only in alpha, lam and seed (``check_batch``); agent i's run
    is the K = 1 run of ``configs[i]`` to float32 round-off (a batched matrix product
    against a plain one): with discrete actions for the whole run, with continuous ones
    for the first epoch, after which chaotic dynamics (MuJoCo's) amplify the round-off
    into other trajectories of the same policy.

    Parameters
    ----------
    configs : list of Config
        K settings, alike but for alpha, lam and seed.
    run_dirs : list of paths or None
        One directory per agent, each held exclusively while training
        (``broil.io.exclusive_directory``: a second writer gets ``DirectoryBusy``) and
        written as ``config.json``, ``metrics.csv``, ``checkpoint.pt`` every
        ``checkpoint_every`` epochs and ``policy.pt``; None writes nothing.
    spec : PosteriorSpec or None
        Overrides the configs' posterior.
    env_fn : callable or None
        ``env_fn()`` builds one environment instead of ``gym.make(config.env)``.
    vector_env_fn : callable or None
        ``vector_env_fn(n_envs)`` builds all of them at once (one agent only: a vector
        environment with same-step autoreset that puts the features in ``info`` itself,
        like ``TabularVectorEnv``).
    progress : bool
        Show a progress bar.
    resume : bool
        Each agent whose directory holds a checkpoint goes on from it, as if it had not
        stopped, the others start afresh; agents that stopped at different epochs are
        trained as one group per epoch they resume from.
    epoch_callback : callable or None
        ``epoch_callback(actors, epoch)`` gets the K actor modules after every epoch's
        update (``epoch`` counted from 1).
    threads : int or None
        Torch threads (``pg.threads``; None: as set).
    estimator : Estimator or None
        The plug-in that gives the epoch's returns and policy objective (``pg.estimators``;
        default ``Estimator()``, psi from the batch's episodes).
    warm_start : list of paths or None
        Per agent, a run directory (or its ``checkpoint.pt`` / ``policy.pt``) whose actor,
        observation statistics and, from a checkpoint, critic the agent starts from instead
        of fresh networks (same environment, hidden sizes and k); its optimiser starts
        afresh. None entries, and agents resumed from their own checkpoint, start as
        usual. What continues a policy under a changed posterior (``broil.active``'s
        rounds), which ``resume`` refuses.

    Returns
    -------
    list of TrainResult
        One per config, in order.

    Raises
    ------
    ValueError
        Before anything is written, for configs or run directories that do not form a
        batch, an unregistered ``config.posterior`` (without ``spec``) or ``config.env``
        (without ``env_fn`` / ``vector_env_fn``), a posterior whose features the
        environment does not give, ``vector_env_fn`` with K > 1 or making other than
        ``config.n_envs`` environments, ``tensorboard`` without run directories or the
        package, threads that are not a positive integer or None; and when resuming from a
        damaged checkpoint or one written for another config or estimator, or warm-starting
        from a run whose networks do not fit.
    FloatingPointError
        For non-finite feature sums or losses.
    """
    configs = check_batch(configs)
    run_dirs = check_run_dirs(run_dirs, len(configs))
    warm_start = [None] * len(configs) if warm_start is None else list(warm_start)
    if len(warm_start) != len(configs):
        raise ValueError(f"warm_start must have one entry per config ({len(configs)}), got "
                         f"{len(warm_start)}")
    check_threads(threads)
    spec = spec or get_posterior(configs[0].posterior)
    estimator = estimator if estimator is not None else Estimator()
    if env_fn is None and vector_env_fn is None:
        check_env_id(configs[0].env)
    if vector_env_fn is not None and len(configs) > 1:
        raise ValueError("vector_env_fn builds one agent's environments: pass env_fn (or "
                         "nothing) to train several agents together")
    if configs[0].tensorboard:
        if None in run_dirs:
            raise ValueError("tensorboard=True needs run_dirs: one directory per agent")
        tensorboard_writer_class()
    with torch_threads(threads), ExitStack() as held:
        envs = (vector_env_fn(configs[0].n_envs) if vector_env_fn is not None
                else make_vector_env(configs[0], spec, env_fn,
                                     len(configs) * configs[0].n_envs))
        held.callback(envs.close)
        if envs.num_envs != len(configs) * configs[0].n_envs:
            raise ValueError(f"vector_env_fn made {envs.num_envs} environments, "
                             f"config.n_envs is {configs[0].n_envs}")
        check_features(envs, spec)
        estimator.check(configs[0], envs)
        for run_dir in run_dirs:
            if run_dir is not None:
                held.enter_context(exclusive_directory(run_dir))
        states = [None] * len(configs)
        if resume:
            for i, (c, run_dir) in enumerate(zip(configs, run_dirs, strict=True)):
                path = None if run_dir is None else run_dir / "checkpoint.pt"
                if path is not None and path.exists():
                    states[i] = (path, read_checkpoint(path, c, estimator))
        results = [None] * len(configs)
        starts = [0 if st is None else int(st[1]["epoch"]) for st in states]
        groups = [[i for i, s in enumerate(starts) if s == start]
                  for start in sorted(set(starts))]
        for group in groups:  # one group per epoch the agents resume from
            if len(groups) > 1:  # each group on environments of its own size
                envs = make_vector_env(configs[0], spec, env_fn,
                                       len(group) * configs[0].n_envs)
                held.callback(envs.close)
            trained = _train([configs[i] for i in group], [run_dirs[i] for i in group],
                             spec, envs, progress, [states[i] for i in group],
                             starts[group[0]], epoch_callback, estimator,
                             [warm_start[i] for i in group])
            for i, result in zip(group, trained, strict=True):
                results[i] = result
        return results


def check_features(envs, spec: PosteriorSpec) -> None:
    """One step of every environment, to check that it gives the posterior's features
    before anything is written: ``ValueError`` (``FeatureReward``'s, naming the posterior
    and the environment) when the feature function does not fit it, or when it gives
    other than the posterior's k features. Every epoch resets the environments with its
    own seeds, so this step changes nothing of the run."""
    envs.action_space.seed(0)
    envs.reset(seed=0)
    _, _, terminated, truncated, info = envs.step(envs.action_space.sample())
    width = step_features(info, terminated | truncated).shape[-1]
    if width != spec.posterior.k:
        raise ValueError(f"the posterior {spec.name!r} weighs {spec.posterior.k} features "
                         f"but the environment gives {width}")


def _train(configs, run_dirs, spec, envs, progress, states, start_epoch, epoch_callback,
           estimator, warm_start):
    config = configs[0]  # every field but alpha, lam and seed is the same for all agents
    K, k = len(configs), spec.posterior.k
    estimator.start(configs, envs, spec.posterior)
    actors, critics, generators = make_agents(configs, envs, k,
                                              estimator.learned_critic(config))
    warm_start_agents(warm_start, states, actors, critics)
    histories = restore_agents(states, actors, critics, generators, estimator)
    agents = StackedAgents(actors, None if critics[0] is None else critics)
    pi_opt = StackedAdam(agents.pi_parameters(), lr=config.pi_lr)
    vf_opt = None if agents.vf is None else StackedAdam(agents.vf.parameters(), lr=config.vf_lr)
    restore_optimizers(states, agents, pi_opt, vf_opt)
    for c, run_dir in zip(configs, run_dirs, strict=True):
        if run_dir is not None:
            runs.write_config(run_dir, dataclasses.asdict(c) | {"posterior_spec":
                                                                spec.to_record()})
    writer_class = tensorboard_writer_class() if config.tensorboard else None
    writers = [writer_class(log_dir=str(d / "tensorboard")) if writer_class else None
               for d in run_dirs]
    bar = progress_bar(config, K, start_epoch) if progress else None

    for epoch in range(start_epoch, config.epochs):
        t0 = time.perf_counter()
        if config.anneal_lr:
            fraction = 1.0 - epoch / config.epochs
            pi_opt.set_lr(fraction * config.pi_lr)
            if vf_opt is not None:
                vf_opt.set_lr(fraction * config.vf_lr)
        batch = collect(envs, agents, generators, configs, epoch, k)
        for i, eps in enumerate(batch["episodes"]):
            if not np.all(np.isfinite(eps["features"])):
                who = "" if K == 1 else f" of agent {i}"
                raise FloatingPointError(f"non-finite feature sums{who} at epoch {epoch}: "
                                         "check the feature function (the weights were "
                                         "not updated)")
        stats = estimator.returns(batch, agents)
        if config.normalize_obs:
            agents.refresh_normalizers(batch)
        steps = Steps.of(batch)
        objective = estimator.objective(batch, steps, stats, agents)
        losses = update(agents, pi_opt, vf_opt, steps, objective, config, epoch)
        estimator.after_update(agents, epoch)
        seconds = time.perf_counter() - t0
        for i, run_dir in enumerate(run_dirs):
            # seconds is the whole epoch's: steps_per_second is this agent's share
            row = epoch_row(config, epoch, batch["episodes"][i], stats[i], losses[i],
                            seconds)
            histories[i].append(row)
            if writers[i] is not None:
                for key, value in row.items():
                    writers[i].add_scalar(key, value, row["steps"])
            if run_dir is not None:
                runs.write_metrics(run_dir / "metrics.csv", histories[i])
        if epoch_callback is not None:
            agents.write_back()
            epoch_callback(actors, epoch + 1)
        if checkpoint_due(config, epoch) and any(d is not None for d in run_dirs):
            agents.write_back()
            save_checkpoints(configs, run_dirs, epoch + 1, agents, pi_opt, vf_opt,
                             generators, histories, estimator)
        if bar is not None:
            show_progress(bar, histories)
    if bar is not None:
        bar.close()
    agents.write_back()
    estimator.finish(agents)
    for writer in writers:
        if writer is not None:
            writer.close()
    for actor, c, run_dir in zip(actors, configs, run_dirs, strict=True):
        if run_dir is not None:
            save_policy(run_dir / "policy.pt", actor, c, spec, envs)
    return [TrainResult(actors[i], critics[i], histories[i], run_dirs[i], configs[i])
            for i in range(K)]


def make_agents(configs: list[Config], envs, k: int, learned_critic: bool):
    """Each agent's actor, critic (None without a learned critic) and action generator:
    agent i's networks are built right after ``torch.manual_seed(seed_i)``, the actor
    first, and its generator starts from the random state that follows (a plain run would
    draw its actions from there). The caller's random state is left as it was."""
    obs_dim = int(np.prod(envs.single_observation_space.shape))
    actors, critics, generators = [], [], []
    with torch.random.fork_rng(devices=[]):
        for c in configs:
            torch.manual_seed(c.seed)
            actor = make_actor(envs.single_action_space, obs_dim, c.hidden, c.normalize_obs)
            actors.append(actor)
            # the critic shares the actor's normaliser (one set of statistics)
            critics.append(SuccessorCritic(obs_dim, k, c.hidden, actor.obs_norm if
                                           c.normalize_obs else None)
                           if learned_critic else None)
            generators.append(torch.Generator().set_state(torch.get_rng_state()))
    return actors, critics, generators


def warm_start_agents(paths, states, actors, critics) -> None:
    """Load agent i's actor (and, from a checkpoint, its critic) from ``paths[i]`` (a run
    directory, its ``checkpoint.pt`` or its ``policy.pt``) where it is given and the agent
    is not resumed (``states[i]`` None); ``ValueError`` naming the file when it is missing
    or its networks do not fit the agent's."""
    for i, path in enumerate(paths):
        if path is None or states[i] is not None:
            continue
        path = Path(path)
        if path.is_dir():
            path = next((path / n for n in ("checkpoint.pt", "policy.pt")
                         if (path / n).exists()), path / "policy.pt")
        state = runs.load_torch(path, "warm-start run", "train that run first, or give "
                                "another")
        try:
            actors[i].load_state_dict(state["actor"])
            if critics[i] is not None and "critic" in state:
                critics[i].load_state_dict(state["critic"])
        except (KeyError, RuntimeError) as exc:
            raise ValueError(f"cannot warm-start from {path}: its networks do not fit this "
                             f"run's (environment, hidden sizes, k): {exc}") from None


def restore_agents(states, actors, critics, generators, estimator) -> list[list[dict]]:
    """Load each resumed agent's modules, generator and estimator state from its
    checkpoint (``states[i]``: (path, state) or None); returns the agents' histories so
    far. The modules come first: the stacks copy them."""
    histories = [[] for _ in actors]
    for i, state in enumerate(states):
        if state is None:
            continue
        path, state = state
        with reading(path, CHECKPOINT, CHECKPOINT_FIX):
            actors[i].load_state_dict(state["actor"])
            if critics[i] is not None:
                critics[i].load_state_dict(state["critic"])
            generators[i].set_state(state["torch_rng"])
            histories[i] = list(state["history"])
            estimator.load(i, state.get("estimator"))
    return histories


def restore_optimizers(states, agents: StackedAgents, pi_opt: StackedAdam,
                       vf_opt: StackedAdam | None) -> None:
    """Load each resumed agent's Adam moments and step counts into the stacked ones."""
    for i, state in enumerate(states):
        if state is None:
            continue
        path, state = state
        with reading(path, CHECKPOINT, CHECKPOINT_FIX):
            pi_opt.load_agent_state(i, state["pi_opt"], agents.pi_layout(i))
            if vf_opt is not None:
                vf_opt.load_agent_state(i, state["vf_opt"], agents.vf_layout(i))


def save_checkpoints(configs, run_dirs, epochs_done: int, agents: StackedAgents,
                     pi_opt: StackedAdam, vf_opt: StackedAdam | None, generators,
                     histories, estimator) -> None:
    """Every agent's ``checkpoint.pt`` in its run directory (those with one), the modules
    written back first."""
    for i, (c, run_dir) in enumerate(zip(configs, run_dirs, strict=True)):
        if run_dir is None:
            continue
        actor = agents.actors[i]
        critic = None if vf_opt is None else agents.critics[i]
        save_checkpoint(
            run_dir / "checkpoint.pt", c, epochs_done, actor,
            pi_opt.agent_state(i, list(actor.parameters()), agents.pi_layout(i)), critic,
            None if vf_opt is None else vf_opt.agent_state(
                i, list(critic.parameters()), agents.vf_layout(i)),
            generators[i].get_state(), histories[i], estimator.record(), estimator.state(i))


def progress_bar(config: Config, n_agents: int, start_epoch: int):
    """A tqdm bar over the epochs."""
    from tqdm.auto import tqdm

    who = (f"alpha={config.alpha} lam={config.lam}" if n_agents == 1
           else f"x {n_agents} agents")
    return tqdm(total=config.epochs, initial=start_epoch, unit="epoch",
                desc=f"BROIL-{config.algo.upper()} {who}")


def show_progress(bar, histories) -> None:
    """Advance ``bar`` by an epoch, with the last epoch's true return per episode (and for
    one agent its discounted risk, CVaR or entropic, and KL), named as ``metrics.csv``
    names them."""
    bar.update(1)
    last = [h[-1] for h in histories]
    if len(last) == 1:
        risk = "discounted_erm" if "discounted_erm" in last[0] else "discounted_cvar"
        bar.set_postfix({"true_return": f"{last[0]['true_return']:.1f}",
                         risk: f"{last[0][risk]:.2f}", "kl": f"{last[0]['kl']:.4f}"})
    else:
        bar.set_postfix(true_return=" / ".join(f"{r['true_return']:.0f}" for r in last))


def epoch_row(config: Config, epoch: int, eps: dict, stats: dict, losses: dict,
              seconds: float) -> dict:
    """The metrics row of one epoch (``metrics.csv``, the history): the finished episodes'
    true return and length, the batch's ``discounted_*`` BROIL summary, the losses, speed.
    Numpy scalars become Python numbers: the checkpoint holds plain data only."""
    row = {
        "epoch": epoch + 1, "steps": (epoch + 1) * config.steps_per_epoch,
        "true_return": float(np.mean(eps["true_return"])) if len(eps["true_return"])
        else float("nan"),
        "episode_length": float(np.mean(eps["length"])) if len(eps["length"])
        else float("nan"),
        "episodes": len(eps["length"]),
        **{f"discounted_{key}": stats[key]
           for key in ("expected_return", "cvar", "var", "objective")
           + (("erm",) if config.risk == "erm" else ())}, **losses,
        "steps_per_second": config.steps_per_epoch / seconds, "seconds": seconds,
    }
    return {key: v.item() if isinstance(v, np.generic) else v for key, v in row.items()}


def tensorboard_writer_class():
    """``torch.utils.tensorboard.SummaryWriter``; ``ValueError`` without the package."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as exc:
        raise ValueError("tensorboard=True needs the tensorboard package "
                         "(pip install tensorboard)") from exc
    return SummaryWriter


# ----------------------------------------------------------------- checkpoints, policies
CHECKPOINT, CHECKPOINT_FIX = "broil checkpoint", "delete it and train again"


def checkpoint_due(config: Config, epoch: int) -> bool:
    """Whether a checkpoint is written after ``epoch`` (0-based)."""
    return (epoch + 1) % config.checkpoint_every == 0 or epoch + 1 == config.epochs


def save_checkpoint(path, config: Config, epochs_done: int, actor, pi_opt_state: dict,
                    critic, vf_opt_state: dict | None, rng_state: torch.Tensor,
                    history: list, estimator_record: dict | None = None,
                    estimator_state: dict | None = None) -> None:
    """``checkpoint.pt`` (atomic, plain data): everything a resumed run needs to go on as
    if it had not stopped. ``pi_opt_state`` / ``vf_opt_state`` are ``torch.optim.Adam``
    state dicts; ``rng_state`` the generator the agent draws its actions from;
    ``estimator_record`` / ``estimator_state`` the estimator's settings and this agent's
    state (``pg.estimators.Estimator.record`` / ``state``)."""
    runs.save_torch(path, {
        "config": dataclasses.asdict(config), "epoch": epochs_done,
        "actor": actor.state_dict(), "pi_opt": pi_opt_state,
        "critic": None if critic is None else critic.state_dict(), "vf_opt": vf_opt_state,
        "torch_rng": rng_state, "history": history, "estimator_record": estimator_record,
        "estimator": estimator_state,
    })


def read_checkpoint(path, config: Config, estimator: Estimator | None = None) -> dict:
    """The state ``save_checkpoint`` wrote; ``ValueError`` for a damaged or foreign file,
    one written for another config (a field that ``Config`` gained since is taken at its
    default, so older runs still resume) or with another estimator's settings."""
    state = runs.load_torch(path, CHECKPOINT, CHECKPOINT_FIX)
    saved = state.get("config") if isinstance(state, dict) else None
    if isinstance(saved, dict):
        saved = config_record(saved, str(path))
    if saved != dataclasses.asdict(config):
        raise ValueError(f"cannot resume from {path}: the config differs from the "
                         "checkpoint's")
    estimator = estimator if estimator is not None else Estimator()
    recorded = state.get("estimator_record") or Estimator().record()
    if recorded != estimator.record():
        raise ValueError(f"cannot resume from {path}: it was trained with the estimator "
                         f"{recorded}, not {estimator.record()}")
    return state


POLICY, POLICY_FIX = "broil policy", "retrain, or delete the run directory"


def save_policy(path, actor, config: Config, spec: PosteriorSpec, envs) -> Path:
    """``policy.pt``: the actor, the config (environment id and options included), the
    posterior and the action space as data (``PosteriorSpec.to_record``,
    ``space_record``), all that evaluation needs."""
    return runs.save_torch(path, {
        "actor": actor.state_dict(), "config": dataclasses.asdict(config),
        "posterior": spec.to_record(),
        "action_space": space_record(envs.single_action_space), "obs_dim":
        int(np.prod(envs.single_observation_space.shape)),
    })


def space_record(space: gym.Space) -> dict:
    """An action space as plain data (a pickled gymnasium Space would need code to load).
    ``ValueError`` for a space that is neither ``Discrete`` nor ``Box``."""
    if isinstance(space, gym.spaces.Discrete):
        return {"type": "discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, gym.spaces.Box):
        return {"type": "box", "low": space.low.tolist(), "high": space.high.tolist(),
                "shape": list(space.shape), "dtype": str(space.dtype)}
    raise ValueError(f"unsupported action space {space}")


def space_from_record(record: dict) -> gym.Space:
    """The action space ``space_record`` describes; ``ValueError`` for a ``type`` other
    than ``"discrete"`` or ``"box"``."""
    if record["type"] == "discrete":
        return gym.spaces.Discrete(record["n"], start=record["start"])
    if record["type"] == "box":
        dtype = np.dtype(record["dtype"])
        return gym.spaces.Box(np.array(record["low"], dtype), np.array(record["high"], dtype),
                              tuple(record["shape"]), dtype)
    raise ValueError(f"unknown action space type {record['type']!r}")


def load_run(path, spec: PosteriorSpec | None = None):
    """Reopen a saved run: its actor, config and posterior.

    Parameters
    ----------
    path : path
        A ``policy.pt`` file or a run directory holding one.
    spec : PosteriorSpec or None
        The posterior to use; default the one stored in the run (runs written before it
        was stored fall back to ``config.posterior``'s registered name).

    Returns
    -------
    tuple
        ``(actor, Config, PosteriorSpec)``; the actor is in eval mode.

    Raises
    ------
    ValueError
        When there is no ``policy.pt`` at ``path``, when the file is damaged or not a broil
        policy (not plain data, a config or action space that cannot be rebuilt, weights
        that do not fit the actor), when the stored posterior cannot be rebuilt (its feature
        function is not registered), or when the fallback name is not registered.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "policy.pt"
    if not path.exists():
        raise ValueError(f"no saved policy at {path}")
    state = runs.load_torch(path, POLICY, POLICY_FIX)
    with reading(path, POLICY, POLICY_FIX):  # plain data, but maybe not a broil policy
        config = Config(**config_record(state["config"], str(path)))
        actor = make_actor(space_from_record(state["action_space"]), state["obs_dim"],
                           config.hidden, config.normalize_obs)
        actor.load_state_dict(state["actor"])
    actor.eval()
    if spec is None and "posterior" in state:
        spec = PosteriorSpec.from_record(state["posterior"], where=str(path))
    return actor, config, spec or get_posterior(config.posterior)


def load_policy(path):
    """Reopen a saved policy: ``load_run`` without the posterior.

    Parameters
    ----------
    path : path
        A ``policy.pt`` file or a run directory holding one.

    Returns
    -------
    tuple
        ``(actor, Config)``.

    Raises
    ------
    ValueError
        As ``load_run``.
    """
    actor, config, _ = load_run(path)
    return actor, config
