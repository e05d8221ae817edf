"""A 21-agent HalfCheetah sweep (issue 15): aggregate env steps per second, each way in turn
in one run, on all the machine's cores (``--workers``, default 2).

Figure 12's grid: alpha in (0, .3, .5, .8, .9, .95, .99) x lam in (0, .12, .2), one seed,
PPO with the paper's settings ((64, 64), 4,000 steps per epoch, 80 + 80 updates,
observations normalised), ``--epochs`` epochs per agent (default 2). Training time only
(no evaluation), wall clock from the first process starting to the last finishing:

* ``process pool``: ``broil sweep --agents-per-process 1``: one ``pg.train`` per run,
  ``--workers`` processes;
* ``batched``: ``--workers`` processes, each training its share of the 21 agents as one
  batch (``pg.train_batch``), gymnasium environments;
* ``batched, direct-mujoco``: the same on ``env_backend="direct-mujoco"`` (bit-identical
  steps, tested);
* ``SB3 PPO``: Stable-Baselines3 PPO with the same network, batch and updates, 21 runs on a
  ``--workers`` process pool (``pip install stable-baselines3``; skipped if missing).

    python benchmarks/sweep_speed.py [--epochs 2] [--workers 2] [--skip-sb3]

One torch thread per process (``pg.threads``). Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import time
from concurrent.futures import ProcessPoolExecutor

from pg import Config, train, train_batch
from pg.sweep import batches

ALPHAS = (0.0, 0.3, 0.5, 0.8, 0.9, 0.95, 0.99)
LAMS = (0.0, 0.12, 0.2)


def configs(epochs: int, backend: str = "gymnasium") -> list[Config]:
    return [Config(env="HalfCheetah-v5", posterior="cheetah", alpha=a, lam=lam, seed=0,
                   epochs=epochs, normalize_obs=True, env_backend=backend)
            for a in ALPHAS for lam in LAMS]


def train_one(config: Config) -> None:
    train(config, progress=False, threads=1)


def train_group(group: list[Config]) -> None:
    train_batch(group, threads=1)


def sb3_one(args) -> None:
    epochs, seed = args
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(1)
    vec = make_vec_env("HalfCheetah-v5", n_envs=4, seed=seed)
    model = PPO("MlpPolicy", vec, n_steps=1000, batch_size=4000, n_epochs=80,
                learning_rate=3e-4, gamma=0.99, gae_lambda=0.97, clip_range=0.2,
                target_kl=0.01, policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]),
                                                   activation_fn=torch.nn.Tanh),
                seed=seed, device="cpu")
    model.learn(total_timesteps=epochs * 4000)


def wall(fn, jobs, workers: int) -> float:
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers) as pool:
        list(pool.map(fn, jobs))
    return time.perf_counter() - start


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--epochs", type=int, default=2, help="epochs per agent (default 2)")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--skip-sb3", action="store_true", help="leave out SB3 PPO")
    args = parser.parse_args(argv)
    runs = configs(args.epochs)
    steps = len(runs) * args.epochs * runs[0].steps_per_epoch
    per_process = -(-len(runs) // args.workers)
    ways = {
        "process pool (pg.train per run)": (train_one, runs),
        "batched (gymnasium)": (train_group, batches(runs, per_process)),
        "batched, direct-mujoco": (train_group, batches(
            [dataclasses.replace(c, env_backend="direct-mujoco") for c in runs], per_process)),
    }
    if not args.skip_sb3 and importlib.util.find_spec("stable_baselines3"):
        ways["SB3 PPO (per run)"] = (sb3_one, [(args.epochs, i) for i in range(len(runs))])
    print(f"{len(runs)} HalfCheetah agents x {args.epochs} epochs x 4,000 steps, "
          f"{args.workers} processes ({per_process} agents per batch)")
    print("| way | wall s | aggregate env steps/s | x process pool |")
    print("|---|---:|---:|---:|")
    base = None
    for name, (fn, jobs) in ways.items():
        seconds = wall(fn, jobs, args.workers)
        rate = steps / seconds
        base = base or rate
        print(f"| {name} | {seconds:.1f} | {rate:,.0f} | {rate / base:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
