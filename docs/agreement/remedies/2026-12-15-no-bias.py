"""VPG and PPO on the gridworld's (0.5, 0.5) with the linear policy and critic built
without their bias (on one-hot observations a bias is a logit shared by every state, so
the tabular softmax has a coupling the exact ascent lacks); seeds 0 and 1
(2026-12-15-scaling.txt, part 13). A probe: it patches pg.core.nn.Linear.

    python docs/agreement/remedies/2026-12-15-no-bias.py
"""

import json
from concurrent.futures import ProcessPoolExecutor


def run(job):
    import functools

    import pg.core as core
    from broil.app.agreement import make_env, measure_setting

    method, seed = job
    core.nn.Linear = functools.partial(core.nn.Linear, bias=False)
    mdp, post = make_env("gridworld", 0)
    row = measure_setting(mdp, post, "gridworld", method, 0.5, 0.5, seed)
    return {"method": method, "bias": False, "alpha": 0.5, "lam": 0.5, "seed": seed,
            "gap": row["gap"]}


if __name__ == "__main__":
    jobs = [(m, s) for m in ("vpg", "ppo") for s in (0, 1)]
    with ProcessPoolExecutor(2) as pool:
        for row in pool.map(run, jobs):
            print(json.dumps(row), flush=True)
