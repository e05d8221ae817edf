"""pg.tabular against the exact LP, and the gymnasium view of a TabularMDP."""

import numpy as np
import pytest
from helpers import collect_one, random_instance, random_policy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from broil import TabularMDP
from broil.app.agreement import policy_gap as relative_gap
from broil.envs import lava_corridor, mdp_and_posterior
from broil.envs.posteriors import info_phi_features
from broil.envs.tabular_gym import TabularGymEnv, TabularVectorEnv
from broil.envs.wrappers import FeatureReward
from pg import Config, TabularPolicy, run_episodes, tabular, train
from pg.estimators import Estimator


# derandomized: the same handful of examples on every machine, so CI is reproducible
@pytest.mark.slow
@settings(max_examples=4, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.sampled_from([0.0, 0.5, 0.9, 0.95]),
       st.sampled_from([0.0, 0.25, 0.5, 1.0]))
def test_exact_method_matches_the_lp_on_random_mdps(seed, alpha, lam):
    mdp, post = random_instance(5, 3, 3, 6, seed, concentration=0.5)
    policy = tabular.train(mdp, post, alpha, lam, method="exact")
    assert relative_gap(mdp, post, policy, alpha, lam) < 1e-3


def test_certified_gap_by_hand():
    """(bound - value) / (bound - uniform), 0 at the bound, inf without one."""
    assert tabular.certified_gap(10.0, 9.0, 0.0) == pytest.approx(0.1)
    assert tabular.certified_gap(-1.0, -2.0, -5.0) == pytest.approx(0.25)
    assert tabular.certified_gap(3.0, 3.0, 1.0) == 0.0
    assert tabular.certified_gap(np.inf, 1.0, 0.0) == np.inf


@pytest.mark.parametrize("env, alpha, lam", [("lava", 0.95, 0.5), ("lava", 0.5, 0.75),
                                             ("random-mdp", 0.9, 0.25)])
def test_exact_method_stops_at_a_certified_gap_that_bounds_the_lp_gap(env, alpha, lam):
    """The exact method's stopping rule: its upper bound is at least the LP optimum, its
    certificate at least the relative gap to the LP (a second algorithm), and at a loose
    tolerance it stops well before its iteration budget."""
    from broil.evaluation import evaluate_policy
    from lp import solve_broil

    mdp, post = mdp_and_posterior(env)
    history = []
    policy, bound = tabular._exact_natural_gradient(
        mdp, post, alpha, lam, 3000, *tabular.EXACT_STEPS[1], history, 1e-2)
    optimum = solve_broil(mdp, post, alpha, lam).objective
    uniform = evaluate_policy(mdp, post, np.full(policy.shape, 1 / policy.shape[1]),
                                      alpha, lam).objective
    value = evaluate_policy(mdp, post, policy, alpha, lam).objective
    assert bound >= optimum - 1e-7 * max(1.0, abs(optimum))
    certificate = tabular.certified_gap(bound, value, uniform)
    assert relative_gap(mdp, post, policy, alpha, lam) <= certificate + 1e-9 <= 1e-2 + 1e-9
    assert len(history) < 3000


# Two settings of each agreement environment where the sampled methods reach the LP's
# optimum at pg.tabular.train's defaults (docs/lp-vs-pg.md, docs/agreement/linear/): the
# lava corridor and the gridworld get there in a fifth of the default epochs; the
# discretised PointBot (horizon 917) and the random MDP get them all. The random MDP's
# settings are a risk-averse one without the ties of its other risk-averse optima, and a
# risk-neutral one (lam = 1), where the (64, 64) networks of before stopped at 0.026.
CONVERGING = [("lava", 0.9, 0.0, 0.2), ("lava", 0.95, 0.5, 0.2), ("gridworld", 0.0, 0.0, 0.2),
              ("gridworld", 0.9, 1.0, 0.2), ("pointbot-grid", 0.5, 0.75, 1.0),
              ("pointbot-grid", 0.95, 0.5, 1.0), ("random-mdp", 0.5, 0.75, 1.0),
              ("random-mdp", 0.9, 1.0, 1.0)]
TARGET = {"ppo": 0.02, "vpg": 0.02, "rtg": 0.05}


@pytest.mark.slow
@pytest.mark.parametrize("env_name, alpha, lam, budget, method", [
    (*setting, method) for setting in CONVERGING for method in TARGET
    if method != "rtg" or setting[0] in ("lava", "random-mdp")])
def test_sampled_methods_reach_the_lp_optimum(env_name, alpha, lam, budget, method):
    mdp, post = mdp_and_posterior(env_name)
    epochs = round(budget * tabular.SAMPLED_DEFAULTS[method]["epochs"])
    policy = tabular.train(mdp, post, alpha, lam, method=method, seed=0, epochs=epochs)
    assert relative_gap(mdp, post, policy, alpha, lam) < TARGET[method]


@pytest.mark.slow
def test_ppo_surrogate_weights_settle_a_tail_of_half_a_hypothesis():
    """Gridworld alpha 0.99: the tail is half of one of 50 hypotheses, and which one it is
    changes inside an epoch's PPO steps; PPO with the BROIL weights re-computed before
    every step (surrogate weights, the default) gets within target of the LP (with the
    epoch's weights kept fixed it stopped at 0.038: docs/lp-vs-pg.md)."""
    mdp, post = mdp_and_posterior("gridworld")
    policy = tabular.train(mdp, post, 0.99, 0.75, method="ppo", seed=0)
    assert relative_gap(mdp, post, policy, 0.99, 0.75) < TARGET["ppo"]


@pytest.mark.slow
def test_ppo_reaches_a_tied_optimum_with_counted_psi():
    """Random MDP (0.9, 0): at the LP optimum all ten hypotheses' returns are 0, so the gap
    follows the error of psi; with psi from the count model of all epochs
    (``CountModel``, the default) PPO gets within target (with each batch's episode mean,
    error about 0.27, it stopped at 0.213: docs/lp-vs-pg.md)."""
    mdp, post = mdp_and_posterior("random-mdp")
    policy = tabular.train(mdp, post, 0.9, 0.0, method="ppo", seed=0)
    assert relative_gap(mdp, post, policy, 0.9, 0.0) < TARGET["ppo"]


@pytest.mark.slow
def test_ppo_settles_where_the_hypotheses_tie_with_fewer_larger_epochs():
    """Random MDP (0.9, 0.75), where the hypotheses tie at the optimum: all-action PPO in
    50 epochs of 8,000 steps (the default) gets within target (in 100 epochs of 4,000 it
    wandered 0.001-0.04 between epochs and stopped at 0.026: docs/lp-vs-pg.md)."""
    mdp, post = mdp_and_posterior("random-mdp")
    policy = tabular.train(mdp, post, 0.9, 0.75, method="ppo", seed=0)
    assert relative_gap(mdp, post, policy, 0.9, 0.75) < TARGET["ppo"]


@pytest.mark.slow
def test_vpg_reaches_a_tied_optimum_with_more_smaller_epochs():
    """Random MDP (0.9, 0.25), all ten hypotheses tied at the optimum: VPG, one step per
    epoch, gets within target in 800 epochs of 500 steps (the default; in 100 epochs of
    4,000 it stopped at 0.098)."""
    mdp, post = mdp_and_posterior("random-mdp")
    policy = tabular.train(mdp, post, 0.9, 0.25, method="vpg", seed=0)
    assert relative_gap(mdp, post, policy, 0.9, 0.25) < TARGET["vpg"]



@pytest.mark.slow
@pytest.mark.parametrize("method", ["vpg", "ppo"])
def test_all_actions_leave_the_gridworld_plateau(method):
    """Gridworld (0.5, 0.5), seed 1: every action's advantage from the count model
    (``all_actions=True``, the default) removes the action draws' noise, and VPG and PPO
    get within target (with the sampled action's advantage both stopped at 0.123, a fixed
    point most seeds reached though the exact gradient there is not small)."""
    mdp, post = mdp_and_posterior("gridworld")
    policy = tabular.train(mdp, post, 0.5, 0.5, method=method, seed=1)
    assert relative_gap(mdp, post, policy, 0.5, 0.5) < TARGET[method]

@pytest.mark.slow
def test_gym_view_monte_carlo_return_matches_exact_return():
    """Discounted feature sums of sampled episodes estimate mu of the policy, unbiased
    (episodes played by the shared roll-out loop, ``pg.run_episodes``)."""
    rng = np.random.default_rng(0)
    S, A, k = 4, 2, 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    P[3] = 0.0
    P[3, :, 3] = 1.0  # state 3 absorbing with zero features: episodes terminate there
    phi = rng.normal(size=(S, A, k))
    phi[3] = 0.0
    mdp = TabularMDP(P, [0.5, 0.5, 0.0, 0.0], 0.8, phi)
    policy = rng.dirichlet(np.ones(A), size=S)
    env = FeatureReward(TabularGymEnv(mdp, horizon=200), info_phi_features)
    episodes = run_episodes(TabularPolicy(policy), env, 4000, seed=0, gamma=mdp.gamma)
    sums = np.array([e["discounted_features"] for e in episodes])
    exact = mdp.feature_expectations(policy)
    stderr = sums.std(axis=0) / np.sqrt(len(sums))
    assert np.all(np.abs(sums.mean(axis=0) - exact) < 4 * stderr)


def test_roll_outs_are_reproducible_from_the_seed():
    env = lava_corridor()
    gym_env = FeatureReward(TabularGymEnv(env.mdp, horizon=50), info_phi_features)
    uniform = TabularPolicy(np.full((env.mdp.n_states, env.mdp.n_actions), 0.25))
    first, again, other = (run_episodes(uniform, gym_env, 5, seed=s) for s in (3, 3, 4))
    assert [e["length"] for e in first] == [e["length"] for e in again]
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a["features"], b["features"])
    assert any(not np.array_equal(a["features"], b["features"])
               for a, b in zip(first, other, strict=True))
    steps = run_episodes(uniform, gym_env, 5, seed=3, record_steps=True, record_obs=True)
    for i, (a, b) in enumerate(zip(first, steps, strict=True)):  # the same, steps kept
        assert b["step_features"].shape == (a["length"], env.mdp.k)
        np.testing.assert_allclose(b["step_features"].sum(axis=0), a["features"])
        assert b["step_true_rewards"].sum() == pytest.approx(a["true_return"])
        # the reset's observation, then each step's; one action a step
        reset_obs, _ = gym_env.reset(seed=3 + i)
        np.testing.assert_array_equal(b["step_observations"][0], np.ravel(reset_obs))
        np.testing.assert_array_equal(b["step_observations"][1:],
                                      b["observations"].reshape(a["length"], -1))
        assert b["step_actions"].shape == (a["length"], 1)
        # each step's features are the MDP's phi of the (state left, action taken)
        states = b["step_observations"][:-1].argmax(axis=1)
        actions = b["step_actions"][:, 0].astype(int)
        np.testing.assert_allclose(b["step_features"], env.mdp.features[states, actions])


@pytest.mark.slow
def test_sampled_methods_take_their_own_default_epochs():
    """VPG and reward-to-go take one step per epoch, so their defaults split the budget
    into more epochs than PPO's; ``train`` runs ``SAMPLED_DEFAULTS[method]["epochs"]``
    unless told (one ``history`` entry per epoch)."""
    env = lava_corridor()
    history: list[float] = []
    tabular.train(env.mdp, env.posterior, 0.9, 0.5, method="rtg", steps_per_epoch=40,
                  history=history)
    assert len(history) == tabular.SAMPLED_DEFAULTS["rtg"]["epochs"] == 400
    history.clear()
    tabular.train(env.mdp, env.posterior, 0.9, 0.5, method="rtg", epochs=3,
                  steps_per_epoch=40, history=history)
    assert len(history) == 3


def test_bad_method():
    env = lava_corridor()
    with pytest.raises(ValueError, match="method must be one of"):
        tabular.train(env.mdp, env.posterior, 0.9, 0.5, method="sgd")
    with pytest.raises(ValueError, match="configuration must be one of"):
        tabular.train(env.mdp, env.posterior, 0.9, 0.5, method="ppo", configuration="deep")
    with pytest.raises(ValueError, match="all_actions: options of the tabular"):
        tabular.train(env.mdp, env.posterior, 0.9, 0.5, method="vpg", configuration="general",
                      all_actions=True, average_last=0.2)


# the fields a general-configuration run sets; every other one is pg.Config's default
GENERAL_SET = {"env", "posterior", "algo", "alpha", "lam", "gamma", "seed", "epochs",
               "steps_per_epoch"}


@pytest.mark.parametrize("method", ["ppo", "vpg", "rtg"])
def test_general_configuration_is_pg_train_with_config_defaults(method, monkeypatch):
    """``configuration="general"`` reaches ``pg.train`` with no estimator plug-in and a
    ``Config`` whose fields are its defaults but the problem and the budget (the tabular
    configuration's epochs and steps per epoch), so the agreement rows it makes are those
    of the figures' configuration; the policy it returns is a distribution per state."""
    seen = {}

    def spy(config, **kwargs):
        seen["config"], seen["estimator"] = config, kwargs.get("estimator")
        return train(config, **kwargs)

    monkeypatch.setattr(tabular, "pg_train", spy)
    env = lava_corridor()
    policy = tabular.train(env.mdp, env.posterior, 0.9, 0.5, method=method, epochs=2,
                           configuration="general")
    config, defaults = seen["config"], Config()
    assert seen["estimator"] is None
    differ = {f for f in GENERAL_SET | set(vars(config)) if getattr(config, f)
              != getattr(defaults, f)}
    assert differ <= GENERAL_SET and config.hidden == (64, 64)
    assert (config.epochs, config.steps_per_epoch) == (
        2, tabular.SAMPLED_DEFAULTS[method]["steps_per_epoch"])
    assert config.algo == method and config.gamma == env.mdp.gamma
    assert policy.shape == (env.mdp.n_states, env.mdp.n_actions)
    np.testing.assert_allclose(policy.sum(axis=1), 1.0, rtol=1e-6)
    # the tabular configuration of the same call does pass its plug-in and its defaults
    tabular.train(env.mdp, env.posterior, 0.9, 0.5, method=method, epochs=1)
    assert isinstance(seen["estimator"], tabular.CountModel)
    assert seen["config"].hidden == tabular.SAMPLED_DEFAULTS[method]["hidden"]
    # the general estimator's own options give the general estimator, with them
    seen.clear()
    general = {"average_last": 0.2, "mu_smoothing": 0.5} | (
        {"surrogate_weights": True} if method == "ppo" else {})
    tabular.train(env.mdp, env.posterior, 0.9, 0.5, method=method, epochs=1,
                  configuration="general", **general)
    assert type(seen["estimator"]) is Estimator
    assert seen["estimator"].record() == {"estimator": "Estimator", "average_last": 0.2,
                                          "surrogate_weights": method == "ppo",
                                          "mu_smoothing": 0.5}
    assert seen["config"].hidden == (64, 64)


# ----------------------------------------------------------------- the vectorised env, psi
def variable_length_mdp():
    """From state 0: w.p. 0.5 a short episode (state 1: feature +1, then the terminal state
    3), w.p. 0.5 a long one (state 2: feature -0.1 per step, leaves for 3 w.p. 0.05)."""
    P = np.zeros((4, 1, 4))
    P[0, 0, [1, 2]] = 0.5
    P[1, 0, 3] = 1.0
    P[2, 0, 2], P[2, 0, 3] = 0.95, 0.05
    P[3, 0, 3] = 1.0
    phi = np.zeros((4, 1, 1))
    phi[1], phi[2] = 1.0, -0.1
    return TabularMDP(P, [1.0, 0, 0, 0], 0.99, phi)


def test_vector_env_steps_like_the_mdp():
    mdp, _ = random_instance(5, 3, 2, 2, seed=4, concentration=0.5)
    env = TabularVectorEnv(mdp, 20_000, horizon=10)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (20_000, 5) and np.all(obs.sum(axis=1) == 1)
    start = obs.argmax(axis=1)
    obs, _, terminated, truncated, info = env.step(np.full(20_000, 2))
    counts = np.bincount(info["final_obs"][start == 1].argmax(axis=1), minlength=5)
    np.testing.assert_allclose(counts / counts.sum(), mdp.transitions[1, 2], atol=0.03)
    np.testing.assert_array_equal(info["features"], mdp.features[start, 2])
    assert not truncated.any()
    for _ in range(9):
        obs, _, terminated, truncated, info = env.step(np.zeros(20_000, int))
    assert truncated.all() and not terminated.any()  # the horizon, then autoreset
    assert np.all(obs.sum(axis=1) == 1) and np.all(info["final_obs"].sum(axis=1) == 1)
    np.testing.assert_array_equal(obs.argmax(axis=1), info["state"])  # the new starts
    again = TabularVectorEnv(mdp, 20_000, horizon=10)
    np.testing.assert_array_equal(again.reset(seed=0)[0], env.reset(seed=0)[0])


@pytest.mark.slow
def test_psi_from_a_window_is_unbiased_when_episode_lengths_vary():
    """Episodes still open at the end of an epoch count, bootstrapped by the critic (here
    the exact successor features): the estimate of mu is unbiased. Only the finished ones
    would over-represent short episodes, which here are the better ones."""
    import torch

    from pg.core import CategoricalActor, SuccessorCritic

    mdp = variable_length_mdp()
    exact = mdp.feature_expectations(np.ones((4, 1)))
    critic = SuccessorCritic(4, 1, hidden=())
    with torch.no_grad():
        critic.net[0].weight.copy_(torch.as_tensor(
            tabular.successor_features(mdp, np.ones((4, 1))).T, dtype=torch.float32))
        critic.net[0].bias.zero_()
    actor = CategoricalActor(4, 1, hidden=(4,))
    config = Config(n_envs=16, steps_per_epoch=16 * 30, gamma=mdp.gamma)
    envs = TabularVectorEnv(mdp, 16, horizon=2_000)
    estimates, finished_only = [], []
    for epoch in range(300):
        batch = collect_one(envs, actor, critic, config, epoch, k=1)
        sums, n_finished = batch["episodes"]["features"], len(batch["episodes"]["length"])
        estimates.append(sums.mean(axis=0)[0])
        finished_only.append(sums[:n_finished].mean(axis=0)[0])
    stderr = np.std(estimates) / np.sqrt(len(estimates))
    assert abs(np.mean(estimates) - exact[0]) < 4 * stderr
    assert np.mean(finished_only) - exact[0] > 10 * stderr  # the inspection paradox


# ----------------------------------------------------------------- psi from counts
def _counted(mdp, epochs, seed=0, n_envs=16, steps=1_600):
    """TransitionCounts of ``epochs`` batches of a fixed stochastic behaviour policy."""
    import torch

    from pg.core import CategoricalActor, TransitionCounts

    torch.manual_seed(seed)
    actor = CategoricalActor(mdp.n_states, mdp.n_actions, hidden=())
    config = Config(n_envs=n_envs, steps_per_epoch=steps, gamma=mdp.gamma, seed=seed)
    envs = TabularVectorEnv(mdp, n_envs, tabular.default_horizon(mdp.gamma))
    counts = TransitionCounts(mdp.n_states, mdp.n_actions, mdp.features.shape[-1])
    for epoch in range(epochs):
        counts.add(collect_one(envs, actor, None, config, epoch, mdp.features.shape[-1]))
    return counts



def _deterministic_mdp(rng, S: int, A: int, k: int) -> TabularMDP:
    """Deterministic transitions (action 0 walks a cycle, so every state is reachable)
    and random features, from state 0."""
    P = np.zeros((S, A, S))
    P[np.arange(S)[:, None], np.arange(A)[None, :], rng.integers(0, S, (S, A))] = 1.0
    P[:, 0, :] = np.roll(np.eye(S), 1, axis=1)
    return TabularMDP(P, np.eye(S)[0], 0.9, rng.normal(size=(S, A, k)))

def test_counts_evaluate_any_policy_exactly_on_a_deterministic_mdp():
    """Deterministic transitions and features: once every reachable (s, a) was sampled the
    counted model is the MDP itself, so the estimate is the exact mu of any policy, also
    of one that never collected a step (off-policy)."""
    rng = np.random.default_rng(0)
    mdp = _deterministic_mdp(rng, 5, 2, 3)
    counts = _counted(mdp, epochs=2)
    for _ in range(3):
        policy = rng.dirichlet(np.ones(2), size=5)
        np.testing.assert_allclose(counts.expected_features(policy, mdp.gamma),
                                   mdp.feature_expectations(policy), rtol=1e-9, atol=1e-9)


def test_counted_action_advantages_are_exact_on_a_deterministic_mdp():
    """The count model's advantage of every action, per feature, is the MDP's own
    (``TabularMDP.advantage`` of each feature as the reward) once every (s, a) was
    sampled; a (s, a) never sampled has advantage 0."""
    rng = np.random.default_rng(3)
    mdp = _deterministic_mdp(rng, 5, 3, 2)
    counts = _counted(mdp, epochs=2)
    policy = rng.dirichlet(np.ones(3), size=5)
    exact = np.stack([mdp.advantage(policy, mdp.features[..., j]) for j in range(2)], -1)
    np.testing.assert_allclose(counts.action_advantages(policy, mdp.gamma), exact,
                               rtol=1e-9, atol=1e-9)

    from pg.core import TransitionCounts

    # one state, action 0 sampled only: action 1 knows nothing and pushes nowhere
    one = TransitionCounts(1, 2, 1)
    one.add({"obs": np.ones((3, 1, 1)), "act": np.zeros((3, 1)),
             "features": np.ones((3, 1, 1)), "terminated": np.zeros((3, 1)),
             "done": np.array([[0.0], [0.0], [1.0]])})
    advantage = one.action_advantages(np.array([[0.5, 0.5]]), 0.5)
    # psi = 1/2 (1 + 1/2 psi) -> psi = 2/3, Q(s, 0) = 1 + 1/2 psi = 4/3, A = 2/3
    np.testing.assert_allclose(advantage[0, :, 0], [2 / 3, 0.0])

def test_counts_converge_to_the_exact_mu_of_another_policy():
    """On a random MDP with stochastic transitions the counted model's mu of a policy
    that collected nothing approaches the exact one as batches accumulate, about like
    1 / sqrt(batches) (64 batches: 1/8 of one batch's error expected)."""
    mdp, _ = random_instance(6, 3, 3, 2, seed=1, concentration=0.5)
    target = random_policy(mdp, seed=5)
    exact = mdp.feature_expectations(target)
    errors = {n: np.abs(_counted(mdp, n).expected_features(target, mdp.gamma) - exact).max()
              for n in (1, 64)}
    assert errors[64] < errors[1] / 4
    assert errors[64] < 0.01 * np.abs(exact).max()


def test_counts_refuse_what_is_not_tabular():
    from pg.core import TransitionCounts

    counts = TransitionCounts(3, 2, 1)
    batch = {"obs": np.eye(3)[[0, 1, 2, 0]][:, None, :], "act": np.zeros((4, 1)),
             "features": np.zeros((4, 1, 1)), "terminated": np.zeros((4, 1)),
             "done": np.zeros((4, 1))}
    with pytest.raises(ValueError, match="no batch counted yet"):
        counts.expected_features(np.full((3, 2), 0.5), 0.9)
    with pytest.raises(ValueError, match="one-hot of 3 states"):
        counts.add({**batch, "obs": batch["obs"] * 0.5})
    with pytest.raises(ValueError, match=r"integers in \[0, 2\)"):
        counts.add({**batch, "act": np.full((4, 1), 2.0)})
    counts.add(batch)
    with pytest.raises(ValueError, match=r"policy must have shape \(3, 2\)"):
        counts.expected_features(np.full((2, 3), 0.5), 0.9)
    with pytest.raises(ValueError, match="discrete actions"):
        train(Config(env="Pendulum-v1", posterior="env", epochs=1, steps_per_epoch=8,
                     n_envs=1), progress=False, estimator=tabular.CountModel())


@pytest.mark.slow
def test_resume_with_counts_continues_identically(tmp_path, monkeypatch):
    """The counts are part of the checkpoint: a run killed after its epoch-2 checkpoint
    and resumed ends with the uninterrupted run's history and weights."""
    import torch

    import pg.trainer as train_module
    from pg.tabular import tabular_posterior_spec

    mdp, post = mdp_and_posterior("random-mdp")
    config = Config(env="tabular", posterior="tabular", algo="ppo", epochs=4,
                    steps_per_epoch=400, n_envs=4, hidden=(), checkpoint_every=2,
                    gamma=mdp.gamma)
    kwargs = {"spec": tabular_posterior_spec(post), "progress": False,
              "vector_env_fn": lambda n_envs: TabularVectorEnv(mdp, n_envs, 100),
              "estimator": tabular.CountModel(surrogate_weights=True)}
    full = train(config, run_dir=tmp_path / "full", **kwargs)
    real_update, calls = train_module.update, {"n": 0}

    def dies_in_epoch_four(*args, **kw):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real_update(*args, **kw)

    monkeypatch.setattr(train_module, "update", dies_in_epoch_four)
    with pytest.raises(KeyboardInterrupt):
        train(config, run_dir=tmp_path / "killed", **kwargs)
    monkeypatch.setattr(train_module, "update", real_update)
    resumed = train(config, run_dir=tmp_path / "killed", resume=True, **kwargs)
    drop = {"steps_per_second", "seconds"}
    assert ([{k: v for k, v in r.items() if k not in drop} for r in resumed.history]
            == [{k: v for k, v in r.items() if k not in drop} for r in full.history])
    for a, b in zip(full.actor.state_dict().values(), resumed.actor.state_dict().values(),
                    strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.slow
def test_counts_are_consistent_where_episode_lengths_vary():
    """The count model is a nonlinear function of its counts, so one small batch's
    estimate is biased (here about 3 of its standard errors over 300 batches), but the
    bias falls like 1 / transitions: pooled over the 300 batches, as training pools its
    epochs, the estimate is as close to the exact mu as the mean of 300 unbiased
    one-batch estimates would be."""
    import torch

    from pg.core import CategoricalActor, TransitionCounts

    torch.manual_seed(0)
    mdp = variable_length_mdp()
    exact = mdp.feature_expectations(np.ones((4, 1)))[0]
    actor = CategoricalActor(4, 1, hidden=(4,))
    config = Config(n_envs=16, steps_per_epoch=16 * 30, gamma=mdp.gamma)
    envs = TabularVectorEnv(mdp, 16, horizon=2_000)
    pooled, single = TransitionCounts(4, 1, 1), []
    for epoch in range(300):
        batch = collect_one(envs, actor, None, config, epoch, k=1)
        one = TransitionCounts(4, 1, 1)
        one.add(batch)
        pooled.add(batch)
        single.append(one.expected_features(np.ones((4, 1)), mdp.gamma)[0])
    stderr = np.std(single) / np.sqrt(len(single))
    assert abs(pooled.expected_features(np.ones((4, 1)), mdp.gamma)[0] - exact) < 2 * stderr
