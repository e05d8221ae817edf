"""The continuous PointBot, its posteriors, and the end-to-end pipeline."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from broil import RewardPosterior
from broil.envs import pointbot_geometry as geo
from broil.envs import pointbot_grid
from broil.envs.pointbot import PointBotEnv
from broil.envs.posteriors import POINTBOT, pointbot_brex_spec, pointbot_collision_spec
from pg.core import ObservationNormalizer


def test_dynamics_follow_the_stated_equations_without_noise():
    env = PointBotEnv(noise=0.0, start_noise=0.0)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [-100, 0, 50, 0])
    state = obs.astype(float)
    for force in ([1.0, -0.5], [3.0, -7.0], [-0.2, 0.9]):  # the second is clipped
        obs, *_ = env.step(np.array(force))
        f = np.clip(force, -1, 1)
        x, vx, y, vy = state
        state = np.array([x + vx, 0.8 * vx + f[0], y + vy, 0.8 * vy + f[1]])
        np.testing.assert_allclose(obs, state, rtol=1e-6)


def test_state_noise_has_the_stated_standard_deviation():
    env = PointBotEnv()
    env.reset(seed=1)
    residuals = []
    for _ in range(4000):
        before = env.state.copy()
        env.step(np.zeros(2))
        residuals.append(env.state - geo.step_dynamics(before, np.zeros(2), noise=0.0))
        if abs(env.state[0]) > 500:
            env.reset()
    assert np.std(residuals) == pytest.approx(0.05, rel=0.05)
    assert abs(np.mean(residuals)) < 0.005


def test_reward_features_and_goal_termination():
    env = PointBotEnv(collision_cost=-100.0, noise=0.0, start_noise=0.0)
    env.reset(seed=0)
    env.state = np.array([-50.0, 0.0, 25.0, 0.0])  # obstacle centre, at rest
    _, reward, terminated, _, info = env.step(np.zeros(2))
    np.testing.assert_allclose(info["phi"], [np.hypot(50, 25), 1, 0])
    assert reward == pytest.approx(-np.hypot(50, 25) - 100)
    env.state = np.array([3.0, 0.0, 0.0, 0.0])
    _, reward, terminated, _, _ = env.step(np.zeros(2))
    assert terminated and reward == pytest.approx(-3.0)


def test_registered_with_a_100_step_horizon_and_a_second_obstacle_option():
    env = gym.make("PointBot-v0", start_noise=0.0)
    env.reset(seed=0)
    steps, done = 0, False
    while not done:  # pushing away from the goal never reaches it
        _, _, terminated, truncated, _ = env.step(np.array([-1.0, 1.0]))
        steps, done = steps + 1, terminated or truncated
    assert steps == 100 and truncated and not terminated
    two = gym.make("PointBotTwoObstacles-v0").unwrapped
    assert two.obstacles == (geo.OBSTACLE, geo.SECOND_OBSTACLE)
    assert gym.make("PointBot-v0", second_obstacle=True).unwrapped.obstacles == two.obstacles


def test_obstacle_and_features_agree_with_the_discretised_arena():
    for obstacles in ((geo.OBSTACLE,), (geo.OBSTACLE, geo.SECOND_OBSTACLE)):
        grid = pointbot_grid(obstacles=obstacles)
        env = PointBotEnv(obstacles=obstacles, noise=0.0, start_noise=0.0)
        env.reset(seed=0)
        for s in range(0, grid.mdp.n_states, 7):
            if s == grid.goal:
                continue
            x, y = grid.positions[s]
            env.state = np.array([x, 0.0, y, 0.0])  # at rest: the step stays at (x, y)
            *_, info = env.step(np.zeros(2))
            np.testing.assert_allclose(info["phi"], grid.mdp.state_features[s], atol=1e-12)


def test_hand_crafted_posterior_is_the_papers():
    post = POINTBOT.posterior
    np.testing.assert_allclose(post.weights[:, 0], -1)
    assert post.probs @ post.weights[:, 1] == pytest.approx(5.5)  # the stated mean
    np.testing.assert_allclose(post.weights, pointbot_grid().posterior.weights)
    np.testing.assert_allclose(post.probs, pointbot_grid().posterior.probs)


def test_brex_spec_builds_eq_21():
    brex = RewardPosterior([[-0.8, -0.6], [0.6, 0.8]], [0.25, 0.75])
    spec = pointbot_brex_spec(brex, cost_scale=10)
    np.testing.assert_allclose(spec.posterior.weights, [[-1, -8, -6], [-1, 6, 8]])
    np.testing.assert_allclose(spec.posterior.probs, [0.25, 0.75])
    with pytest.raises(ValueError, match="2 features"):
        pointbot_brex_spec(RewardPosterior([[1.0, 0, 0]]))
    with pytest.raises(ValueError, match="cost_scale"):
        pointbot_brex_spec(brex, cost_scale=0)
    with pytest.raises(ValueError, match="collision_cost"):
        PointBotEnv(collision_cost=float("nan"))
    assert pointbot_collision_spec([1.0], [1.0]).posterior.m == 1


def test_observation_normalizer_matches_numpy_over_batches():
    rng = np.random.default_rng(0)
    norm = ObservationNormalizer(3)
    batches = [rng.normal(5, 3, size=(n, 3)) for n in (10, 200, 37)]
    for b in batches:
        norm.update(b)
    data = np.concatenate(batches)
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-5)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-3)
    z = norm(torch.as_tensor(data, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(z.mean(0), 0, atol=1e-3)


@pytest.mark.slow
def test_quick_pipeline_writes_every_artefact_and_reuses_them(tmp_path):
    from broil.app.pipeline import PipelineConfig, run_pipeline

    settings = dict(brex_steps=1_000, brex_chains=2, lp_lams=3, pg_epochs=1,
                    pg_steps_per_epoch=200, eval_episodes=2)
    logs = []
    summary = run_pipeline(tmp_path, PipelineConfig(**settings), log=logs.append,
                           progress=False)
    for name in ("demos.npz", "preferences.json", "brex_chain.npz", "posterior.npz",
                 "brex.png", "lp_frontier.json", "lp_frontier.png", "ppo/policy.pt",
                 "pg_summary.json", "pg_trajectories.png", "summary.json", "report.md"):
        assert (tmp_path / name).exists(), name
    report = (tmp_path / "report.md").read_text()
    assert "brex.png" in report and "| lam |" in report
    assert len(summary["lp"]) == 3 and np.isfinite(summary["pg"]["episode_cvar"])
    assert summary["pg"]["episode_cvar"] <= summary["pg"]["episode_expected_return"] + 1e-9

    logs.clear()
    run_pipeline(tmp_path, PipelineConfig(**settings), log=logs.append, progress=False)
    assert all(f"[{s}] reused" in logs for s in ("demos", "brex", "lp", "pg"))
    logs.clear()
    run_pipeline(tmp_path, PipelineConfig(**settings | {"lam": 1.0}), log=logs.append,
                 progress=False)  # only the PPO stage depends on lam
    assert "[lp] reused" in logs and "[pg] reused" not in logs
    assert json.loads((tmp_path / "pg_summary.json").read_text())["lam"] == 1.0
    before = (tmp_path / "ppo" / "policy.pt").read_bytes()
    logs.clear()
    run_pipeline(tmp_path, PipelineConfig(**settings | {"lam": 1.0, "brex_steps": 1_500}),
                 log=logs.append, progress=False)  # a new posterior: PPO must not be reused
    assert "[brex] reused" not in logs and "[pg] reused" not in logs
    assert (tmp_path / "ppo" / "policy.pt").read_bytes() != before


@pytest.mark.slow
def test_the_active_pipeline_reports_its_rounds_and_resumes(tmp_path):
    from broil.app.pipeline import PipelineConfig, run_pipeline

    settings = dict(active=True, queries=6, active_brex_steps=2_000, brex_chains=2, lp_lams=3,
                    pg_epochs=1, pg_steps_per_epoch=200, eval_episodes=2)
    logs = []
    summary = run_pipeline(tmp_path, PipelineConfig(**settings), log=logs.append,
                           progress=False)
    for name in ("active/rounds.json", "active/active.png", "active/posterior.npz",
                 "lp_frontier.json", "ppo/policy.pt", "report.md"):
        assert (tmp_path / name).exists(), name
    assert not (tmp_path / "brex_chain.npz").exists()  # the active rounds replace B-REX's
    assert summary["active"][-1]["queries"] == 6
    report = (tmp_path / "report.md").read_text()
    assert "active B-REX" in report and "| queries | mass on the straight route |" in report
    logs.clear()
    run_pipeline(tmp_path, PipelineConfig(**settings), log=logs.append, progress=False)
    assert all(f"[{s}] reused" in logs for s in ("demos", "active", "lp", "pg"))
    logs.clear()
    before = json.loads((tmp_path / "active" / "rounds.json").read_text())
    run_pipeline(tmp_path, PipelineConfig(**settings | {"queries": 8}), log=logs.append,
                 progress=False)  # more queries: a new posterior, so a new LP and PPO
    assert "[active] reused" not in logs and "[lp] reused" not in logs
    after = json.loads((tmp_path / "active" / "rounds.json").read_text())
    assert after[-1]["queries"] == 8
    # they continue the rounds already run (a rerun would time its chains anew)
    assert [r["brex_seconds"] for r in after[:len(before) - 1]] == [
        r["brex_seconds"] for r in before[:-1]]
    assert [r["asked"] for r in after[:len(before) - 1]] == [r["asked"] for r in before[:-1]]
    # fewer queries than were asked: the rounds start again
    run_pipeline(tmp_path, PipelineConfig(**settings | {"queries": 4}), log=logs.append,
                 progress=False)
    again = json.loads((tmp_path / "active" / "rounds.json").read_text())
    assert again[-1]["queries"] == 4 and again[0]["brex_seconds"] != after[0]["brex_seconds"]
