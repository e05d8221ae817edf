"""Policy-gradient BROIL: weights, advantages, PPO loss, GAE, runs, resume, learning."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

import pg.trainer as train_module
from broil import RewardPosterior
from broil.envs.posteriors import CARTPOLE, ENV_REWARD, PosteriorSpec
from broil.envs.wrappers import FeatureReward
from broil.risk import broil_objective, broil_weights
from pg import Config, Estimator, evaluate, train
from pg.agents import StackedAgents
from pg.core import (
    CategoricalActor,
    GaussianActor,
    SuccessorCritic,
    all_action_policy_loss,
    broil_advantage,
    broil_step_weights,
    distribution_entropy,
    feature_gae,
    ppo_policy_loss,
    scale_advantages,
    scale_all_action_advantages,
)
from pg.estimators import Steps
from pg.reference import paper_weights, per_sample_broil_advantage
from pg.runs import read_metrics
from pg.trainer import state_tables


# ----------------------------------------------------------------- weights and advantages
@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("alpha, lam", [(0.0, 0.3), (0.5, 0.5), (0.9, 0.0), (0.95, 0.7)])
def test_broil_weights_are_the_finite_difference_gradient(seed, alpha, lam):
    rng = np.random.default_rng(seed)
    psi, p = rng.normal(size=7), rng.dirichlet(np.ones(7))
    eps = 1e-6
    grad = [(broil_objective(psi + eps * e, p, alpha, lam)
             - broil_objective(psi - eps * e, p, alpha, lam)) / (2 * eps) for e in np.eye(7)]
    np.testing.assert_allclose(broil_weights(psi, p, alpha, lam), grad, atol=1e-6)


def as_batch(features, successor, next_successor, terminated, done) -> dict:
    return {"features": features, "successor": successor, "next_successor": next_successor,
            "terminated": terminated, "done": done}


def random_batch(rng, T=30, E=3, k=4):
    features = rng.normal(size=(T, E, k))
    values = rng.normal(size=(T, E, k))
    next_values = np.concatenate([values[1:], rng.normal(size=(1, E, k))])
    done = (rng.random((T, E)) < 0.1).astype(float)
    terminated = done * (rng.random((T, E)) < 0.5)
    next_values[done == 1] = rng.normal(size=(int(done.sum()), k))
    done[-1] = 1.0
    return features, values, next_values, terminated, done


@pytest.mark.parametrize("seed", range(3))
def test_projected_feature_advantage_equals_per_sample_eq13(seed):
    rng = np.random.default_rng(seed)
    batch = random_batch(rng)
    post = RewardPosterior(rng.normal(size=(25, 4)), rng.dirichlet(np.ones(25)))
    psi = rng.normal(size=25)
    alpha, lam, gamma, gae_lam = 0.9, 0.3, 0.99, 0.95
    c = broil_weights(psi, post.probs, alpha, lam)
    fast, _ = broil_advantage(as_batch(*batch), post.weights.T @ c, gamma, gae_lam,
                              scaling="none")
    slow = per_sample_broil_advantage(*batch, post, psi, alpha, lam, gamma, gae_lam)
    np.testing.assert_allclose(fast, slow, atol=1e-10)


def test_paper_weights_overweight_the_boundary_atom():
    psi, p = np.array([0.0, 1.0, 2.0]), np.array([0.5, 0.25, 0.25])
    # alpha = 0.75: the tail is the worst 0.25 of the mass, half of the atom at 0
    exact, paper = broil_weights(psi, p, 0.75, 0.0), paper_weights(psi, p, 0.75, 0.0)
    np.testing.assert_allclose(exact, [1, 0, 0])
    np.testing.assert_allclose(paper, [2, 0, 0])  # sums to 2: the paper's Eq. 9


@pytest.mark.parametrize("make", [lambda: CategoricalActor(5, 3, hidden=(8,)),
                                  lambda: GaussianActor(5, 2, hidden=(8,))],
                         ids=["categorical", "gaussian"])
def test_actor_sample_draws_what_the_distribution_draws(make):
    """The roll-out's ``actor.sample`` (no distribution object) uses the same random
    numbers and gives the same log-probabilities as ``distribution().sample()`` and
    ``log_prob``: one seed, the same actions, bit for bit."""
    actor, obs = make(), torch.randn(64, 5)
    with torch.no_grad():
        torch.manual_seed(3)
        act, logp = actor.sample(obs)
        torch.manual_seed(3)
        dist = actor.distribution(obs)
        expected = dist.sample()
        assert torch.equal(act, expected)
        assert torch.equal(logp, actor.log_prob(dist, expected))
        assert logp.shape == (64,)


def test_state_tables_draw_the_actor_softmax_and_look_up_the_critic():
    """On one-hot observations the roll-out's numpy tables give the actor's softmax (its
    log-probabilities to float32 rounding, frequencies within 4 standard errors) and the
    critic's successor features; an action of probability 0 is never drawn."""
    n_states, n_actions, k = 3, 4, 2
    actor = CategoricalActor(n_states, n_actions, hidden=())
    critic = SuccessorCritic(n_states, k, hidden=())
    logits = np.array([[0.0, 1.0, -1.0, 0.5], [2.0, 0.0, 0.0, -200.0], [0.0, 0.0, 0.0, 0.0]])
    with torch.no_grad():
        actor.logits[0].weight.copy_(torch.as_tensor(logits.T, dtype=torch.float32))
        actor.logits[0].bias.zero_()
    [tables] = state_tables(StackedAgents([actor], [critic]), n_states, k, [[0]])
    expected = logits - np.log(np.exp(logits).sum(1, keepdims=True))
    np.testing.assert_allclose(tables.logp, expected, rtol=1e-6, atol=1e-6)
    states = np.repeat(np.arange(n_states), 20_000)
    act, logp = tables.sample(np.eye(n_states, dtype=np.float32)[states])
    assert act.dtype == np.int64 and logp.dtype == np.float32
    np.testing.assert_array_equal(logp, tables.logp[states, act])
    for s in range(n_states):
        p = np.exp(expected[s])
        freq = np.bincount(act[states == s], minlength=n_actions) / 20_000
        assert np.all(np.abs(freq - p) <= 4 * np.sqrt(p * (1 - p) / 20_000) + 1e-12)
    assert not np.any(act[states == 1] == 3)
    obs = np.eye(n_states, dtype=np.float32)[[2, 0, 2]]
    with torch.no_grad():
        np.testing.assert_array_equal(tables.successor(obs),
                                      critic(torch.as_tensor(obs)).numpy())


def test_categorical_entropy_hand_computed():
    """-sum p log p: log 3 for a uniform row, log 2 for (1/2, 1/2, 0) (the zero
    probability contributes 0, not nan), 0 for a certain action; and torch's own
    ``Categorical.entropy`` at random logits, with its gradient."""
    logits = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, -float("inf")], [0.0, -1e4, -1e4]])
    dist = torch.distributions.Categorical(logits=logits)
    np.testing.assert_allclose(distribution_entropy(dist).numpy(),
                               [np.log(3), np.log(2), 0.0], atol=1e-6)
    raw = torch.randn(50, 4, requires_grad=True)
    ours = distribution_entropy(torch.distributions.Categorical(logits=raw)).sum()
    theirs = torch.distributions.Categorical(logits=raw).entropy().sum()
    np.testing.assert_allclose(ours.item(), theirs.item(), rtol=1e-6)
    (g_ours,), (g_theirs,) = (torch.autograd.grad(x, raw) for x in (ours, theirs))
    np.testing.assert_allclose(g_ours.numpy(), g_theirs.numpy(), atol=1e-6)
    normal = torch.distributions.Normal(torch.zeros(2), torch.ones(2))
    assert torch.equal(distribution_entropy(normal), normal.entropy())


def test_gae_hand_computed():
    # one env, one feature, rewards 1, 2, 3, terminal at the end; gamma 0.5, lambda 0.5
    features = np.array([1.0, 2.0, 3.0])[:, None, None]
    values = np.array([0.5, 1.0, 1.5])[:, None, None]
    next_values = np.array([1.0, 1.5, 9.9])[:, None, None]  # 9.9 ignored: terminal
    terminated = np.array([0.0, 0.0, 1.0])[:, None]
    deltas = [1 + 0.5 * 1.0 - 0.5, 2 + 0.5 * 1.5 - 1.0, 3 - 1.5]  # 1.0, 1.75, 1.5
    a2 = deltas[2]
    a1 = deltas[1] + 0.25 * a2
    a0 = deltas[0] + 0.25 * a1
    adv, ret = feature_gae(features, values, next_values, terminated, terminated, 0.5, 0.5)
    np.testing.assert_allclose(adv[:, 0, 0], [a0, a1, a2])
    np.testing.assert_allclose(ret[:, 0, 0], [a0 + 0.5, a1 + 1.0, a2 + 1.5])


def test_lam_one_single_sample_is_the_standard_ppo_loss():
    """BROIL advantage with lam = 1 and one hypothesis = plain GAE; the loss is PPO's."""
    rng = np.random.default_rng(0)
    T = 40
    rewards = rng.normal(size=T)
    values = rng.normal(size=T + 1)
    dones = np.zeros(T)
    dones[[12, 30]] = 1.0
    # plain PPO advantage, written out independently (CleanRL-style backward loop)
    gae, plain = 0.0, np.zeros(T)
    for t in reversed(range(T)):
        nonterminal = 1.0 - dones[t]
        delta = rewards[t] + 0.99 * values[t + 1] * nonterminal - values[t]
        gae = delta + 0.99 * 0.97 * nonterminal * gae
        plain[t] = gae
    stats = broil_step_weights(np.array([[5.0], [7.0]]), ENV_REWARD.posterior, 0.95, 1.0)
    next_values = values[1:].copy()
    batch = as_batch(rewards[:, None, None], values[:-1, None, None], next_values[:, None, None],
                     dones[:, None], dones[:, None])
    ours = broil_advantage(batch, stats["w_bar"], 0.99, 0.97, scaling="none")[0][:, 0]
    np.testing.assert_allclose(ours, plain, atol=1e-12)
    logp_old, logp = torch.randn(T), torch.randn(T)
    adv = torch.as_tensor(plain, dtype=torch.float32)
    ratio = torch.exp(logp - logp_old)
    standard = -torch.min(ratio * adv, torch.clamp(ratio, 0.8, 1.2) * adv).mean()
    loss, _ = ppo_policy_loss(logp, logp_old, torch.as_tensor(ours, dtype=torch.float32), 0.2)
    torch.testing.assert_close(loss, standard)


# ----------------------------------------------------------------- wrapper
def test_feature_wrapper_keeps_the_true_reward():
    env = FeatureReward(gym.make("CartPole-v1"), CARTPOLE.feature_fn, CARTPOLE.posterior)
    obs, _ = env.reset(seed=0)
    obs, shaped, *_, info = env.step(0)
    assert info["true_reward"] == 1.0
    np.testing.assert_array_equal(info["features"], [float(obs[0] < 0), float(obs[0] >= 0)])
    assert shaped == pytest.approx(info["features"] @ CARTPOLE.posterior.mean_weights)
    # posterior means: 1 on the left, 1.8 on the right
    np.testing.assert_allclose(CARTPOLE.posterior.mean_weights, [1.0, 1.8])


# ----------------------------------------------------------------- runs
TINY = dict(epochs=4, steps_per_epoch=400, n_envs=2, train_pi_iters=5, train_v_iters=5,
            checkpoint_every=2, hidden=(16, 16))


@pytest.mark.slow
@pytest.mark.parametrize("options, estimator", [
    ({}, {}), ({"normalize_obs": True}, {}), ({}, {"average_last": 0.75}),
    ({}, {"surrogate_weights": True}), ({}, {"mu_smoothing": 0.6})])
def test_resume_after_a_kill_continues_identically(tmp_path, monkeypatch, options, estimator):
    """A run killed mid-epoch and resumed from its checkpoint ends as the run that was not
    killed: the same metrics and weights, bit for bit (average_last=0.75 averages epochs
    2-4: the epoch-2 checkpoint holds a partial sum)."""
    config = Config(**TINY, seed=3, **options)

    def run(run_dir, **kwargs):
        return train(config, run_dir=run_dir, progress=False,
                     estimator=Estimator(**estimator), **kwargs)

    full = run(tmp_path / "full")

    real_update, calls = train_module.update, {"n": 0}

    def dies_in_epoch_four(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt  # killed after the epoch-2 checkpoint, mid epoch 4
        return real_update(*args, **kwargs)

    monkeypatch.setattr(train_module, "update", dies_in_epoch_four)
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path / "killed")
    monkeypatch.setattr(train_module, "update", real_update)
    resumed = run(tmp_path / "killed", resume=True)

    drop = {"steps_per_second", "seconds"}
    clean = [{k: v for k, v in row.items() if k not in drop} for row in full.history]
    again = [{k: v for k, v in row.items() if k not in drop} for row in resumed.history]
    assert again == clean
    for a, b in zip(full.actor.state_dict().values(), resumed.actor.state_dict().values(),
                    strict=True):  # parameters, and the normaliser's statistics
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert len(read_metrics(tmp_path / "killed" / "metrics.csv")) == 4


@pytest.mark.parametrize("algo", ["vpg", "ppo"])
def test_average_last_returns_the_mean_of_the_last_iterates(algo):
    """average_last=0.5 of 4 epochs: the returned weights are the mean of the weights after
    epochs 3 and 4, as the epoch callback saw them; without it, those of epoch 4."""
    seen = []

    def record(actor, epoch):
        seen.append({name: p.detach().clone() for name, p in actor.named_parameters()})

    averaged = train(Config(**TINY, algo=algo), progress=False, epoch_callback=record,
                     estimator=Estimator(average_last=0.5))
    for name, p in averaged.actor.named_parameters():
        torch.testing.assert_close(p.detach(), (seen[2][name] + seen[3][name]) / 2)
    seen.clear()
    last = train(Config(**TINY, algo=algo), progress=False, epoch_callback=record)
    for name, p in last.actor.named_parameters():
        torch.testing.assert_close(p.detach(), seen[3][name], rtol=0, atol=0)
        assert not torch.equal(p.detach(), dict(averaged.actor.named_parameters())[name])


def test_a_checkpoint_older_than_a_config_field_still_resumes(tmp_path):
    """A checkpoint written before Config had ent_coef resumes at its default, and one
    written with another value of it is refused."""
    from pg.runs import load_torch, save_torch

    config = Config(**TINY)
    train(config, run_dir=tmp_path, progress=False)
    path = tmp_path / "checkpoint.pt"
    state = load_torch(path, train_module.CHECKPOINT, train_module.CHECKPOINT_FIX)
    del state["config"]["ent_coef"]
    save_torch(path, state)
    assert train_module.read_checkpoint(path, config)["epoch"] == 4
    with pytest.raises(ValueError, match="config differs"):
        train_module.read_checkpoint(path, dataclasses.replace(config, ent_coef=0.5))


def test_a_run_written_with_the_retired_config_fields_still_reads(tmp_path):
    """Runs written when Config had the estimators' options (average_last,
    surrogate_weights, psi_estimator, all_actions) read and resume where those were off;
    one trained with such an option on is refused with a message naming it, and so is a
    checkpoint written under another estimator."""
    from pg import load_run
    from pg.runs import load_torch, save_torch

    config = Config(**TINY)
    train(config, run_dir=tmp_path, progress=False)
    retired = {"average_last": 0.0, "surrogate_weights": False, "psi_estimator": "episodes",
               "all_actions": False}
    for name in ("checkpoint.pt", "policy.pt"):
        state = load_torch(tmp_path / name, train_module.CHECKPOINT)
        state["config"] |= retired
        state.pop("estimator_record", None)
        save_torch(tmp_path / name, state)
    assert train_module.read_checkpoint(tmp_path / "checkpoint.pt", config)["epoch"] == 4
    assert load_run(tmp_path)[1] == config
    with pytest.raises(ValueError, match="cannot resume .* estimator"):
        train_module.read_checkpoint(tmp_path / "checkpoint.pt", config,
                                     Estimator(average_last=0.5))
    state = load_torch(tmp_path / "policy.pt", train_module.POLICY)
    state["config"]["average_last"] = 0.2
    save_torch(tmp_path / "policy.pt", state)
    with pytest.raises(ValueError, match="average_last=0.2, an option pg.Config no longer"):
        load_run(tmp_path)


def test_resume_needs_a_checkpoint(tmp_path):
    with pytest.raises(ValueError, match="no checkpoint"):
        train(Config(**TINY), run_dir=tmp_path, progress=False, resume=True)


def test_evaluate_reports_true_return_and_posterior_risk(tmp_path):
    train(Config(**TINY, algo="vpg"), run_dir=tmp_path, progress=False)
    out = evaluate(tmp_path, episodes=5)
    assert out["episodes"] == 5 and out["true_return"] > 0
    assert out["episode_cvar"] <= out["episode_expected_return"] + 1e-9
    assert out["episode_psi"].shape == (2,)


def test_non_finite_loss_stops_the_run(tmp_path):
    huge = PosteriorSpec("huge", lambda *a: np.array([1e30, 1e30]), CARTPOLE.posterior,
                         ("a", "b"))  # finite features whose squared errors overflow float32
    with pytest.raises(FloatingPointError, match="non-finite"):
        train(Config(**TINY), run_dir=tmp_path, spec=huge, progress=False)
    assert not (tmp_path / "policy.pt").exists()


@pytest.mark.parametrize("kwargs, match", [
    (dict(alpha=1.0), "alpha"), (dict(lam=2.0), "lam"), (dict(algo="sac"), "algo"),
    (dict(epochs=0), "epochs"), (dict(steps_per_epoch=1, n_envs=4), "steps_per_epoch"),
])
def test_bad_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Config(**kwargs)


@pytest.mark.parametrize("kwargs, match", [
    (dict(average_last=1.0), "average_last"), (dict(average_last=-0.1), "average_last"),
    (dict(surrogate_weights="yes"), "surrogate_weights"),
    (dict(mu_smoothing=1.0), "mu_smoothing"), (dict(mu_smoothing=-0.5), "mu_smoothing"),
])
def test_bad_estimator(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Estimator(**kwargs)


def test_mu_smoothing_blends_the_batch_with_the_carried_estimate_moved_by_the_update():
    """mu_smoothing=0.75, by hand: the first epoch takes the batch's episode mean; the
    update moves the carried mu by sum_t gamma^t (ratio_t - 1) A_t / n_episodes; the next
    epoch's psi is W (0.75 * carried + 0.25 * batch mean)."""
    posterior = RewardPosterior([[1.0, 0.0], [0.0, 1.0], [1.0, -1.0]], [0.5, 0.3, 0.2])
    estimator = Estimator(mu_smoothing=0.75)
    estimator.start([Config(alpha=0.5, lam=0.5)], None, posterior)
    first = {"episodes": [{"features": np.array([[2.0, 0.0], [0.0, 4.0]])}]}
    [stats] = estimator.returns(first, None)
    np.testing.assert_allclose(stats["psi"], [1.0, 2.0, -1.0])  # W (1, 2)

    # the update doubles the probability of step 0 (discount 1) and halves step 1's
    # (discount 0.5): delta = (1 * (2 - 1) * A_0 + 0.5 * (0.5 - 1) * A_1) / 2 episodes
    logp_old = torch.log(torch.tensor([[0.25, 0.5]]))

    class Moved:  # the two methods of StackedAgents that the move estimate asks for
        def distribution(self, obs):
            return None

        def log_prob(self, dist, act):
            return torch.log(torch.tensor([[0.5, 0.25]]))

    steps = Steps(torch.zeros(1, 2, 1), torch.zeros(1, 2), logp_old)
    feature_adv = np.array([[[4.0, 0.0], [0.0, 8.0]]])  # (K, N, k)
    estimator._move_inputs = (steps, feature_adv, np.array([[1.0, 0.5]]), [2])
    estimator.after_update(Moved(), 0)
    np.testing.assert_allclose(estimator.mu_carried[0], [1.0 + 2.0, 2.0 - 1.0])  # (3, 1)

    second = {"episodes": [{"features": np.array([[8.0, 0.0], [0.0, 0.0]])}]}  # mean (4, 0)
    [stats] = estimator.returns(second, None)
    mu = 0.75 * np.array([3.0, 1.0]) + 0.25 * np.array([4.0, 0.0])  # (3.25, 0.75)
    np.testing.assert_allclose(stats["psi"], [mu[0], mu[1], mu[0] - mu[1]])
    assert estimator.record()["mu_smoothing"] == 0.75
    assert "mu_smoothing" not in Estimator().record()  # older checkpoints still match


def test_surrogate_weights_need_ppo(tmp_path):
    with pytest.raises(ValueError, match="surrogate_weights needs algo='ppo'"):
        train(Config(**TINY, algo="vpg"), run_dir=tmp_path / "run", progress=False,
              estimator=Estimator(surrogate_weights=True))
    assert not (tmp_path / "run").exists()


def test_bad_posterior_name():
    with pytest.raises(ValueError, match="posterior must be one of"):
        train(Config(**TINY, posterior="nope"), progress=False)


@pytest.mark.parametrize("algo", ["rtg", "vpg"])
def test_other_algorithms_run(algo, tmp_path):
    res = train(Config(**TINY, algo=algo), run_dir=tmp_path, progress=False)
    assert len(res.history) == 4 and np.isfinite(res.history[-1]["pi_loss"])


@pytest.mark.slow
def test_cartpole_ppo_learns():
    """Plain PPO (lam = 1, the environment reward as the one hypothesis) on CartPole."""
    config = Config(epochs=12, seed=0, lam=1.0, posterior="env")
    history = train(config, progress=False).history
    first, last = history[0]["true_return"], np.mean([r["true_return"] for r in history[-3:]])
    assert last > 3 * first and last > 100


def test_config_round_trips():
    config = Config(**TINY)
    assert Config(**dataclasses.asdict(config)) == config


def test_gaussian_policy_on_a_continuous_env(tmp_path):
    from broil.envs.posteriors import ENV_REWARD

    config = Config(**TINY, env="Pendulum-v1", posterior="env", lam=1.0)
    res = train(config, run_dir=tmp_path, spec=ENV_REWARD, progress=False)
    assert isinstance(res.actor, train_module.GaussianActor)
    out = evaluate(tmp_path, episodes=2)
    assert np.isfinite(out["true_return"]) and out["true_return"] < 0  # Pendulum costs


# ----------------------------------------------------------------- the batch advantage
def test_broil_advantage_normalises_and_returns_the_critic_targets():
    rng = np.random.default_rng(1)
    batch = as_batch(*random_batch(rng))
    w_bar = rng.normal(size=4)
    adv, targets = broil_advantage(batch, w_bar, 0.99, 0.95)
    assert adv.shape == (30, 3) and targets.shape == (30, 3, 4)
    assert abs(adv.mean()) < 1e-12 and adv.std() == pytest.approx(1.0, abs=1e-6)
    feature_adv, returns = feature_gae(*random_batch(np.random.default_rng(1)), 0.99, 0.95)
    np.testing.assert_allclose(targets, returns)
    raw, _ = broil_advantage(batch, w_bar, 0.99, 0.95, scaling="none")
    np.testing.assert_allclose(raw, feature_adv @ w_bar)


def test_scale_advantages_hand_computed():
    adv = np.array([[1.0, 3.0], [5.0, 7.0]])  # mean 4, std sqrt(5)
    np.testing.assert_allclose(scale_advantages(adv, "none"), adv)
    np.testing.assert_allclose(scale_advantages(adv, "center"), [[-3, -1], [1, 3]])
    np.testing.assert_allclose(scale_advantages(adv, "standardize"),
                               np.array([[-3, -1], [1, 3]]) / np.sqrt(5), rtol=1e-7)
    # per row (the batched trainer's agents): means 2 and 6, std 1 each
    np.testing.assert_allclose(scale_advantages(adv, "standardize", axis=1),
                               [[-1, 1], [-1, 1]], rtol=1e-7)
    np.testing.assert_allclose(scale_advantages(adv, "center", axis=1), [[-1, 1], [-1, 1]])
    with pytest.raises(ValueError, match="scaling must be one of"):
        scale_advantages(adv, "whiten")
    with pytest.raises(ValueError, match="advantage_scaling must be one of"):
        Config(advantage_scaling="whiten")



def test_all_action_policy_loss_hand_computed():
    # pi = (1/4, 3/4), A = (2, -1): sum_a pi A = 1/2 - 3/4 = -1/4, so the loss is 1/4, and
    # its gradient in the logits is -pi_a (A_a - sum_b pi_b A_b) = -(9/16, -9/16)
    logits = torch.log(torch.tensor([[1.0, 3.0]])).requires_grad_()
    adv = torch.tensor([[2.0, -1.0]])
    loss, kl = all_action_policy_loss(torch.softmax(logits, -1),
                                      torch.tensor([[0.25, 0.75]]), adv)
    loss.backward()
    assert loss.item() == pytest.approx(0.25) and kl.item() == pytest.approx(0.0, abs=1e-7)
    np.testing.assert_allclose(logits.grad.numpy(), [[-0.5625, 0.5625]], rtol=1e-6)
    # PPO at the old policy (every ratio 1, inside the clip): the same loss and gradient
    logits.grad = None
    loss, _ = all_action_policy_loss(torch.softmax(logits, -1), torch.tensor([[0.25, 0.75]]),
                                     adv, clip_ratio=0.2)
    loss.backward()
    assert loss.item() == pytest.approx(0.25)
    np.testing.assert_allclose(logits.grad.numpy(), [[-0.5625, 0.5625]], rtol=1e-6)
    # from pi_old = (1/2, 1/2): ratios (1/2, 3/2), clipped (0.8, 1.2); min(r A, clip(r) A)
    # = (1, -3/2), so the loss is -(1/2 - 3/4) = 1/4; KL = 1/2 ln 2 + 1/2 ln(2/3) = ln(4/3)/2
    loss, kl = all_action_policy_loss(torch.tensor([[0.25, 0.75]]), torch.tensor([[0.5, 0.5]]),
                                      adv, clip_ratio=0.2)
    assert loss.item() == pytest.approx(0.25)
    assert kl.item() == pytest.approx(0.5 * np.log(4 / 3), rel=1e-6)



def test_all_action_policy_loss_survives_a_probability_that_underflowed():
    probs = torch.tensor([[1.0, 0.0]])  # softmax of logits 200 apart, in float32
    for clip in (None, 0.2):
        loss, kl = all_action_policy_loss(probs, probs, torch.tensor([[0.0, 1.0]]), clip)
        assert torch.isfinite(loss) and torch.isfinite(kl)
        assert loss.item() == pytest.approx(0.0, abs=1e-30)

def test_scale_all_action_advantages_hand_computed():
    adv, probs = np.array([[2.0, -1.0]]), np.array([[0.25, 0.75]])
    # sqrt(1/4 * 4 + 3/4 * 1) = sqrt(7/4)
    np.testing.assert_allclose(scale_all_action_advantages(adv, probs),
                               adv / np.sqrt(1.75), rtol=1e-7)
    for scaling in ("center", "none"):
        np.testing.assert_allclose(scale_all_action_advantages(adv, probs, scaling), adv)
    with pytest.raises(ValueError, match="scaling must be one of"):
        scale_all_action_advantages(adv, probs, "whiten")


def test_all_actions_needs_a_critic_method():
    from broil.envs import lava_corridor
    from pg import tabular

    env = lava_corridor()
    with pytest.raises(ValueError, match="all_actions needs algo 'vpg' or 'ppo'"):
        tabular.train(env.mdp, env.posterior, method="rtg", epochs=1, all_actions=True)

def test_broil_advantage_reward_to_go_needs_no_critic():
    # one env, one feature 1, 1, 1 then done; gamma 0.5: reward-to-go 1.75, 1.5, 1
    batch = {"features": np.ones((3, 1, 1)), "done": np.array([[0.0], [0.0], [1.0]])}
    adv, targets = broil_advantage(batch, [2.0], 0.5, estimator="rtg", scaling="none")
    np.testing.assert_allclose(adv[:, 0], [3.5, 3.0, 2.0])
    assert targets is None


@pytest.mark.parametrize("change, match", [
    (dict(features=np.zeros((30, 3))), "features.*3 dimensions"),
    (dict(done=np.zeros((30, 2))), "done.*shape \\(30, 3\\)"),
    (dict(successor=np.zeros((30, 3, 5))), "successor.*shape \\(30, 3, 4\\)"),
    (dict(terminated=None), "terminated"),
])
def test_broil_advantage_checks_shapes_on_entry(change, match):
    batch = as_batch(*random_batch(np.random.default_rng(0))) | change
    batch = {k: v for k, v in batch.items() if v is not None}
    with pytest.raises(ValueError, match=match):
        broil_advantage(batch, np.zeros(4), 0.99, 0.95)
    with pytest.raises(ValueError, match="w_bar"):
        broil_advantage(as_batch(*random_batch(np.random.default_rng(0))), np.zeros(3), 0.99)


def test_all_action_loss_over_visited_states_equals_the_loss_over_steps():
    """One row per visited state, weighted by its share of the steps, is the same loss,
    KL, gradient and scale as one row per step (what ``update`` uses to save rows)."""
    rng = np.random.default_rng(0)
    logits = torch.as_tensor(rng.normal(size=(2, 3)))
    old = torch.softmax(logits + 0.3, -1)
    adv = rng.normal(size=(2, 3))
    steps = np.array([0, 0, 1])  # state 0 twice, state 1 once
    for clip in (None, 0.2):
        results = []
        for rows, weights in ((steps, None), (np.array([0, 1]), torch.tensor([2 / 3, 1 / 3],
                                                                           dtype=torch.float64))):
            z = logits[rows].clone().requires_grad_()
            scaled = scale_all_action_advantages(adv[rows], old[rows].numpy(), "standardize",
                                                 None if weights is None else weights.numpy())
            loss, kl = all_action_policy_loss(torch.softmax(z, -1), old[rows],
                                              torch.as_tensor(scaled), clip, weights)
            loss.backward()
            grad = np.zeros((2, 3))
            np.add.at(grad, rows, z.grad.numpy())
            results.append((loss.item(), kl.item(), grad, scaled[rows == 1][0]))
        (l1, k1, g1, s1), (l2, k2, g2, s2) = results
        assert l1 == pytest.approx(l2) and k1 == pytest.approx(k2)
        np.testing.assert_allclose(g1, g2, atol=1e-12)
        np.testing.assert_allclose(s1, s2)


@pytest.mark.parametrize("posterior, match", [
    ("pointbot", "needs info\\['phi'\\], which environment CartPole-v1 does not provide"),
    (PosteriorSpec("wide", lambda *a: np.zeros(3), CARTPOLE.posterior, ("a", "b")),
     "gives 3 features on environment CartPole-v1, the posterior's weights have 2"),
])
def test_a_posterior_the_environment_cannot_give_is_refused_before_the_run_dir(
        posterior, match, tmp_path):
    """A posterior whose features the environment lacks (PointBot's on CartPole) or gives
    in another number is refused before the run directory is made."""
    spec = posterior if isinstance(posterior, PosteriorSpec) else None
    name = "cartpole" if spec else posterior
    with pytest.raises(ValueError, match=match):
        train(Config(**TINY, posterior=name), run_dir=tmp_path / "run", spec=spec,
              progress=False)
    assert not (tmp_path / "run").exists()


def test_a_warm_started_run_begins_from_the_saved_networks(tmp_path):
    """A run warm-started from another begins with its actor and critic: at the first
    epoch's callback (after one update) it is far nearer the saved actor than a fresh run
    of the same seed is; a run of other hidden sizes is refused with the file named."""
    from pg.runs import load_torch

    source = train(Config(**TINY, seed=1), run_dir=tmp_path / "source", progress=False)
    saved = load_torch(tmp_path / "source" / "checkpoint.pt")

    def first_actor(**kwargs):
        seen = {}

        def keep(actor, epoch):
            if epoch == 1:
                seen["actor"] = {k: v.clone() for k, v in actor.state_dict().items()}

        train(Config(**TINY | {"epochs": 1}, seed=2), progress=False, epoch_callback=keep,
              **kwargs)
        return seen["actor"]

    def distance(state):
        return sum(float((state[k] - saved["actor"][k]).abs().sum()) for k in state)

    warm, cold = first_actor(warm_start=tmp_path / "source"), first_actor()
    assert distance(warm) < 0.1 * distance(cold)
    assert source.critic is not None
    with pytest.raises(ValueError, match="cannot warm-start from .*checkpoint.pt"):
        train(Config(**TINY | {"hidden": (8,)}, seed=2), progress=False,
              warm_start=tmp_path / "source")
