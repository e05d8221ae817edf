"""pg.Config options over pg.tabular.SAMPLED_DEFAULTS on the gridworld's two plateau
settings, (0.5, 0.5) and (0.5, 0.25), over training seeds (2026-12-15-scaling.txt,
parts 10 and 14). One JSON line per run.

    python docs/agreement/remedies/2026-12-15-options-on-plateaus.py vpg 0,1 ent_coef 0.05,0.2
"""

import json
import sys
from concurrent.futures import ProcessPoolExecutor


def value(text: str):
    """An option's value: JSON (numbers, true / false), else the text itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


SETTINGS = [(0.5, 0.5), (0.5, 0.25)]


def run(job):
    from broil.app.agreement import make_env, measure_setting

    method, name, value, alpha, lam, seed = job
    mdp, post = make_env("gridworld", 0)
    row = measure_setting(mdp, post, "gridworld", method, alpha, lam, seed, **{name: value})
    return {"method": method, name: value, "alpha": alpha, "lam": lam, "seed": seed,
            "gap": row["gap"]}


if __name__ == "__main__":
    method, seeds, name, values = sys.argv[1:5]
    jobs = [(method, name, value(v), a, x, int(s)) for v in values.split(",")
            for s in seeds.split(",") for a, x in SETTINGS]
    with ProcessPoolExecutor(2) as pool:
        for row in pool.map(run, jobs):
            print(json.dumps(row), flush=True)
