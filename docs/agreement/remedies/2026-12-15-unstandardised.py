"""VPG at its defaults but with the advantages not standardised (2026-12-15-plateau.txt,
part 5): every (alpha, lam) of the given environments, seed 0. A probe: it patches
pg.policy_gradient.broil_advantage, nothing of the library.

    python docs/agreement/remedies/2026-12-15-unstandardised.py OUT_DIR ENV [ENV ...]
"""

import json
import sys
from pathlib import Path

import pg.policy_gradient as pg_module
from broil.app.agreement import measure

if __name__ == "__main__":
    out, envs = Path(sys.argv[1]), sys.argv[2:]
    standardised = pg_module.broil_advantage
    pg_module.broil_advantage = lambda *a, **kw: standardised(*a, **(kw | {"normalize": False}))
    out.mkdir(parents=True, exist_ok=True)
    for env in envs:
        rows = measure(env, "vpg", progress=lambda r: print(
            f"{r['env']} ({r['alpha']:g}, {r['lam']:g}) gap {r['gap']:.3f} "
            f"({r['seconds']:.0f} s)", flush=True))
        for r in rows:
            r["gap_history"] = [float(f"{g:.4g}") for g in r["gap_history"]]
        (out / f"{env}-vpg-s0.json").write_text(json.dumps(rows, indent=1))
