"""Training speed when runs share the machine: torch's default threads against one thread.

    python benchmarks/threads_under_load.py [--env PointBot-v0] [--epochs 4] [--steps 4000]

Each measurement is a fresh process (``python -c``) that trains ``--epochs`` epochs with
``pg.train`` and prints its environment steps per second (after the first epoch, which
pays for imports and warm-up). Four situations, in one run so their ratios compare:

* alone, with ``threads`` = 1 (the project's default) and with torch's default count;
* two runs at once, both with 1 thread, and both with torch's default;
* a two-worker ``pg.sweep`` of two runs against the same two runs one after the other.

The target of issue 14: each of two concurrent runs keeps at least 0.9 of its speed alone.
Prints a markdown table; the figures of docs/robustness.md come from it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

TRAIN = """
import json, sys, time
import torch
from pg import Config, train
threads = None if {threads!r} == "default" else int({threads!r})
config = Config(env={env!r}, posterior={posterior!r}, algo="ppo", epochs={epochs},
                steps_per_epoch={steps}, normalize_obs=True, seed={seed})
result = train(config, progress=False, threads=threads)
rates = [row["steps_per_second"] for row in result.history[1:]]
print(json.dumps({{"steps_per_second": sum(rates) / len(rates),
                  "threads": torch.get_num_threads()}}))
"""

POSTERIORS = {"PointBot-v0": "pointbot", "CartPole-v1": "cartpole"}


def start(args, threads, seed=0) -> subprocess.Popen:
    code = TRAIN.format(threads=threads, env=args.env, posterior=POSTERIORS[args.env],
                        epochs=args.epochs, steps=args.steps, seed=seed)
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)


def rate(proc: subprocess.Popen) -> float:
    out, _ = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark run failed with exit code {proc.returncode}")
    return json.loads(out.strip().splitlines()[-1])["steps_per_second"]


def concurrent(args, threads) -> list[float]:
    procs = [start(args, threads, seed) for seed in range(2)]
    return [rate(p) for p in procs]


SWEEP = """
import sys, time
from pg.sweep import SweepSpec, sweep, run_one
spec = SweepSpec(env={env!r}, posterior={posterior!r}, alphas=(0.95,), lams=(0.0, 1.0),
                 seeds=1, eval_episodes=2,
                 config={{"epochs": {epochs}, "steps_per_epoch": {steps},
                          "normalize_obs": True}})
start = time.perf_counter()
if sys.argv[1] == "sweep":
    sweep(spec, sys.argv[2], workers=2, log=lambda *a: None)
else:
    for alpha, lam, seed in spec.runs():
        run_one(spec, sys.argv[2], alpha, lam, seed)
print(time.perf_counter() - start)
"""


def sweep_seconds(args, mode: str) -> float:
    code = SWEEP.format(env=args.env, posterior=POSTERIORS[args.env], epochs=args.epochs,
                        steps=args.steps)
    with tempfile.TemporaryDirectory() as root:
        out = subprocess.run([sys.executable, "-c", code, mode, root], check=True,
                             stdout=subprocess.PIPE, text=True).stdout
    return float(out.strip().splitlines()[-1])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="PointBot-v0", choices=sorted(POSTERIORS))
    parser.add_argument("--epochs", type=int, default=4)
    parser.add_argument("--steps", type=int, default=4000)
    args = parser.parse_args(argv)
    print(f"{args.env}, PPO, {args.epochs} epochs x {args.steps} steps, "
          f"{os.cpu_count()} cores; steps/s averaged over epochs 2..{args.epochs}\n")
    rows = []
    for threads in ("1", "default"):
        alone = rate(start(args, threads))
        pair = concurrent(args, threads)
        rows.append((threads, alone, pair))
    print("| torch threads per run | alone (steps/s) | two at once, each (steps/s) "
          "| two at once / alone |")
    print("|---|---:|---:|---:|")
    for threads, alone, pair in rows:
        label = "1 (broil's default)" if threads == "1" else f"torch default ({os.cpu_count()})"
        print(f"| {label} | {alone:,.0f} | {pair[0]:,.0f} / {pair[1]:,.0f} | "
              f"{min(pair) / alone:.2f} |")
    sequential = sweep_seconds(args, "sequential")
    parallel = sweep_seconds(args, "sweep")
    print(f"\nsweep of 2 runs: sequential {sequential:.1f} s, 2 workers {parallel:.1f} s "
          f"(speed-up {sequential / parallel:.2f}x)")


if __name__ == "__main__":
    start_time = time.perf_counter()
    main()
    print(f"\n({time.perf_counter() - start_time:.0f} s)")
