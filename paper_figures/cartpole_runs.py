"""Shared by Figures 1 and 2: BROIL-PPO runs on CartPole with the paper's two-hypothesis
posterior, one run directory per (alpha, lam, seed) under results/cartpole/, reused when
already trained (and resumed from its checkpoint when a run was interrupted). Every alpha
from ``worst_case_alpha`` (0.95: the smaller hypothesis's probability is 0.05) on is the
same objective, the worse hypothesis's return, so those alphas share one run."""

from __future__ import annotations

import os
from pathlib import Path

from broil.envs.posteriors import CARTPOLE
from broil.processes import worker_pool
from broil.risk import same_objective_alpha

ROOT = Path("results/cartpole")
#: the full runs' budget, in epochs of 4,000 steps: at 50 the risk-averse runs (lam 0 and
#: 0.1 at alpha 0.95) had not left the local optimum of letting the pole fall, which they
#: leave between epochs 80 and 100 (docs/pg-vs-references.md)
EPOCHS = 150


def settings(quick: bool) -> dict:
    return dict(epochs=8, steps_per_epoch=2000) if quick else dict(epochs=EPOCHS)


def trained_alpha(alpha: float) -> float:
    """The alpha a run for ``alpha`` trains at: itself, or ``worst_case_alpha`` when it is
    at least that (the same objective)."""
    return same_objective_alpha(alpha, CARTPOLE.posterior.probs)


def run_dir(alpha: float, lam: float, seed: int, quick: bool) -> Path:
    """The run's folder; the full runs' names carry their budget (``EPOCHS``)."""
    return (ROOT / ("quick" if quick else f"e{EPOCHS}")
            / f"a{trained_alpha(alpha):g}-l{lam:g}-s{seed}")


def _train_one(job) -> str:
    alpha, lam, seed, quick = job
    from pg import Config, train

    out = run_dir(alpha, lam, seed, quick)
    if not (out / "policy.pt").exists():
        config = Config(env="CartPole-v1", posterior="cartpole", algo="ppo",
                        alpha=trained_alpha(alpha),
                        lam=lam, seed=seed, **settings(quick))
        train(config, run_dir=out, progress=False,  # one torch thread per process
              resume=(out / "checkpoint.pt").exists(), threads=1)
    return str(out)


def train_all(jobs, workers: int | None = None) -> list[Path]:
    """Train every (alpha, lam, seed, quick) job that is not done yet, in parallel."""
    workers = workers or os.cpu_count() or 1
    todo = list({run_dir(*j): j for j in jobs if not (run_dir(*j) / "policy.pt").exists()}
                .values())  # one job per run: alphas that share a run train it once
    if todo:
        print(f"training {len(todo)} CartPole runs on {workers} processes ...", flush=True)
        with worker_pool(workers) as pool:
            for i, path in enumerate(pool.map(_train_one, todo), 1):
                print(f"  [{i}/{len(todo)}] {path}", flush=True)
    return [run_dir(*j) for j in jobs]
