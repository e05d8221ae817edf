"""LP versus policy gradient: how close each estimator gets to the exact BROIL optimum.

The relative gap of a policy pi is

    (LP optimum - objective of pi, evaluated exactly) / (LP optimum - objective of uniform)

so 0 is optimal and 1 is no better than acting at random. Part of the front end
(``broil.app``): it composes ``lp`` (the optimum) and ``pg`` (the estimators).

    python -m broil.app.agreement results/validate    # the README's table from saved runs
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from broil.envs import make_tabular, random_mdp
from broil.evaluation import evaluate_policy
from lp import solve_broil
from pg import tabular

ALPHAS = (0.0, 0.5, 0.9, 0.95, 0.99)
LAMS = (0.0, 0.25, 0.5, 0.75, 1.0)
ENVS = ("lava", "gridworld", "pointbot-grid", "random-mdp")


def make_env(name: str, seed: int = 0):
    """(mdp, posterior) for the agreement grid; ``random-mdp`` is ``broil.envs.random_mdp``
    (6 states, 3 actions, 3 features, 10 hypotheses)."""
    if name not in ENVS:
        raise ValueError(f"env must be one of {ENVS}, got {name!r}")
    if name == "random-mdp":
        return random_mdp(seed=seed)
    env = make_tabular(name)
    return env.mdp, env.posterior


def relative_gap(best: float, uniform: float, value: float) -> float:
    """``(best - value) / (best - uniform)``: 0 at the optimum, 1 at the uniform policy."""
    return (best - value) / max(best - uniform, 1e-12)


def uniform_objective(mdp, posterior, alpha: float, lam: float) -> float:
    """The exact BROIL objective of the uniform policy (the gap's reference point)."""
    uniform = np.full((mdp.n_states, mdp.n_actions), 1.0 / mdp.n_actions)
    return evaluate_policy(mdp, posterior, uniform, alpha, lam).objective


def policy_gap(mdp, posterior, policy, alpha: float, lam: float) -> float:
    """The relative gap of ``policy`` (S, A) to the LP optimum (``lp.solve_broil``)."""
    return relative_gap(solve_broil(mdp, posterior, alpha, lam).objective,
                        uniform_objective(mdp, posterior, alpha, lam),
                        evaluate_policy(mdp, posterior, policy, alpha, lam).objective)


def measure(env_name: str, method: str, alphas=ALPHAS, lams=LAMS, seed: int = 0,
            epochs: int = 30, progress=None, **options) -> list[dict]:
    """One row per (alpha, lam): LP optimum, uniform policy, the method's policy, the gap,
    and the gap after every iteration / epoch (``gap_history``)."""
    mdp, post = make_env(env_name, seed)
    rows = []
    for alpha in alphas:
        for lam in lams:
            best = solve_broil(mdp, post, alpha, lam)
            base = uniform_objective(mdp, post, alpha, lam)
            history: list[float] = []
            start = time.perf_counter()
            kwargs = dict(options) if method == "exact" else dict(options, epochs=epochs)
            policy = tabular.train(mdp, post, alpha, lam, method=method, seed=seed,
                                   history=history, **kwargs)
            seconds = time.perf_counter() - start
            ev = evaluate_policy(mdp, post, policy, alpha, lam)
            rows.append({
                "env": env_name, "method": method, "alpha": alpha, "lam": lam,
                "lp_objective": best.objective, "uniform_objective": base,
                "objective": ev.objective, "expected_return": ev.expected_return,
                "cvar": ev.cvar, "gap": relative_gap(best.objective, base, ev.objective),
                "seconds": seconds,
                "gap_history": [relative_gap(best.objective, base, v) for v in history],
            })
            if progress is not None:
                progress(rows[-1])
    return rows


TARGETS = {"exact": 1e-3, "ppo": 0.02, "vpg": 0.02, "rtg": 0.05}


def markdown_summary(folders) -> str:
    """One table row per ``agreement.json`` (as written by ``broil validate``): settings
    within the target, worst and median gap, seconds per setting, failing settings."""
    lines = ["| env | method | target | settings within | worst gap | median gap | "
             "s / setting | failing (alpha, lam) |", "|---|---|---:|---:|---:|---:|---:|---|"]
    for folder in folders:
        rows = json.loads((Path(folder) / "agreement.json").read_text())
        method, target = rows[0]["method"], TARGETS[rows[0]["method"]]
        gaps = np.array([r["gap"] for r in rows])
        failing = [f"({r['alpha']:g}, {r['lam']:g})" for r in rows if r["gap"] >= target]
        lines.append(
            f"| {rows[0]['env']} | {method} | {target:g} | {int(np.sum(gaps < target))} / "
            f"{len(rows)} | {gaps.max():.1e} | {np.median(gaps):.1e} | "
            f"{np.mean([r['seconds'] for r in rows]):.0f} | {', '.join(failing) or '-'} |")
    return "\n".join(lines)


if __name__ == "__main__":
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "results/validate")
    print(markdown_summary(sorted(p.parent for p in root.glob("*/agreement.json"))))
