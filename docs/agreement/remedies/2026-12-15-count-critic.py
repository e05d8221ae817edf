"""VPG at its defaults on the gridworld, with the critic's weights set after every epoch
to the count model's successor features of the updated policy (2026-12-15-plateau.txt,
part 4). A probe: it patches pg.policy_gradient's classes, nothing of the library.

    python docs/agreement/remedies/2026-12-15-count-critic.py
"""

import numpy as np
import torch
from scipy import sparse
from scipy.sparse.linalg import spsolve

import pg.policy_gradient as pg_module
from broil.app.agreement import make_env, policy_gap
from pg import tabular

SETTINGS = [(0.5, 0.5), (0.5, 0.25), (0.9, 0.75), (0.95, 0.75), (0.9, 0.5), (0.99, 0.0)]
made = {}


class RecordedCritic(pg_module.SuccessorCritic):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        made["critic"] = self


class RecordedCounts(pg_module.TransitionCounts):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        made["counts"] = self


def successor(counts, policy, gamma):
    """psi(s) (S, k) of ``policy`` on the counted model (TransitionCounts' solve)."""
    S, A = counts.n_states, counts.n_actions
    visits = np.asarray(counts.counts.sum(axis=1)).ravel()
    weight = np.divide(policy.ravel(), visits, out=np.zeros(S * A), where=visits > 0)
    mix = sparse.csr_matrix((weight, (np.repeat(np.arange(S), A), np.arange(S * A))),
                            shape=(S, S * A))
    transitions = (mix @ counts.counts)[:, :S]
    psi = spsolve(sparse.identity(S, format="csc") - gamma * transitions.tocsc(),
                  mix @ counts.feature_sums)
    return np.asarray(psi).reshape(S, counts.k)


def main():
    pg_module.SuccessorCritic, pg_module.TransitionCounts = RecordedCritic, RecordedCounts
    mdp, post = make_env("gridworld", 0)
    train = tabular.pg_train

    def set_critic(actor, epoch):
        psi = successor(made["counts"], tabular.policy_table(actor, mdp), mdp.gamma)
        with torch.no_grad():
            layer = made["critic"].net[0]
            layer.weight.copy_(torch.as_tensor(psi.T, dtype=torch.float32))
            layer.bias.zero_()

    def train_with_count_critic(config, **kwargs):
        return train(config, **(kwargs | {"epoch_callback": set_critic}))

    tabular.pg_train = train_with_count_critic
    for alpha, lam in SETTINGS:
        policy = tabular.train(mdp, post, alpha, lam, method="vpg", seed=0)
        print(f"gridworld vpg ({alpha}, {lam}) count-model critic: gap "
              f"{policy_gap(mdp, post, policy, alpha, lam):.3f}", flush=True)


if __name__ == "__main__":
    main()
