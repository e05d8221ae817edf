"""The exact gradient with Adam at VPG's rate on the gridworld's missed settings
(2026-12-15-plateau.txt, part 1).

    python docs/agreement/remedies/2026-12-15-exact-vanilla.py
"""

import torch

from broil.app.agreement import make_env, policy_gap
from pg import tabular

torch.set_num_threads(1)
mdp, post = make_env("gridworld", 0)
SETTINGS = [(0.5, 0.5), (0.5, 0.25), (0.9, 0.75), (0.95, 0.75), (0.9, 0.5), (0.99, 0.0)]


def ascend(alpha, lam, steps, gradient):
    logits = torch.zeros(mdp.n_states, mdp.n_actions, requires_grad=True)
    opt = torch.optim.Adam([logits], lr=5e-2)
    for t in range(steps):
        logits.grad = torch.as_tensor(-gradient(logits.detach().double().numpy(), t),
                                      dtype=torch.float32)
        opt.step()
    policy = tabular.softmax(logits.detach().double().numpy())
    return policy_gap(mdp, post, policy, alpha, lam)


if __name__ == "__main__":
    for alpha, lam in SETTINGS:
        def exact(logits, _, alpha=alpha, lam=lam):
            return tabular.exact_gradient(mdp, post, alpha, lam, logits)
        gaps = [ascend(alpha, lam, steps, exact) for steps in (800, 3200)]
        print(f"({alpha}, {lam}) exact gradient, Adam 5e-2: gap after 800 {gaps[0]:.3f}, "
              f"after 3200 {gaps[1]:.3f}", flush=True)
