"""The plateau probe's sampled loop (2026-12-15-plateau.txt, part 2: Adam at VPG's rate
on ``estimate_gradient`` "gae", the exact critic, c from each step's episodes, full
episodes from the start state) at the gridworld's (0.5, 0.5), over run seeds: does it
avoid the plateau at every seed or only at the one of part 2? (2026-12-15-scaling.txt,
part 15).

    python docs/agreement/remedies/2026-12-15-sampled-loop-seeds.py EPISODES_PER_STEP SEEDS
"""

import sys
from concurrent.futures import ProcessPoolExecutor
from importlib import import_module
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))


def run(job):
    from pg import tabular

    episodes, run_seed = job
    exact_vanilla = import_module("2026-12-15-exact-vanilla")
    mdp, post = exact_vanilla.mdp, exact_vanilla.post

    def sampled(logits, t):
        return tabular.estimate_gradient(mdp, post, 0.5, 0.5, logits, estimator="gae",
                                         episodes=episodes, seed=100_000 * run_seed + t)
    return run_seed, exact_vanilla.ascend(0.5, 0.5, 800, sampled)


if __name__ == "__main__":
    episodes = int(sys.argv[1])
    seeds = [int(s) for s in sys.argv[2].split(",")]
    with ProcessPoolExecutor(2) as pool:
        for run_seed, gap in pool.map(run, [(episodes, s) for s in seeds]):
            print(f"(0.5, 0.5) {episodes} episodes a step, 800 steps, run seed {run_seed}: "
                  f"gap {gap:.3f}", flush=True)
