"""Sampled gradients with the exact critic, Adam at VPG's rate, on the gridworld's missed
settings (2026-12-15-plateau.txt, part 2).

    python docs/agreement/remedies/2026-12-15-sampled-exact-critic.py EPISODES_PER_STEP
"""

import sys
from importlib import import_module

from pg import tabular

exact_vanilla = import_module("2026-12-15-exact-vanilla")

if __name__ == "__main__":
    episodes = int(sys.argv[1])
    mdp, post = exact_vanilla.mdp, exact_vanilla.post
    for alpha, lam in [(0.5, 0.5), (0.5, 0.25), (0.9, 0.75), (0.9, 0.5)]:
        gaps = {}
        for discounted in (True, False):
            def sampled(logits, t, alpha=alpha, lam=lam, discounted=discounted):
                return tabular.estimate_gradient(mdp, post, alpha, lam, logits,
                                                 estimator="gae", episodes=episodes, seed=t,
                                                 discount_states=discounted)
            gaps[discounted] = exact_vanilla.ascend(alpha, lam, 800, sampled)
        print(f"({alpha}, {lam}) {episodes} episodes a step, 800 steps: with gamma^t "
              f"{gaps[True]:.3f}, without {gaps[False]:.3f}", flush=True)
