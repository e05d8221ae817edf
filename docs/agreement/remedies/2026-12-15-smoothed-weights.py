"""VPG with smoothed BROIL weights: c = the mean over 64 draws of broil_weights(psi +
s * std(psi) * z), z standard normal (fixed draws), i.e. the supergradient of CVaR
smoothed over returns perturbed by s times their spread across hypotheses; s decays
linearly to 0 over the epochs (2026-12-15-scaling.txt, part 9). A probe: it patches
pg.policy_gradient.broil_step_weights.

    python docs/agreement/remedies/2026-12-15-smoothed-weights.py vpg 0.01,0.03 0,1
"""

import json
import sys
from concurrent.futures import ProcessPoolExecutor

SETTINGS = [(0.5, 0.5), (0.5, 0.25)]


def run(job):
    import numpy as np

    import pg.policy_gradient as pg_module
    from broil.app.agreement import make_env, measure_setting
    from broil.risk import broil_weights
    from pg import tabular

    method, scale, alpha, lam, seed = job
    original = pg_module.broil_step_weights
    epochs = tabular.SAMPLED_DEFAULTS[method]["epochs"]
    state = {"epoch": 0}

    def smoothed(psi_features, posterior, a, x):
        stats = original(psi_features, posterior, a, x)
        psi = stats["psi"]
        s = scale * (1 - state["epoch"] / epochs) * psi.std()
        state["epoch"] += 1
        # the same draws every epoch: c is a smooth function of psi, no new noise
        z = np.random.default_rng(12345).normal(size=(64, len(psi)))
        c = np.mean([broil_weights(psi + s * row, posterior.probs, a, x) for row in z], 0)
        return stats | {"c": c, "w_bar": posterior.weights.T @ c}

    pg_module.broil_step_weights = smoothed
    mdp, post = make_env("gridworld", 0)
    row = measure_setting(mdp, post, "gridworld", method, alpha, lam, seed)
    return {"method": method, "scale": scale, "alpha": alpha, "lam": lam, "seed": seed,
            "gap": row["gap"]}


if __name__ == "__main__":
    method = sys.argv[1]
    scales = [float(b) for b in sys.argv[2].split(",")]
    seeds = [int(s) for s in sys.argv[3].split(",")]
    jobs = [(method, b, a, x, s) for b in scales for s in seeds for a, x in SETTINGS]
    with ProcessPoolExecutor(2) as pool:
        for row in pool.map(run, jobs):
            print(json.dumps(row), flush=True)
