"""pg.tabular against the exact LP, and the gymnasium view of a TabularMDP."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from broil import RewardPosterior, TabularMDP, evaluate_policy
from broil.envs import lava_corridor
from broil.envs.tabular_gym import TabularGymEnv
from lp import solve_broil
from pg import tabular


def relative_gap(mdp, post, policy, alpha, lam):
    """(LP optimum - objective of policy) / (LP optimum - objective of the uniform policy)."""
    best = solve_broil(mdp, post, alpha, lam).objective
    uniform = evaluate_policy(mdp, post, np.full((mdp.n_states, mdp.n_actions),
                                                 1 / mdp.n_actions), alpha, lam).objective
    value = evaluate_policy(mdp, post, policy, alpha, lam).objective
    return (best - value) / max(best - uniform, 1e-12)


# derandomized: the same handful of examples on every machine, so CI is reproducible
@settings(max_examples=4, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.sampled_from([0.0, 0.5, 0.9, 0.95]),
       st.sampled_from([0.0, 0.25, 0.5, 1.0]))
def test_exact_method_matches_the_lp_on_random_mdps(seed, alpha, lam):
    rng = np.random.default_rng(seed)
    S, A, k, m = 5, 3, 3, 6
    mdp = TabularMDP(rng.dirichlet(np.ones(S) * 0.5, size=(S, A)), rng.dirichlet(np.ones(S)),
                     0.9, rng.normal(size=(S, A, k)))
    post = RewardPosterior(rng.normal(size=(m, k)), rng.dirichlet(np.ones(m)))
    policy = tabular.train(mdp, post, alpha, lam, method="exact")
    assert relative_gap(mdp, post, policy, alpha, lam) < 1e-3


@pytest.mark.parametrize("alpha, lam", [(0.9, 0.0), (0.9, 1.0)])
def test_ppo_on_the_lava_corridor(alpha, lam):
    env = lava_corridor()
    policy = tabular.train(env.mdp, env.posterior, alpha, lam, method="ppo", epochs=12,
                           seed=0)
    assert relative_gap(env.mdp, env.posterior, policy, alpha, lam) < 0.05


def test_gym_view_monte_carlo_return_matches_exact_return():
    """Discounted feature sums of sampled episodes estimate mu of the policy, unbiased."""
    rng = np.random.default_rng(0)
    S, A, k = 4, 2, 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    P[3] = 0.0
    P[3, :, 3] = 1.0  # state 3 absorbing with zero features: episodes terminate there
    phi = rng.normal(size=(S, A, k))
    phi[3] = 0.0
    mdp = TabularMDP(P, [0.5, 0.5, 0.0, 0.0], 0.8, phi)
    policy = rng.dirichlet(np.ones(A), size=S)
    env = TabularGymEnv(mdp, horizon=200)
    sums = []
    for episode in range(4000):
        obs, info = env.reset(seed=episode)
        total, discount, done = np.zeros(k), 1.0, False
        while not done:
            action = rng.choice(A, p=policy[info["state"]])
            obs, _, terminated, truncated, info = env.step(action)
            total += discount * info["phi"]
            discount *= mdp.gamma
            done = terminated or truncated
        sums.append(total)
    sums = np.array(sums)
    exact = mdp.feature_expectations(policy)
    stderr = sums.std(axis=0) / np.sqrt(len(sums))
    assert np.all(np.abs(sums.mean(axis=0) - exact) < 4 * stderr)


def test_bad_method():
    env = lava_corridor()
    with pytest.raises(ValueError, match="method must be one of"):
        tabular.train(env.mdp, env.posterior, 0.9, 0.5, method="sgd")
