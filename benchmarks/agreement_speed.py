"""Where a setting of the agreement table spends its time (issue 13's 60-minute table).

One setting of each (environment, sampled method) at ``pg.tabular.train``'s defaults
(``broil.app.agreement.measure_setting``, as ``broil validate --all`` runs it), with the
roll-out (``pg.trainer.collect``), the update and the rest (psi from the count
model, the exact evaluation after every epoch) timed separately; then the whole table's
time on ``--workers`` processes if every setting took as long as this one.

    python benchmarks/agreement_speed.py [--alpha 0.9] [--lam 0.5] [--workers 2]

One torch thread, as the table runs. Noisy machine: compare the parts within one run.
"""

from __future__ import annotations

import argparse

from timing import timed

import pg.trainer as pg_module
from broil.app.agreement import ENVS, SAMPLED_METHODS, measure_setting
from broil.envs import mdp_and_posterior
from pg import tabular

SETTINGS_PER_CELL = 25  # 5 alphas x 5 lams


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--alpha", type=float, default=0.9)
    parser.add_argument("--lam", type=float, default=0.5)
    parser.add_argument("--workers", type=int, default=2,
                        help="processes the projection assumes (default %(default)s)")
    args = parser.parse_args()
    collect, update = pg_module.collect, pg_module.update
    print(f"one setting (alpha {args.alpha:g}, lam {args.lam:g}) per cell, s")
    print("| env | method | epochs x steps | setting | roll-out | update | rest | "
          "roll-out, us per loop step |\n|---|---|---|---:|---:|---:|---:|---:|")
    projected = 0.0
    for env in ENVS:
        mdp, post = mdp_and_posterior(env)
        for method in SAMPLED_METHODS:
            totals: dict[str, float] = {}
            pg_module.collect = timed(collect, totals, "collect")
            pg_module.update = timed(update, totals, "update")
            row = measure_setting(mdp, post, env, method, args.alpha, args.lam)
            pg_module.collect, pg_module.update = collect, update
            d = tabular.SAMPLED_DEFAULTS[method]
            loop_steps = d["epochs"] * d["steps_per_epoch"] / d["n_envs"]
            rest = row["seconds"] - totals["collect"] - totals["update"]
            print(f"| {env} | {method} | {d['epochs']} x {d['steps_per_epoch']:,} on "
                  f"{d['n_envs']} | {row['seconds']:.1f} | {totals['collect']:.1f} | "
                  f"{totals['update']:.1f} | {rest:.1f} | "
                  f"{1e6 * totals['collect'] / loop_steps:.0f} |", flush=True)
            projected += row["seconds"] * SETTINGS_PER_CELL
    print(f"\nthe whole table (300 settings) if each took its cell's time: "
          f"{projected / 60:.0f} min of settings, {projected / 60 / args.workers:.0f} min on "
          f"{args.workers} processes (target 60)")


if __name__ == "__main__":
    main()
