"""Policy-gradient BROIL on tabular MDPs, to validate the estimators against the exact LP.

``train(mdp, posterior, alpha, lam, method=...)`` returns an (S, A) policy:

* ``method="exact"``: a softmax policy improved with exact quantities only: the occupancy
  by a linear solve, psi = W mu, and the natural policy gradient, which for a softmax
  policy is the advantage ``A(s, a)`` of the reward ``phi . (W^T c)`` (Kakade 2001; no
  sampling), against CVaR weights that move by optimistic projected gradient steps so the
  iterates settle at kinks of the objective (``exact_natural_gradient``).
* ``method="ppo" | "vpg" | "rtg"``: the very same estimator code as on gymnasium
  environments (``pg.policy_gradient.train``), on ``TabularGymEnv``: one-hot observations,
  the features of each step in ``info``, and the MDP's own discount in the algorithm, so
  the discounted feature sums of sampled episodes estimate the LP's discounted return
  without bias (episodes end in absorbing zero-feature states, or are truncated after
  ``horizon`` steps, where gamma^horizon is negligible, and bootstrapped by the critic).
"""

from __future__ import annotations

import numpy as np
import torch

from broil import RewardPosterior, TabularMDP
from broil._validation import check_alpha, check_lam
from broil.envs.tabular_gym import TabularGymEnv, tabular_posterior_spec
from broil.evaluation import evaluate_policy
from broil.risk import broil_mixture, project_to_envelope
from pg.policy_gradient import Config
from pg.policy_gradient import train as pg_train

METHODS = ("exact", "ppo", "vpg", "rtg")


def softmax(logits: np.ndarray) -> np.ndarray:
    z = logits - logits.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def exact_natural_gradient(mdp: TabularMDP, posterior: RewardPosterior, alpha: float,
                           lam: float, iterations: int = 3000, step_size: float = 3.0,
                           adversary_step: float = 0.1, history: list | None = None
                           ) -> np.ndarray:
    """Softmax policy by exact natural policy gradient on the BROIL objective.

    BROIL is ``min over q in the CVaR envelope`` of ``sum_i (lam p_i + (1 - lam) q_i) psi_i``,
    a game between the policy and an adversary q. Answering each policy with the exact
    tail weights makes the iterates oscillate where several hypotheses tie at the optimum
    (a kink); instead q takes optimistic projected gradient steps
    (``broil.risk.project_to_envelope``) while the policy takes natural-gradient steps
    ``logits += step * A(s, a) / scale`` for the reward ``phi . W^T c``. Steps are scaled
    by the size of the returns. The best iterate (by exact objective) or the average
    occupancy of the second half, whichever is better, is returned.
    """
    S, A = mdp.n_states, mdp.n_actions
    p = posterior.probs
    logits, q = np.zeros((S, A)), p.copy()
    best_policy, best_value, previous, scale = None, -np.inf, None, None
    average, count = np.zeros((S, A)), 0
    for t in range(iterations):
        policy = softmax(logits)
        ev = evaluate_policy(mdp, posterior, policy, alpha, lam)
        if ev.objective > best_value:
            best_policy, best_value = policy, ev.objective
        if history is not None:
            history.append(best_value)
        psi = ev.returns
        if scale is None:
            scale = max(float(np.abs(psi).max()), float(np.ptp(psi)), 1e-12)
        optimistic = psi if previous is None else 2.0 * psi - previous
        previous = psi
        q = project_to_envelope(q - adversary_step / scale * optimistic, p, alpha)
        c = broil_mixture(p, q, lam)
        reward = mdp.reward(posterior.weights.T @ c)  # r = phi . w_bar
        values = mdp.evaluate(policy, reward)
        advantage = reward + mdp.gamma * (mdp.transition_matrix @ values).reshape(S, A) \
            - values[:, None]
        logits += step_size / scale * advantage
        logits -= logits.max(axis=1, keepdims=True)  # keep exp() in range
        if t >= iterations // 2:
            average += ev.occupancy
            count += 1
    mixed = mdp.policy_from_occupancy(average / max(count, 1))
    if evaluate_policy(mdp, posterior, mixed, alpha, lam).objective > best_value:
        best_policy = mixed
    return best_policy


#: (policy step, adversary step) pairs tried in turn by ``method="exact"``: the small pair
#: is safe on random MDPs (the large one stalled at gaps of 7e-2 to 9e-2 there), the large
#: one converges 10-100x further on gridworlds and the lava corridor (3e-3 -> 3e-4)
EXACT_STEPS = ((3.0, 0.1), (30.0, 0.3))


def _best_of_step_sizes(mdp, posterior, alpha, lam, history, options):
    """Run ``exact_natural_gradient`` with each of ``EXACT_STEPS``; keep the best policy
    by its exact objective (``history`` holds both runs' iterations, one after another)."""
    best, best_value = None, -np.inf
    for step_size, adversary_step in EXACT_STEPS:
        policy = exact_natural_gradient(mdp, posterior, alpha, lam, step_size=step_size,
                                        adversary_step=adversary_step, history=history,
                                        **options)
        value = evaluate_policy(mdp, posterior, policy, alpha, lam).objective
        if value > best_value:
            best, best_value = policy, value
    if history is not None:  # report the best so far across both runs
        history[:] = np.maximum.accumulate(history).tolist()
    return best


def train(mdp: TabularMDP, posterior: RewardPosterior, alpha: float = 0.95,
          lam: float = 0.5, method: str = "exact", seed: int = 0, epochs: int = 50,
          steps_per_epoch: int = 4000, horizon: int | None = None, history=None,
          **options) -> np.ndarray:
    """A BROIL policy (S, A) for a tabular MDP; see the module docstring for the methods.

    ``options`` go to ``exact_natural_gradient`` (iterations; step_size and
    adversary_step, else each pair of ``EXACT_STEPS`` is run and the best kept) or to
    ``pg.policy_gradient.Config`` (pi_lr, n_envs, ...). ``history``, a list, receives the
    exact objective after every iteration (exact) or epoch (sampled methods).
    """
    alpha, lam = check_alpha(alpha), check_lam(lam)
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    mdp.check_posterior(posterior)
    if method == "exact":
        if "step_size" in options or "adversary_step" in options:
            return exact_natural_gradient(mdp, posterior, alpha, lam, history=history,
                                          **options)
        return _best_of_step_sizes(mdp, posterior, alpha, lam, history, options)

    if method in ("vpg", "rtg"):
        # one policy step per epoch: Spinning Up's 3e-4 barely moves a one-hot softmax in
        # tens of epochs (lava: gap 0.96 after 20 epochs at 3e-4, below 1e-6 after 40 at 1e-2)
        options.setdefault("pi_lr", 1e-2)
    horizon = horizon or int(np.ceil(np.log(1e-4) / np.log(max(mdp.gamma, 1e-12))))
    config = Config(env="tabular", posterior="tabular", algo=method, alpha=alpha, lam=lam,
                    epochs=epochs, steps_per_epoch=steps_per_epoch, gamma=mdp.gamma,
                    seed=seed, **options)
    spec = tabular_posterior_spec(posterior)
    callback = None
    if history is not None:
        def callback(actor, epoch):
            history.append(evaluate_policy(mdp, posterior, policy_table(actor, mdp), alpha,
                                           lam).objective)
    result = pg_train(config, spec=spec, env_fn=lambda: TabularGymEnv(mdp, horizon),
                      progress=False, epoch_callback=callback)
    return policy_table(result.actor, mdp)


def policy_table(actor, mdp: TabularMDP) -> np.ndarray:
    """The (S, A) action probabilities of a trained actor on one-hot observations."""
    with torch.no_grad():
        dist = actor.distribution(torch.eye(mdp.n_states, dtype=torch.float32))
        return dist.probs.double().numpy()
