"""VPG with the BROIL weights c averaged over epochs (c_t = beta c_{t-1} + (1 - beta) c of
the epoch's psi), on the gridworld's (0.5, 0.5) and (0.5, 0.25) (2026-12-15-scaling.txt,
part 8). A probe: it patches pg.policy_gradient.broil_step_weights, nothing of the library.

    python docs/agreement/remedies/2026-12-15-weights-ema.py vpg 0.9,0.97 0,1
"""

import json
import sys
from concurrent.futures import ProcessPoolExecutor

SETTINGS = [(0.5, 0.5), (0.5, 0.25)]


def run(job):
    import pg.policy_gradient as pg_module
    from broil.app.agreement import make_env, measure_setting

    method, beta, alpha, lam, seed = job
    original = pg_module.broil_step_weights
    state = {}

    def averaged(psi_features, posterior, a, x):
        stats = original(psi_features, posterior, a, x)
        c = stats["c"] if "c" not in state else beta * state["c"] + (1 - beta) * stats["c"]
        state["c"] = c
        return stats | {"c": c, "w_bar": posterior.weights.T @ c}

    pg_module.broil_step_weights = averaged
    mdp, post = make_env("gridworld", 0)
    row = measure_setting(mdp, post, "gridworld", method, alpha, lam, seed)
    return {"method": method, "beta": beta, "alpha": alpha, "lam": lam, "seed": seed,
            "gap": row["gap"]}


if __name__ == "__main__":
    method = sys.argv[1]
    betas = [float(b) for b in sys.argv[2].split(",")]
    seeds = [int(s) for s in sys.argv[3].split(",")]
    jobs = [(method, b, a, x, s) for b in betas for s in seeds for a, x in SETTINGS]
    with ProcessPoolExecutor(2) as pool:
        for row in pool.map(run, jobs):
            print(json.dumps(row), flush=True)
