"""Where a HalfCheetah / Ant epoch's environment time goes (issue 15: pick the step by
measurement).

n copies of HalfCheetah-v5 or Ant-v5 (n = K agents x E environments of a batch), random
actions in [-1, 1], env steps per second of all copies together, each way timed in turn in
one run:

* ``gym sync``: what pg trains on today: ``SyncVectorEnv`` (same-step autoreset) of
  ``gym.make(ENV)`` wrapped in ``FeatureReward`` (the locomotion features);
* ``gym sync, no features``: the same without ``FeatureReward``;
* ``gym async``: ``AsyncVectorEnv`` (one process per copy, shared memory);
* ``direct``: ``broil.envs.direct_mujoco.BATCHES[ENV]`` (the same model, reward terms,
  termination and seeding, tested equal to gymnasium's step by step), plus the features as
  arrays;
* ``mujoco.rollout`` (HalfCheetah only): all copies' 5 physics steps in one C call
  (``mujoco.rollout``, one thread), observations and rewards read from the returned states
  (speed only);
* ``mj_step only``: the physics of the copies and nothing else (the floor).

    python benchmarks/env_step_speed.py [--env Ant-v5] [--copies 4,16] [--steps 2000]

Run it on an otherwise idle machine; say so, and the load, with the numbers.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco
import numpy as np
from mujoco import rollout

from broil.envs.direct_mujoco import BATCHES, FRAME_SKIP
from broil.envs.posteriors import locomotion_features
from broil.envs.wrappers import FeatureReward


def timed(step, n: int, steps: int) -> float:
    """Env steps per second of ``step()`` advancing n copies, after 50 warm-up steps."""
    for _ in range(50):
        step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return n * steps / (time.perf_counter() - start)


def gym_vector(env_id: str, n: int, features: bool, asynchronous: bool = False):
    def make():
        env = gym.make(env_id)
        return FeatureReward(env, locomotion_features) if features else env

    cls = gym.vector.AsyncVectorEnv if asynchronous else gym.vector.SyncVectorEnv
    envs = cls([make] * n, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    envs.reset(seed=list(range(n)))
    return envs


def measure(env_id: str, n: int, steps: int) -> dict:
    batch = BATCHES[env_id](n)
    batch.reset(list(range(n)))
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(steps + 50, n, batch.nu))
    out = {}

    for name, kwargs in (("gym sync", {"features": True}),
                         ("gym sync, no features", {"features": False}),
                         ("gym async", {"features": True, "asynchronous": True})):
        envs = gym_vector(env_id, n, **kwargs)
        steps_of = iter(range(10 ** 9))
        out[name] = timed(lambda envs=envs, steps_of=steps_of:
                          envs.step(actions[next(steps_of) % len(actions)]), n, steps)
        envs.close()

    def direct():
        obs, reward, terminated, truncated, info = batch.step(
            actions[next(counter) % len(actions)])
        v = info["x_velocity"]  # locomotion_features, as arrays
        costs = info["reward_ctrl"] + info.get("reward_contact", 0.0) + info.get(
            "reward_survive", 0.0)
        np.stack([np.maximum(v, 0), np.minimum(v, 0), costs], axis=1)
        done = terminated | truncated
        if done.any():
            batch.reset(only=np.flatnonzero(done))

    counter = iter(range(10 ** 9))
    out["direct"] = timed(direct, n, steps)
    if env_id != "HalfCheetah-v5":
        out["mj_step only"] = physics_only(batch, n, steps)
        return out

    model = batch.model
    data = mujoco.MjData(model)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    size = mujoco.mj_stateSize(model, spec)
    state = np.empty((n, size))
    for i, d in enumerate(batch.data):
        mujoco.mj_getState(model, d, state[i], spec)

    def rolled():
        nonlocal state
        a = actions[next(counter) % len(actions)]
        control = np.repeat(a[:, None, :], FRAME_SKIP, axis=1)  # (n, 5, nu)
        states, _ = rollout.rollout(model, data, state, control, nstep=FRAME_SKIP)
        x_before = state[:, 1]
        state = states[:, -1]
        (state[:, 1] - x_before) / batch.dt  # x velocity; qpos starts after time
        -0.1 * np.sum(a * a, axis=1)

    counter = iter(range(10 ** 9))
    out["mujoco.rollout"] = timed(rolled, n, steps)

    out["mj_step only"] = physics_only(batch, n, steps)
    return out


def physics_only(batch, n: int, steps: int) -> float:
    def physics():
        for d in batch.data:
            mujoco.mj_step(batch.model, d, nstep=FRAME_SKIP)

    return timed(physics, n, steps)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="HalfCheetah-v5", choices=tuple(BATCHES),
                        help="environment (default %(default)s)")
    parser.add_argument("--copies", default="4,16", help="numbers of copies (default 4,16)")
    parser.add_argument("--steps", type=int, default=2000, help="vector steps timed")
    args = parser.parse_args(argv)
    rows = {int(n): measure(args.env, int(n), args.steps) for n in args.copies.split(",")}
    names = list(next(iter(rows.values())))
    print("| way | " + " | ".join(f"{n} copies: steps/s (x gym sync)" for n in rows) + " |")
    print("|---|" + "---:|" * len(rows))
    for name in names:
        cells = [f"{rows[n][name]:,.0f} ({rows[n][name] / rows[n]['gym sync']:.2f}x)"
                 for n in rows]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
