"""Exact ascent with the states weighted as the sampled methods weigh them: every step
of an episode counts alike (no gamma^t on the states; Spinning Up's and most PPO code's
practice, which training follows), up to H steps, against the discounted gradient
(gamma^t, ``pg.tabular.exact_gradient``). Adam at 5e-2 from the uniform policy, gridworld
(2026-12-15-scaling.txt, part 12).

    python docs/agreement/remedies/2026-12-15-undiscounted-states.py H STEPS [ALPHA LAM ...]
"""

import sys

import numpy as np
import torch

from broil.app.agreement import make_env, policy_gap
from broil.risk import broil_weights
from pg import tabular

torch.set_num_threads(1)
mdp, post = make_env("gridworld", 0)


def visits(policy, horizon):
    """(S,) expected visits in the first ``horizon`` steps, each step counted alike
    (``None``: discounted, the state occupancy)."""
    if horizon is None:
        return mdp.state_occupancy(policy)
    P = mdp.policy_transitions(policy).T.tocsr()
    d, total = mdp.initial.copy(), np.zeros(mdp.n_states)
    for _ in range(horizon):
        total += d
        d = P @ d
    return total


def gradient(logits, alpha, lam, horizon):
    policy = tabular.softmax(logits)
    c = broil_weights(mdp.returns(policy, post), post.probs, alpha, lam)
    advantage = mdp.advantage(policy, mdp.reward(post.weights.T @ c))
    return visits(policy, horizon)[:, None] * policy * advantage


def ascend(alpha, lam, horizon, steps):
    logits = torch.zeros(mdp.n_states, mdp.n_actions, dtype=torch.float64,
                         requires_grad=True)
    opt = torch.optim.Adam([logits], lr=5e-2)
    for _ in range(steps):
        logits.grad = -torch.as_tensor(gradient(logits.detach().numpy(), alpha, lam, horizon))
        opt.step()
    return policy_gap(mdp, post, tabular.softmax(logits.detach().numpy()), alpha, lam)


if __name__ == "__main__":
    horizon, steps = int(sys.argv[1]), int(sys.argv[2])
    rest = [float(x) for x in sys.argv[3:]] or [0.5, 0.5, 0.5, 0.25]
    for alpha, lam in zip(rest[::2], rest[1::2], strict=True):
        print(f"({alpha}, {lam}) {steps} Adam steps: discounted states gap "
              f"{ascend(alpha, lam, None, steps):.4f}; undiscounted over {horizon} steps "
              f"{ascend(alpha, lam, horizon, steps):.4f}", flush=True)
