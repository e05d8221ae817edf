"""The exponential-cone program of ERM-BROIL against the CVaR LP of Eq. 7, side by side.

For each n x n gridworld (4 actions, k = 8 one-hot cell types, absorbing goal, slip 0.1)
with m posterior samples, it builds and solves both programs at lam = 0.5 (CVaR at alpha
0.95, ERM at beta), one after the other in this process, and prints their times and the
ratio (build + solve of ERM over that of the LP), then ERM by column generation (certified
gap 1e-6). The issue's target: at most 3x at the 60 x 60 gridworld with 200 samples.

    python benchmarks/erm_speed.py                        # 20, 40, 60; m = 200
    python benchmarks/erm_speed.py --sizes 60 --beta 0.1
"""

from __future__ import annotations

import argparse
import platform

from broil.envs import random_gridworld
from lp import BroilColumnGeneration, BroilERM, BroilLP, SolverError


def run_one(n: int, m: int, beta: float, seed: int = 0) -> dict:
    env = random_gridworld(n, n_features=8, m=m, slip=0.1, seed=seed)
    lp = BroilLP(env.mdp, env.posterior, alpha=0.95)
    cvar = lp.solve(0.5)
    lp_s = lp.build_time + cvar.solve_time
    erm = BroilERM(env.mdp, env.posterior, beta=beta)
    try:
        entropic = erm.solve(0.5)
        erm_s = erm.build_time + entropic.solve_time
    except SolverError:  # Clarabel stalls on some instances (InsufficientProgress)
        erm_s = float("nan")
    colgen = BroilColumnGeneration(env.mdp, env.posterior, 0.95, risk="erm", beta=beta)
    by_columns = colgen.solve(0.5)
    return {"n": n, "states": env.mdp.n_states, "m": m, "beta": beta, "lp_s": lp_s,
            "erm_s": erm_s, "ratio": erm_s / lp_s, "colgen_s": by_columns.solve_time,
            "colgen_gap": by_columns.certified_gap, "lp_resolve_s": lp.solve(0.25).solve_time}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="20,40,60", help="gridworld sides n")
    parser.add_argument("--m", type=int, default=200, help="posterior samples")
    parser.add_argument("--beta", type=float, default=1.0, help="the entropic risk's beta")
    args = parser.parse_args(argv)
    print(f"{platform.processor() or platform.machine()}, {args.m} samples, beta {args.beta}")
    print("| n | states | CVaR LP (s) | ERM cone (s) | ratio | ERM colgen (s) | its gap |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for n in (int(s) for s in args.sizes.split(",")):
        r = run_one(n, args.m, args.beta)
        print(f"| {r['n']} | {r['states']:,} | {r['lp_s']:.2f} | {r['erm_s']:.2f} | "
              f"{r['ratio']:.2f} | {r['colgen_s']:.2f} | {r['colgen_gap']:.1e} |", flush=True)


if __name__ == "__main__":
    main()
