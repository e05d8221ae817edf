"""broil.envs.direct_mujoco: HalfCheetah-v5 and Ant-v5 stepped directly with MuJoCo are
gymnasium's, observation for observation, reward for reward, to the last bit."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from broil.envs.direct_mujoco import BATCHES, AntBatch, HalfCheetahBatch
from broil.envs.posteriors import ANT, CHEETAH

SPECS = {"HalfCheetah-v5": CHEETAH, "Ant-v5": ANT}


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [np.float64, np.float32])  # pg's actions are float32
@pytest.mark.parametrize("env_id", ["HalfCheetah-v5", "Ant-v5"])
def test_the_direct_path_is_gymnasiums_environment_for_1000_steps(env_id, dtype):
    """Every copy is reset again (same seed stream) when gymnasium's would end: Ant's
    random actions make it fall now and then, so its termination is checked too."""
    seeds = [0, 1, 7]
    envs = [gym.make(env_id) for _ in seeds]
    batch = BATCHES[env_id](len(seeds))
    expected = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)])
    np.testing.assert_array_equal(batch.reset(seeds), expected)
    rng, ends = np.random.default_rng(0), 0
    for t in range(1000):
        actions = rng.uniform(-1, 1, size=(len(seeds), batch.nu)).astype(dtype)
        obs, reward, terminated, truncated, info = batch.step(actions)
        for i, env in enumerate(envs):
            o, r, term, trunc, inf = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o, err_msg=f"step {t}, copy {i}")
            assert reward[i] == r and terminated[i] == term and truncated[i] == trunc, t
            assert set(info) == set(inf), t
            for key in inf:
                assert info[key][i] == inf[key], (t, key)
            if term or trunc:
                ends += 1
                np.testing.assert_array_equal(batch.reset(only=[i])[i], env.reset()[0])
    assert truncated.all() or ends  # gymnasium's 1,000-step limit, or falls
    if env_id == "Ant-v5":
        assert terminated.dtype == bool


def test_resetting_some_copies_leaves_the_others_and_repeats_gymnasiums_reset():
    batch = HalfCheetahBatch(2)
    batch.reset([3, 4])
    batch.step(np.zeros((2, 6)))
    before = batch.reset(only=[]).copy()
    after = batch.reset([5], only=[1])
    np.testing.assert_array_equal(after[0], before[0])
    np.testing.assert_array_equal(after[1], gym.make("HalfCheetah-v5").reset(seed=5)[0])


def test_bad_arguments_are_refused():
    from broil.envs.direct_mujoco import DirectMujocoVectorEnv

    with pytest.raises(ValueError, match="n must be a positive integer"):
        HalfCheetahBatch(0)
    with pytest.raises(ValueError, match=r"actions must have shape \(1, 8\)"):
        AntBatch(1).step(np.zeros((1, 6)))
    with pytest.raises(ValueError, match="env_id must be one of"):
        DirectMujocoVectorEnv(1, CHEETAH.feature_fn, env_id="Hopper-v5")
    batch = HalfCheetahBatch(2)
    with pytest.raises(ValueError, match="one seed per copy reset"):
        batch.reset([1])
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 6\)"):
        batch.step(np.zeros(6))


@pytest.mark.parametrize("env_id", ["HalfCheetah-v5", "Ant-v5"])
def test_the_vector_env_is_a_sync_vector_env_of_feature_reward_across_resets(env_id):
    """What pg reads of a step (observations, features, true rewards, the last
    observation of a finished episode) is the same as gymnasium's, over two time limits."""
    from broil.envs.direct_mujoco import DirectMujocoVectorEnv
    from broil.envs.wrappers import FeatureReward

    spec = SPECS[env_id]
    n, limit = 3, 30
    reference = gym.vector.SyncVectorEnv(
        [lambda: FeatureReward(gym.make(env_id, max_episode_steps=limit),
                               spec.feature_fn, spec.posterior, spec.name)] * n,
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    direct = DirectMujocoVectorEnv(n, spec.feature_fn, spec.posterior, limit, env_id=env_id)
    assert direct.single_action_space == reference.single_action_space
    np.testing.assert_array_equal(direct.reset(seed=[4, 5, 6])[0],
                                  reference.reset(seed=[4, 5, 6])[0])
    rng = np.random.default_rng(1)
    for t in range(2 * limit + 5):
        actions = rng.uniform(-1, 1, size=(n, direct.batch.nu)).astype(np.float32)
        ours, theirs = direct.step(actions), reference.step(actions)
        for a, b in zip(ours[:4], theirs[:4], strict=True):
            np.testing.assert_array_equal(a, b, err_msg=f"step {t}")
        done = ours[2] | ours[3]
        for key in ("features", "true_reward"):
            mine = np.array(ours[4][key], dtype=float)
            want = np.array(theirs[4][key], dtype=float) if key in theirs[4] else 0 * mine
            if done.any():
                mine[done] = np.asarray(ours[4]["final_info"][key], dtype=float)[done]
                want[done] = np.asarray(theirs[4]["final_info"][key], dtype=float)[done]
            np.testing.assert_array_equal(mine, want, err_msg=f"{key}, step {t}")
        for i in np.flatnonzero(done):
            np.testing.assert_array_equal(ours[4]["final_obs"][i], theirs[4]["final_obs"][i])
    assert t > 2 * limit


TINY = dict(env="HalfCheetah-v5", posterior="cheetah", epochs=2, steps_per_epoch=200,
            n_envs=2, train_pi_iters=3, train_v_iters=3, normalize_obs=True,
            max_episode_steps=60)


def assert_identical_runs(a, b):
    for x, y in zip(a.history, b.history, strict=True):
        assert {k: v for k, v in x.items() if k not in ("seconds", "steps_per_second")} == {
            k: v for k, v in y.items() if k not in ("seconds", "steps_per_second")}
    for key, value in a.actor.state_dict().items():
        assert torch.equal(b.actor.state_dict()[key], value), key


@pytest.mark.parametrize("env", [{}, {"env": "Ant-v5", "posterior": "ant"}])
def test_pg_train_on_the_direct_path_is_the_same_run_to_the_last_bit(env):
    from pg import Config, train

    options = TINY | env
    gym_run = train(Config(**options), progress=False)
    direct_run = train(Config(**options, env_backend="direct-mujoco"), progress=False)
    assert_identical_runs(gym_run, direct_run)


def test_a_batch_on_the_direct_path_is_the_same_batch():
    import dataclasses

    from pg import Config, train_batch

    configs = [Config(**TINY, alpha=0.5, seed=1), Config(**TINY, alpha=0.95, lam=0.2, seed=2)]
    gym_runs = train_batch(configs)
    direct = train_batch([dataclasses.replace(c, env_backend="direct-mujoco")
                          for c in configs])
    for a, b in zip(gym_runs, direct, strict=True):
        assert_identical_runs(a, b)


def test_the_direct_path_refuses_other_environments():
    from pg import Config

    with pytest.raises(ValueError, match="direct-mujoco' steps"):
        Config(env="CartPole-v1", posterior="cartpole", env_backend="direct-mujoco")
    with pytest.raises(ValueError, match="env_backend must be one of"):
        Config(env_backend="envpool")
