"""Policy-gradient BROIL speed.

1. Wall time per epoch of BROIL-PPO on CartPole-v1 with m = 1, 100 and 10,000 posterior
   samples (weights within 1e-6 of (1, 1), so the runs learn alike). KL early stopping is
   off here so every epoch does the same 80 + 80 updates and only m differs. Target: m = 10,000 at
   most 1.1 times m = 1 (the successor-feature critic makes the update independent of m).
2. Steps per second of our PPO (lam = 1, the environment reward as the one hypothesis)
   against Stable-Baselines3 PPO with the same network ((64, 64) tanh, separate actor and
   critic), batch (4,000 steps from 4 environments), full-batch updates (80 epochs of one
   4,000-sample batch), target KL 0.01, gamma 0.99, GAE lambda 0.97, on CartPole-v1 and
   HalfCheetah-v5, in the same run. Stable-Baselines3 and MuJoCo are benchmark-only:
   ``pip install stable-baselines3 "gymnasium[mujoco]"``.

    python benchmarks/pg_speed.py [--epochs 5] [--skip-sb3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from broil import RewardPosterior
from broil.envs.posteriors import CARTPOLE, PosteriorSpec
from pg import Config, train


def epoch_time_vs_m(epochs: int) -> list[dict]:
    rows = []
    for m in (1, 100, 10_000):
        # every hypothesis within 1e-6 of the same weights: the learning (and so the
        # episodes the rollouts produce) is the same for every m, only m's cost differs
        weights = 1.0 + 1e-6 * np.random.default_rng(0).normal(size=(m, 2))
        spec = PosteriorSpec(f"random-{m}", CARTPOLE.feature_fn, RewardPosterior(weights),
                             CARTPOLE.feature_names)
        config = Config(epochs=epochs, lam=0.5, alpha=0.95, target_kl=1e9, seed=0)
        history = train(config, spec=spec, progress=False).history
        seconds = [r["seconds"] for r in history[1:]]  # the first epoch warms up torch
        rows.append({"m": m, "seconds_per_epoch": float(np.mean(seconds))})
        print(f"  m={m}: {rows[-1]['seconds_per_epoch']:.3f} s/epoch", flush=True)
    return rows


def ours_steps_per_second(env: str, epochs: int) -> float:
    """Steps per second over the epochs (set-up excluded, as SB3's model construction is)."""
    config = Config(env=env, posterior="env", lam=1.0, epochs=epochs, seed=0)
    history = train(config, progress=False).history
    return epochs * config.steps_per_epoch / sum(r["seconds"] for r in history)


def sb3_steps_per_second(env: str, epochs: int) -> float:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    vec = make_vec_env(env, n_envs=4, seed=0)
    model = PPO("MlpPolicy", vec, n_steps=1000, batch_size=4000, n_epochs=80,
                learning_rate=3e-4, gamma=0.99, gae_lambda=0.97, clip_range=0.2,
                target_kl=0.01, ent_coef=0.0,
                policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]),
                                   activation_fn=torch.nn.Tanh), seed=0, device="cpu")
    start = time.perf_counter()
    model.learn(total_timesteps=epochs * 4000)
    return epochs * 4000 / (time.perf_counter() - start)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--epochs", type=int, default=5)
    parser.add_argument("--skip-sb3", action="store_true")
    args = parser.parse_args(argv)

    print("BROIL-PPO epoch time against the posterior size m (CartPole-v1):")
    rows = epoch_time_vs_m(args.epochs + 1)
    base = rows[0]["seconds_per_epoch"]
    print("\n| m | s / epoch | ratio to m = 1 |\n|---:|---:|---:|")
    for r in rows:
        seconds = r["seconds_per_epoch"]
        print(f"| {r['m']:,} | {seconds:.3f} | {seconds / base:.3f} |")

    # the only m-dependent work of an epoch, timed alone (noise-free compared to an epoch)
    from pg.core import broil_step_weights

    episodes = np.random.default_rng(1).normal(size=(40, 2))
    for m in (1, 10_000):
        post = RewardPosterior(np.random.default_rng(0).normal(size=(m, 2)))
        start = time.perf_counter()
        for _ in range(100):
            broil_step_weights(episodes, post, 0.95, 0.5)
        print(f"psi, c and w_bar for m = {m:,}: {(time.perf_counter() - start) * 10:.3f} ms "
              "per epoch")

    if args.skip_sb3:
        return
    print("\nsteps per second, ours against Stable-Baselines3 PPO (same settings):")
    table = []
    for env in ("CartPole-v1", "HalfCheetah-v5"):
        ours = ours_steps_per_second(env, args.epochs)
        sb3 = sb3_steps_per_second(env, args.epochs)
        table.append((env, ours, sb3))
        print(f"  {env}: ours {ours:,.0f}, SB3 {sb3:,.0f}", flush=True)
    print("\n| env | ours steps/s | SB3 steps/s | ours / SB3 |\n|---|---:|---:|---:|")
    for env, ours, sb3 in table:
        print(f"| {env} | {ours:,.0f} | {sb3:,.0f} | {ours / sb3:.2f} |")


if __name__ == "__main__":
    main()
