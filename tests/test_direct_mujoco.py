"""broil.envs.direct_mujoco: HalfCheetah-v5 stepped directly with MuJoCo is gymnasium's
HalfCheetah-v5, observation for observation, reward for reward, to the last bit."""

import gymnasium as gym
import numpy as np
import pytest

from broil.envs.direct_mujoco import HalfCheetahBatch


def test_the_direct_path_is_gymnasiums_halfcheetah_for_1000_steps():
    seeds = [0, 1, 7]
    envs = [gym.make("HalfCheetah-v5") for _ in seeds]
    batch = HalfCheetahBatch(len(seeds))
    expected = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)])
    np.testing.assert_array_equal(batch.reset(seeds), expected)
    rng = np.random.default_rng(0)
    for t in range(1000):
        actions = rng.uniform(-1, 1, size=(len(seeds), 6))
        obs, reward, terminated, truncated, info = batch.step(actions)
        for i, env in enumerate(envs):
            o, r, term, trunc, inf = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o, err_msg=f"step {t}, copy {i}")
            assert reward[i] == r and terminated[i] == term and truncated[i] == trunc, t
            for key in ("x_position", "x_velocity", "reward_forward", "reward_ctrl"):
                assert info[key][i] == inf[key], (t, key)
    assert truncated.all()  # gymnasium's 1,000-step limit


def test_resetting_some_copies_leaves_the_others_and_repeats_gymnasiums_reset():
    batch = HalfCheetahBatch(2)
    batch.reset([3, 4])
    batch.step(np.zeros((2, 6)))
    before = batch.reset(only=[]).copy()
    after = batch.reset([5], only=[1])
    np.testing.assert_array_equal(after[0], before[0])
    np.testing.assert_array_equal(after[1], gym.make("HalfCheetah-v5").reset(seed=5)[0])


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="n must be a positive integer"):
        HalfCheetahBatch(0)
    batch = HalfCheetahBatch(2)
    with pytest.raises(ValueError, match="one seed per copy reset"):
        batch.reset([1])
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 6\)"):
        batch.step(np.zeros(6))
