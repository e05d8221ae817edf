"""One sampled method on chosen settings of one environment, over training seeds, with
``pg.Config`` options over ``pg.tabular.SAMPLED_DEFAULTS`` (2026-12-17-rtg-and-ties.txt).
One JSON line per run; the MDP is the table's (the random MDP is ``random_mdp(seed=0)``
at every training seed).

    python docs/agreement/remedies/2026-12-17-settings-probe.py \
        METHOD ENV ALPHA:LAM,... SEEDS WORKERS NAME=VALUE ...

e.g. ``... rtg gridworld 0.5:0.25,0.5:0.5,0.95:0.75 0,1,2,3 1 steps_per_epoch=2000
epochs=200`` (values read as JSON).
"""

import json
import sys
from concurrent.futures import ProcessPoolExecutor


def run(job):
    from broil.app.agreement import make_env, measure_setting

    method, env, options, alpha, lam, seed = job
    mdp, post = make_env(env, 0)
    row = measure_setting(mdp, post, env, method, alpha, lam, seed, **options)
    return {"method": method, "env": env, **options, "alpha": alpha, "lam": lam,
            "seed": seed, "gap": row["gap"], "seconds": round(row["seconds"], 1)}


if __name__ == "__main__":
    method, env, settings, seeds, workers, *pairs = sys.argv[1:]
    options = {name: json.loads(v) for name, v in (pair.split("=", 1) for pair in pairs)}
    points = [tuple(float(x) for x in point.split(":")) for point in settings.split(",")]
    jobs = [(method, env, options, a, x, int(s)) for s in seeds.split(",") for a, x in points]
    with ProcessPoolExecutor(int(workers)) as pool:
        for row in pool.map(run, jobs):
            print(json.dumps(row), flush=True)
