"""Sampled gradients, Adam at VPG's rate, on the gridworld's missed settings
(2026-12-15-plateau.txt, parts 2 and 3): the "gae" estimator with the exact critic, with
and without gamma^t on the states, or (``rtg``) the reward-to-go with no baseline.

    python docs/agreement/remedies/2026-12-15-sampled-exact-critic.py EPISODES_PER_STEP [rtg]
"""

import sys
from importlib import import_module

from pg import tabular

exact_vanilla = import_module("2026-12-15-exact-vanilla")

if __name__ == "__main__":
    episodes = int(sys.argv[1])
    variants = ([("rtg", True), ("gae", True)] if sys.argv[2:] == ["rtg"]
                else [("gae", True), ("gae", False)])
    mdp, post = exact_vanilla.mdp, exact_vanilla.post
    for alpha, lam in [(0.5, 0.5), (0.5, 0.25), (0.9, 0.75), (0.9, 0.5)]:
        gaps = []
        for estimator, discounted in variants:
            def sampled(logits, t, alpha=alpha, lam=lam, estimator=estimator,
                        discounted=discounted):
                return tabular.estimate_gradient(mdp, post, alpha, lam, logits,
                                                 estimator=estimator, episodes=episodes,
                                                 seed=t, discount_states=discounted)
            gaps.append(exact_vanilla.ascend(alpha, lam, 800, sampled))
        print(f"({alpha}, {lam}) {episodes} episodes a step, 800 steps: "
              + ", ".join(f"{e}{'' if d else ' without gamma^t'} {g:.3f}"
                          for (e, d), g in zip(variants, gaps, strict=True)), flush=True)
