"""Ranked demonstrations without a reward (broil.demos), learned features (broil.learned),
``learned:PATH`` posteriors and the HalfCheetah pipeline."""

import json

import gymnasium as gym
import numpy as np
import pytest

from broil.demos import Demonstrations, checkpoint_demos, noise_injection, preferences_by_noise
from broil.envs.posteriors import PosteriorSpec, get_posterior, learned_spec
from broil.envs.wrappers import FeatureReward
from broil.learned import (
    HEADS,
    FeatureConfig,
    FeatureEnsemble,
    LearnedFeatures,
    load_features,
    train_features,
)
from broil.posterior import RewardPosterior


# ----------------------------------------------------------------- a toy task
def toy_demos(noise_levels, episodes, seed, steps=60):
    """A point in the plane, s' = s + 0.1 a, a in [-1, 1]^2, plus an observed coordinate
    of pure noise; the demonstrator heads for +x, with epsilon-greedy noise. The true
    return is the distance gained along x."""
    rng = np.random.default_rng(seed)
    obs, acts, noise, returns = [], [], [], []
    for level in noise_levels:
        for _ in range(episodes):
            s = np.zeros(2)
            o, a = [np.r_[s, rng.normal()]], []
            for _ in range(steps):
                act = rng.uniform(-1, 1, 2) if rng.random() < level else np.array([1.0, 0.0])
                s = s + 0.1 * act
                o.append(np.r_[s, rng.normal()])
                a.append(act)
            obs.append(np.array(o))
            acts.append(np.array(a))
            noise.append(level)
            returns.append(s[0])
    return Demonstrations(obs, acts, noise, returns, preferences_by_noise(noise))


@pytest.fixture(scope="module")
def toy():
    demos = toy_demos((1.0, 0.6, 0.3, 0.0), 4, seed=0)
    features = train_features(demos, FeatureConfig(k=8, hidden=(32,), steps=300, lr=3e-3,
                                                   snippet=20, snippet_pairs=16,
                                                   batch_size=128))
    return demos, features


def test_preferences_by_noise_by_hand():
    assert preferences_by_noise([0.5, 0.0, 0.5, 1.0]).tolist() == [[0, 1], [3, 0], [2, 1],
                                                                   [3, 1], [3, 2]]
    with pytest.raises(ValueError, match="at least two different levels"):
        preferences_by_noise([0.3, 0.3])


@pytest.mark.slow
def test_feature_learning_lowers_each_auxiliary_loss(toy):
    _, features = toy
    history = features.history
    assert history["step"][0] == 0 and history["step"][-1] == 300
    for head in HEADS:  # each loss on the same held-fixed batch, before and after
        assert history[head][-1] < 0.7 * history[head][0], head


def test_ranking_loss_ranks_held_out_pairs(toy):
    _, features = toy
    # new trajectories, at noise levels not trained on: the nearly noiseless one gains
    # more x (by construction) and its predicted return must be the higher
    held_out = toy_demos((0.9, 0.1), 3, seed=99)
    predicted = features.trajectory_features(held_out) @ features.ranking_weights
    for worse, better in held_out.preferences:
        assert held_out.true_returns[better] > held_out.true_returns[worse]
        assert predicted[better] > predicted[worse]


@pytest.mark.slow
def test_training_is_deterministic_for_a_seed(toy):
    demos, features = toy
    again = train_features(demos, FeatureConfig(**features.config))
    x = np.concatenate(demos.observations)
    np.testing.assert_array_equal(again.encode(x), features.encode(x))


def test_features_have_unit_spread_and_save_load(toy, tmp_path):
    demos, features = toy
    x = np.concatenate(demos.observations)
    np.testing.assert_allclose(features.encode(x).std(axis=0), 1.0, rtol=0.05)
    path = features.save(tmp_path / "encoder.npz")
    loaded = LearnedFeatures.load(path)
    np.testing.assert_array_equal(loaded.encode(x), features.encode(x))
    assert loaded.history == json.loads(json.dumps(features.history))


def test_the_encoder_equals_a_torch_network_of_its_layers(toy):
    import torch

    _, features = toy
    layers = []
    for weight, bias in features.layers:
        linear = torch.nn.Linear(weight.shape[1], weight.shape[0]).double()
        linear.weight.data, linear.bias.data = torch.tensor(weight), torch.tensor(bias)
        layers += [linear, torch.nn.Tanh()]
    net = torch.nn.Sequential(*layers[:-1])
    x = np.random.default_rng(1).normal(size=(7, features.obs_dim))
    expected = net(torch.tensor((x - features.obs_mean) / features.obs_std)).detach().numpy()
    np.testing.assert_allclose(features.encode(x), expected * features.scale, rtol=1e-12)
    np.testing.assert_allclose(features(None, None, x[0], 0.0, {}), features.encode(x[0]))


@pytest.mark.parametrize("kwargs, match", [
    ({"k": 0}, "k must be"), ({"lr": -1.0}, "lr must be"),
    ({"head_weights": (1.0, 1.0)}, "head_weights must be 4"),
    ({"head_weights": (0.0, 0.0, 0.0, 0.0)}, "not all zero"),
])
def test_bad_feature_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FeatureConfig(**kwargs)


# ----------------------------------------------------------------- demonstration sets
def test_demonstrations_round_trip_and_user_npz(tmp_path):
    demos = toy_demos((0.5, 0.0), 2, seed=3, steps=5)
    loaded = Demonstrations.load(demos.save(tmp_path / "d.npz"))
    for a, b in zip(loaded.observations, demos.observations, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(loaded.preferences, demos.preferences)
    # a user's file with noise levels and no preferences: ranked by noise
    np.savez(tmp_path / "user.npz", observations=np.concatenate(demos.observations),
             actions=np.concatenate(demos.actions), lengths=demos.lengths, noise=demos.noise)
    user = Demonstrations.load(tmp_path / "user.npz")
    np.testing.assert_array_equal(user.preferences, preferences_by_noise(demos.noise))
    assert np.isnan(user.true_returns).all()


def test_damaged_or_foreign_demonstration_files(tmp_path):
    demos = toy_demos((0.5, 0.0), 2, seed=3, steps=5)
    np.savez(tmp_path / "short.npz", observations=np.concatenate(demos.observations)[:-1],
             actions=np.concatenate(demos.actions), lengths=demos.lengths, noise=demos.noise)
    with pytest.raises(ValueError, match="short.npz.*observations needs 24 rows"):
        Demonstrations.load(tmp_path / "short.npz")
    np.savez(tmp_path / "unranked.npz", observations=np.concatenate(demos.observations),
             actions=np.concatenate(demos.actions), lengths=demos.lengths)
    with pytest.raises(ValueError, match="neither preferences nor noise"):
        Demonstrations.load(tmp_path / "unranked.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz"):
        Demonstrations.load(tmp_path / "junk.npz")


def test_noise_injection_is_seeded_and_ranked_by_noise():
    def zero(obs):
        return np.zeros((len(obs), 6))

    a = noise_injection("HalfCheetah-v5", zero, (1.0, 0.0), 2, seed=4, max_episode_steps=20)
    b = noise_injection("HalfCheetah-v5", zero, (1.0, 0.0), 2, seed=4, max_episode_steps=20)
    assert a.n == 4 and a.lengths.tolist() == [20] * 4
    np.testing.assert_array_equal(a.actions[0], b.actions[0])
    assert a.preferences.tolist() == [[0, 2], [0, 3], [1, 2], [1, 3]]
    # noise 0: every action the policy's; noise 1: none
    assert not np.any(a.actions[2]) and np.all(np.abs(a.actions[0]) > 0)
    # the last observation is the episode's own, not the next episode's reset
    env = gym.make("HalfCheetah-v5", max_episode_steps=20)
    obs, _ = env.reset(seed=4 + 2)
    for act in a.actions[2]:
        obs, *_ = env.step(act)
    np.testing.assert_allclose(a.observations[2][-1], obs)
    with pytest.raises(ValueError, match="noise_levels must hold"):
        noise_injection("HalfCheetah-v5", zero, (0.5, 1.5), 1)
    with pytest.raises(ValueError, match="policy must map"):
        noise_injection("HalfCheetah-v5", lambda o: np.zeros((len(o), 2)), (1.0, 0.0), 1,
                        max_episode_steps=5)


# ----------------------------------------------------------------- learned:PATH
def cheetah_features(tmp_path):
    def zero(obs):
        return np.zeros((len(obs), 6))

    demos = noise_injection("HalfCheetah-v5", zero, (1.0, 0.5), 2, seed=0, max_episode_steps=30)
    features = train_features(demos, FeatureConfig(k=3, hidden=(8,), steps=5, snippet=10))
    folder = tmp_path / "learned"
    features.save(folder / "encoder.npz")
    RewardPosterior(np.random.default_rng(0).normal(size=(5, 3))).save(folder / "posterior.npz")
    return features, folder


def test_learned_posterior_features_are_the_encoders(tmp_path):
    features, folder = cheetah_features(tmp_path)
    spec = get_posterior(f"learned:{folder}")
    assert spec.posterior.k == 3 and spec.posterior.m == 5
    env = FeatureReward(gym.make("HalfCheetah-v5"), spec.feature_fn, spec.posterior)
    env.reset(seed=0)
    for _ in range(5):
        obs, _, _, _, info = env.step(env.action_space.sample())
        np.testing.assert_allclose(info["features"], features.encode(obs), rtol=1e-12)
    # a record reopens with the same encoder, and refuses one that changed
    record = spec.to_record()
    assert PosteriorSpec.from_record(record).feature_fn is spec.feature_fn
    features.scale = features.scale * 2
    features.save(folder / "encoder.npz")
    record["features"] = record["features"].replace(str(folder), str(folder))
    from broil.envs import posteriors

    del posteriors.FEATURES[record["features"]]  # as a fresh process would see it
    with pytest.raises(ValueError, match="the file there now is another one"):
        PosteriorSpec.from_record(record, where="the run")


def test_learned_posterior_bad_folders(tmp_path):
    with pytest.raises(ValueError, match="is not a folder"):
        learned_spec(tmp_path / "nowhere")
    features, folder = cheetah_features(tmp_path)
    RewardPosterior(np.ones((2, 4))).save(folder / "posterior.npz")
    with pytest.raises(ValueError, match="over 4 features, the encoder"):
        learned_spec(folder)
    (folder / "posterior.npz").unlink()
    with pytest.raises(ValueError, match="posterior.npz"):
        learned_spec(folder)


# ----------------------------------------------------------------- the pipeline
@pytest.mark.slow
def test_quick_halfcheetah_pipeline_writes_everything_and_reuses_it(tmp_path, capsys):
    from broil.app.cli import main
    from broil.app.commands.pipeline import QUICK
    from broil.app.learned_pipeline import LearnedPipelineConfig, stage_outputs

    args = ["pipeline", "--env", "HalfCheetah-v5", "--quick", "--no-progress", "--out",
            str(tmp_path)]
    assert main(args) == 0
    first = capsys.readouterr().out
    outputs_of = stage_outputs(LearnedPipelineConfig(**QUICK["HalfCheetah-v5"]))
    for outputs in outputs_of.values():
        for name in outputs:
            assert (tmp_path / name).is_file(), name
    assert "BROIL lam = 0.5: true return" in first
    report = (tmp_path / "report.md").read_text()
    assert "### Where the demonstrations are silent" in report
    assert "| snapshot after epoch |" in report  # noise and checkpoint rankings both
    # the posterior BROIL trained on is the one the pipeline wrote: learned:OUT/learned
    spec = get_posterior(f"learned:{tmp_path / 'learned'}")
    assert spec.posterior.m == 50 and spec.posterior.k == 8
    assert main(args) == 0
    second = capsys.readouterr().out
    for stage in outputs_of:
        if stage != "report":
            assert f"[{stage}] reused" in second, stage
    assert "done in" not in second.replace("[report] done in", "")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["ran"] == {} and len(summary["reused"]) == 5

    # --active adds the rounds after the BROIL-PPO stage, which it reuses
    assert main(args + ["--active"]) == 0
    third = capsys.readouterr().out
    assert "[pg] reused" in third and "active B-REX: 6 queries" in third
    rounds = json.loads((tmp_path / "active" / "rounds.json").read_text())
    assert [r["queries"] for r in rounds] == [0, 3, 6]
    asked = [q["query"] for r in rounds for q in r["asked"]]
    assert len(asked) == len(set(asked)) == 6
    assert all(q["second_label"].startswith("round") for r in rounds for q in r["asked"])
    assert "## 5. Active B-REX" in (tmp_path / "report.md").read_text()
    assert main(args + ["--active"]) == 0
    assert "[active] reused" in capsys.readouterr().out

    # --refit-every 1: the encoder is refitted before rounds 1 and 2, on the segments and
    # the answers, and every trajectory's features are the last encoder's
    from broil.app.active_learned import _SegmentStore, feature_sums

    assert main(args + ["--active", "--refit-every", "1"]) == 0
    assert capsys.readouterr().out.count("refitting the encoder") == 2
    folder = tmp_path / "active"
    learned = (tmp_path / "learned" / "encoder.npz").read_bytes()
    assert (folder / "round0" / "encoder.npz").read_bytes() == learned
    assert all((folder / f"round{r}" / "encoder.npz").read_bytes() != learned for r in (1, 2))
    state = json.loads((folder / "active.json").read_text())
    refit = load_features(folder / "round2" / "encoder.npz")
    demos = Demonstrations.load(tmp_path / "demos.npz")
    seg_obs, _ = _SegmentStore(folder).in_order(state["labels"])
    np.testing.assert_allclose(np.array(state["features"]), np.vstack(
        [refit.trajectory_features(demos), feature_sums(refit, seg_obs[:, 1:])]), atol=1e-9)
    assert "The encoder is refitted before rounds 1, 2" in (tmp_path / "report.md").read_text()


def test_a_segment_sums_its_steps_and_an_episode_its_segments():
    from broil.app.active_learned import segments

    steps = np.arange(14.0).reshape(7, 2)
    rewards = np.array([1.0, 2, 3, 4, 5, 6, 7])
    features, returns = segments(steps, rewards, 3)  # two whole segments; step 7 dropped
    assert features.tolist() == [[0 + 2 + 4, 1 + 3 + 5], [6 + 8 + 10, 7 + 9 + 11]]
    assert returns.tolist() == [6.0, 15.0]


def test_a_segment_keeps_the_observation_before_its_first_step():
    from broil.app.active_learned import segment_transitions

    obs = np.arange(16.0).reshape(8, 2)  # 7 steps: observations 0..7
    actions = np.arange(7.0)[:, None] * 10
    seg_obs, seg_act = segment_transitions(obs, actions, 3)  # steps 0-2 and 3-5
    assert seg_obs[:, :, 0].tolist() == [[0, 2, 4, 6], [6, 8, 10, 12]]
    assert seg_act[:, :, 0].tolist() == [[0, 10, 20], [30, 40, 50]]


def test_a_refitted_encoder_learns_the_ranking_the_answers_give():
    """The demonstrations are ranked by observation coordinate 0; the segments, all at
    coordinate 0 = 0, by coordinate 1 (which the demonstrations never rank by). The
    encoder refitted on both ranks the segments as their answers do and keeps the
    demonstrations' order."""
    from broil.app.active_learned import feature_sums, refit_encoder

    rng = np.random.default_rng(0)

    def trajectory(x0, x1, steps=20):
        return np.column_stack([x0 + 0.1 * rng.normal(size=steps + 1),
                                x1 + 0.1 * rng.normal(size=steps + 1)])

    levels = np.linspace(-1, 1, 6)
    demo_obs = [trajectory(v, 0.3 * rng.normal()) for v in levels]
    demos = Demonstrations(demo_obs, [rng.normal(size=(20, 1)) for _ in levels], levels,
                           levels, [(i, j) for i in range(6) for j in range(i + 1, 6)])
    seg_obs = np.stack([trajectory(0.0, v) for v in levels])
    seg_act = rng.normal(size=(6, 20, 1))
    prefs = [tuple(p) for p in demos.preferences] + [
        (6 + i, 6 + j) for i in range(6) for j in range(i + 1, 6)]
    refit = refit_encoder(demos, seg_obs, seg_act, prefs,
                          FeatureConfig(k=4, hidden=(16,), steps=400, seed=0))
    reward = refit.ranking_weights
    segments = feature_sums(refit, seg_obs[:, 1:]) @ reward
    assert (np.diff(segments) > 0).all(), segments
    assert (np.diff(refit.trajectory_features(demos) @ reward) > 0).all()
    # the sums are the encoder's own trajectory features of the same states
    as_demos = Demonstrations(list(seg_obs), list(seg_act), levels, levels, [(0, 1)])
    np.testing.assert_allclose(feature_sums(refit, seg_obs[:, 1:]),
                               refit.trajectory_features(as_demos))


def test_pipeline_flags_of_the_other_env_are_refused(capsys):
    from broil.app.cli import main

    with pytest.raises(SystemExit):
        main(["pipeline", "--env", "HalfCheetah-v5", "--n-through", "3"])
    assert "--n-through do(es) not apply to --env HalfCheetah-v5" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["pipeline", "--k", "3"])
    assert "--k do(es) not apply to --env PointBot-v0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["pipeline", "--env", "HalfCheetah-v5", "--active-demos", "3"])
    assert "--active-demos do(es) not apply" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["pipeline", "--active", "--env", "HalfCheetah-v5", "--encoders", "2"])
    assert "active needs encoders=1" in capsys.readouterr().err


def test_checkpoint_demos_rank_by_training_time_and_join():
    def still(obs):
        return np.zeros((len(obs), 6))

    def kick(obs):
        return np.ones((len(obs), 6))

    ranked = checkpoint_demos("HalfCheetah-v5", [still, kick, still], episodes=2, seed=1,
                              max_episode_steps=10)
    assert ranked.n == 6 and np.isnan(ranked.noise).all()
    # snapshot 0's episodes (0, 1) below snapshot 1's (2, 3) below snapshot 2's (4, 5)
    assert sorted(map(tuple, ranked.preferences.tolist())) == sorted(
        (i, j) for i in range(6) for j in range(6) if i // 2 < j // 2)
    assert not np.any(ranked.actions[0]) and np.all(ranked.actions[2] == 1.0)
    noisy = toy_demos((0.5, 0.0), 1, seed=0, steps=10)
    with pytest.raises(ValueError, match="same observation and action size"):
        noisy.join(ranked)
    joined = ranked.join(ranked.subset([0, 2]), cross_preferences=[(6, 7)])
    assert joined.n == 8 and [6, 7] in joined.preferences.tolist()
    # ranked's 12 pairs, the one the subset keeps (0 < 2), the cross pair
    assert len(joined.preferences) == 12 + 1 + 1
    with pytest.raises(ValueError, match="at least two snapshots"):
        checkpoint_demos("HalfCheetah-v5", [still], episodes=1)


def test_an_ensemble_is_its_members_side_by_side(toy, tmp_path):
    demos, first = toy
    second = train_features(demos, FeatureConfig(**(first.config | {"seed": 5, "steps": 20})))
    ensemble = FeatureEnsemble([first, second])
    x = np.concatenate(demos.observations)[:50]
    np.testing.assert_array_equal(ensemble.encode(x), np.hstack([first.encode(x),
                                                                 second.encode(x)]))
    assert ensemble.k == 16 and [b.start for b in ensemble.blocks] == [0, 8]
    # a hypothesis of member 1 rates a trajectory as member 1 with its own weights does
    w = np.random.default_rng(0).normal(size=8)
    np.testing.assert_allclose(ensemble.trajectory_features(demos) @ ensemble.block_weights(
        1, w), second.trajectory_features(demos) @ w)
    loaded = load_features(ensemble.save(tmp_path / "encoder.npz"))
    assert isinstance(loaded, FeatureEnsemble)
    np.testing.assert_array_equal(loaded.encode(x), ensemble.encode(x))
    assert isinstance(load_features(first.save(tmp_path / "one.npz")), LearnedFeatures)
    with pytest.raises(ValueError, match="one observation size"):
        FeatureEnsemble([])


def test_the_audit_scores_a_policy_by_every_hypothesis_and_the_map(monkeypatch):
    """paper_figures/learned_audit.py's scores, by hand: two hypotheses of probability
    0.75 / 0.25 over k = 2 features."""
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "paper_figures"))
    import importlib

    audit = importlib.import_module("learned_audit")
    posterior = RewardPosterior([[1.0, 0.0], [0.0, 1.0]], [0.75, 0.25])
    policy = np.array([[2.0, 0.0], [4.0, -2.0]])  # mean sums (3, -1)
    anchor = np.array([[1.0, 1.0]])
    s = audit.scores(policy, anchor, posterior, np.array([0.6, 0.8]), alpha=0.5)
    # per hypothesis: (3, -1) against the anchor's (1, 1)
    assert s["posterior_mean"] == pytest.approx(0.75 * 3 - 0.25 * 1)
    assert s["above_anchor"] == pytest.approx(0.75)
    # CVaR_0.5: the worst half of the mass, the hypothesis at -1 (0.25) and 0.25 of the 3
    assert s["cvar"] == pytest.approx((0.25 * -1 + 0.25 * 3) / 0.5)
    assert s["map_return"] == pytest.approx(0.6 * 3 + 0.8 * -1)
    assert s["map_above_anchor"] is (0.6 * 3 - 0.8 > 1.4)


def test_the_learned_page_shows_the_committed_audit(monkeypatch):
    """docs/learned.md's audit tables are what ``learned_audit.py --report`` makes of the
    committed audit.json, and its arrays hold what the record says it scored."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(root / "paper_figures"))
    import importlib

    audit = importlib.import_module("learned_audit")
    record = json.loads((root / "docs/learned/audit/audit.json").read_text())
    assert audit.report(record) in (root / "docs/learned.md").read_text()
    with np.load(root / "docs/learned/audit/audit.npz") as arrays:
        weights, probs = arrays["posterior_weights"], arrays["posterior_probs"]
        assert weights.shape == (record["hypotheses"], record["k"])
        mean = probs @ weights
        assert np.linalg.norm(mean) == pytest.approx(record["mean_norm"])
        returns = arrays["true_returns"]
        for r, row in enumerate(record["trained"]):  # the scores come from these roll-outs
            assert row["stochastic"]["true_return"] == pytest.approx(returns[r, 0].mean())
            posterior = RewardPosterior(weights, probs)
            s = audit.scores(arrays["features"][r, 0], arrays["features"][-1, 0], posterior,
                             arrays["map_weights"], record["alpha"])
            assert s["above_anchor"] == pytest.approx(row["stochastic"]["above_anchor"])
