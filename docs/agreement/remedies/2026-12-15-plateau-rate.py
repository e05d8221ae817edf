"""How often the gridworld's early-route plateau happens, per advantage scaling: PPO and
VPG at pg.tabular.train's defaults on a few gridworld settings, over training seeds
(2026-12-15-scaling.txt, part 6). One row per run, appended to OUT (JSON lines; a rerun
skips the runs already there).

    python docs/agreement/remedies/2026-12-15-plateau-rate.py OUT SEEDS
"""

import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

SETTINGS = [(0.5, 0.5), (0.5, 0.25)]
METHODS = ("ppo", "vpg")
SCALINGS = ("standardize", "none")


def run(job):
    from broil.app.agreement import make_env, measure_setting

    method, scaling, alpha, lam, seed = job
    mdp, post = make_env("gridworld", 0)
    row = measure_setting(mdp, post, "gridworld", method, alpha, lam, seed,
                          advantage_scaling=scaling)
    return {"method": method, "scaling": scaling, "alpha": alpha, "lam": lam, "seed": seed,
            "gap": row["gap"], "seconds": row["seconds"]}


if __name__ == "__main__":
    out, seeds = Path(sys.argv[1]), [int(s) for s in sys.argv[2].split(",")]
    done = set()
    if out.exists():
        done = {(r["method"], r["scaling"], r["alpha"], r["lam"], r["seed"])
                for r in map(json.loads, out.read_text().splitlines())}
    jobs = [(m, sc, a, x, s) for s in seeds for m in METHODS for sc in SCALINGS
            for a, x in SETTINGS if (m, sc, a, x, s) not in done]
    print(f"{len(jobs)} runs", flush=True)
    with ProcessPoolExecutor(2) as pool:
        for row in pool.map(run, jobs):
            with out.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(row, flush=True)
