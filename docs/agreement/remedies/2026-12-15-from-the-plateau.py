"""From the plateau: where sampled training stops on the gridworld's (0.5, 0.5), the
exact gradient with Adam (VPG's rate) from that policy's logits, and how much of the
LP's route the plateau policy visits (2026-12-15-scaling.txt, part 7).

    python docs/agreement/remedies/2026-12-15-from-the-plateau.py [METHOD] [SEED]
"""

import sys

import numpy as np
import torch

from broil.app.agreement import make_env, policy_gap
from broil.risk import broil_weights
from lp import solve_broil
from pg import tabular

torch.set_num_threads(1)
ALPHA, LAM = 0.5, 0.5
mdp, post = make_env("gridworld", 0)


def ascend(logits0, steps):
    """Adam at 5e-2 on the exact gradient from ``logits0``; the gap after ``steps``."""
    logits = torch.tensor(logits0, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([logits], lr=5e-2)
    for _ in range(steps):
        logits.grad = -torch.as_tensor(tabular.exact_gradient(
            mdp, post, ALPHA, LAM, logits.detach().numpy()))
        opt.step()
    return policy_gap(mdp, post, tabular.softmax(logits.detach().numpy()), ALPHA, LAM)


if __name__ == "__main__":
    method = sys.argv[1] if len(sys.argv) > 1 else "ppo"
    seed = int(sys.argv[2]) if len(sys.argv) > 2 else 0
    plateau = tabular.train(mdp, post, ALPHA, LAM, method=method, seed=seed)
    optimum = solve_broil(mdp, post, ALPHA, LAM).policy
    print(f"{method} seed {seed}: gap {policy_gap(mdp, post, plateau, ALPHA, LAM):.4f}")
    logits = np.log(np.maximum(plateau, 1e-300))
    uniform = np.zeros_like(logits)
    for name, at in (("plateau", logits), ("uniform", uniform)):
        g = tabular.exact_gradient(mdp, post, ALPHA, LAM, at)
        print(f"  |exact gradient| at the {name} policy: {np.linalg.norm(g):.3e}")
    # the LP's route: states its policy visits; how often the plateau policy goes there
    d_opt = mdp.state_occupancy(optimum)
    d_plateau = mdp.state_occupancy(plateau)
    route = d_opt > 1e-3 * d_opt.sum()
    differ = route & (np.argmax(optimum, 1) != np.argmax(plateau, 1))
    print(f"  LP route: {route.sum()} states; the plateau policy acts otherwise in "
          f"{differ.sum()}; its discounted visits to them {d_plateau[differ].sum():.3f} "
          f"(the LP's {d_opt[differ].sum():.3f}); smallest probability there of the LP's "
          f"action {plateau[differ, np.argmax(optimum, 1)[differ]].min():.2e}")
    # the gradient as a sum over hypotheses: sum_i c_i g_i, g_i the gradient of psi_i
    policy = tabular.softmax(logits)
    psi = mdp.returns(policy, post)
    visits = mdp.state_occupancy(policy)[:, None] * policy

    def gradient_for(c):
        return visits * mdp.advantage(policy, mdp.reward(post.weights.T @ c))

    c = broil_weights(psi, post.probs, ALPHA, LAM)
    g = gradient_for(c)
    order = np.argsort(psi)
    boundary = order[np.searchsorted(np.cumsum(post.probs[order]), ALPHA) - 3:][:7]
    print("  hypotheses around the tail's boundary (return, c_i, |g_i|, cos(g_i, g)):")
    for i in boundary:
        g_i = gradient_for(np.eye(len(psi))[i])
        print(f"    {psi[i]:7.3f}  {c[i]:.3f}  {np.linalg.norm(g_i):6.3f}  "
              f"{np.sum(g_i * g) / np.linalg.norm(g_i) / np.linalg.norm(g):6.3f}")
    rng = np.random.default_rng(0)
    for sigma in (0.01, 0.03, 0.1):  # c from psi known to sigma, as a batch knows it
        draws = [gradient_for(broil_weights(psi + sigma * rng.normal(size=psi.shape),
                                            post.probs, ALPHA, LAM)) for _ in range(400)]
        mean = np.mean(draws, axis=0)
        spread = np.sqrt(np.mean([np.sum((d - mean) ** 2) for d in draws]))
        print(f"  c from psi + N(0, {sigma}^2): cos(E g_hat, g) "
              f"{np.sum(mean * g) / np.linalg.norm(mean) / np.linalg.norm(g):.3f}, "
              f"|E g_hat| / |g| {np.linalg.norm(mean) / np.linalg.norm(g):.3f}, "
              f"spread / |g| {spread / np.linalg.norm(g):.1f}")
    for n, sample_seed in ((2000, 0), (2000, 1), (20000, 0)):
        g_hat = tabular.estimate_gradient(mdp, post, ALPHA, LAM, logits, "gae",
                                          episodes=n, seed=sample_seed)
        print(f"  estimate_gradient gae, {n} episodes, seed {sample_seed}: cos "
              f"{np.sum(g_hat * g) / np.linalg.norm(g_hat) / np.linalg.norm(g):.3f}")
    for steps in (800, 3200):
        print(f"  exact gradient, Adam 5e-2, {steps} steps from the plateau policy: gap "
              f"{ascend(logits, steps):.4f}", flush=True)
