"""What the all-action policy gradient (``pg.tabular.CountModel(all_actions=True)``, the
default of ``pg.tabular``'s VPG and PPO) costs per setting of the agreement table,
against the sampled action's advantage with its learned critic
(``all_actions=False``, the other defaults unchanged).

One setting of each (environment, VPG / PPO) at ``pg.tabular.train``'s defaults
(``broil.app.agreement.measure_setting``, as ``broil validate --all`` runs it), the two
variants alternating ``--repeats`` times in this one process, best of the repeats:

    python benchmarks/all_actions_speed.py [--alpha 0.9] [--lam 0.5] [--repeats 2]

One torch thread, as the table runs. Noisy machine: read the ratios, not the seconds.
"""

from __future__ import annotations

import argparse
import time

from broil.app.agreement import ENVS, measure_setting
from broil.envs import mdp_and_posterior


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--alpha", type=float, default=0.9)
    parser.add_argument("--lam", type=float, default=0.5)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    print(f"one setting (alpha {args.alpha:g}, lam {args.lam:g}) per cell, best of "
          f"{args.repeats}, s")
    print("| env | method | all actions | sampled action | ratio |\n|---|---|---:|---:|---:|")
    totals = {True: 0.0, False: 0.0}
    for env in ENVS:
        mdp, post = mdp_and_posterior(env)
        for method in ("vpg", "ppo"):
            best = {True: float("inf"), False: float("inf")}
            for _ in range(args.repeats):
                for all_actions in (True, False):
                    start = time.perf_counter()
                    measure_setting(mdp, post, env, method, args.alpha, args.lam, 0,
                                    all_actions=all_actions)
                    best[all_actions] = min(best[all_actions], time.perf_counter() - start)
            for key in totals:
                totals[key] += best[key]
            print(f"| {env} | {method} | {best[True]:.1f} | {best[False]:.1f} | "
                  f"{best[False] / best[True]:.2f} |", flush=True)
    print(f"all eight cells: {totals[True]:.0f} s with all actions, {totals[False]:.0f} s "
          f"with the sampled action ({totals[False] / totals[True]:.2f}x)")


if __name__ == "__main__":
    main()
