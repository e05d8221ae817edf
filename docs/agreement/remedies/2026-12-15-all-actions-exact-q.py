"""The all-action policy gradient with the exact Q, on the gridworld's plateau settings:
Adam at VPG's rate, 800 steps, each step's gradient ``d_hat(s) pi(a|s) A_c(s, a)`` with
``d_hat`` the discounted state visits of EPISODES sampled episodes from the start state,
``c`` from their feature sums (the same c as ``estimate_gradient``), and ``A_c`` the exact
advantage of the reward ``phi . W^T c``. The action draws' noise is gone, the states'
and c's remain (2026-12-15-all-actions.txt, part 1).

    python docs/agreement/remedies/2026-12-15-all-actions-exact-q.py EPISODES SEEDS ALPHA LAM
"""

import sys
from concurrent.futures import ProcessPoolExecutor
from importlib import import_module
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))


def run(job):
    from broil.risk import broil_weights
    from pg import tabular

    episodes, run_seed, alpha, lam = job
    exact_vanilla = import_module("2026-12-15-exact-vanilla")
    mdp, post = exact_vanilla.mdp, exact_vanilla.post

    def sampled(logits, t):
        rng = np.random.default_rng(100_000 * run_seed + t)
        policy = tabular.softmax(logits)
        ep = tabular.sample_episodes(mdp, policy, episodes, rng)
        s, a = ep["states"], ep["actions"]
        discount = mdp.gamma ** np.arange(len(s))[:, None] * ep["alive"]
        mu = np.einsum("tn,tnk->k", discount, mdp.features[s, a]) / episodes
        c = broil_weights(post.returns(mu), post.probs, alpha, lam)
        advantage = mdp.advantage(policy, mdp.reward(post.weights.T @ c))
        visits = np.bincount(s.ravel(), discount.ravel(), minlength=mdp.n_states) / episodes
        return visits[:, None] * policy * advantage
    return run_seed, exact_vanilla.ascend(alpha, lam, 800, sampled)


if __name__ == "__main__":
    episodes, seeds = int(sys.argv[1]), [int(s) for s in sys.argv[2].split(",")]
    alpha, lam = float(sys.argv[3]), float(sys.argv[4])
    with ProcessPoolExecutor(2) as pool:
        for run_seed, gap in pool.map(run, [(episodes, s, alpha, lam) for s in seeds]):
            print(f"({alpha}, {lam}) {episodes} episodes a step, exact Q, run seed "
                  f"{run_seed}: gap {gap:.4f}", flush=True)
