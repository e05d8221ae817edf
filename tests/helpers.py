"""Shared test fixtures that are plain functions (imported as ``from helpers import ...``)."""

import numpy as np

from broil.envs import random_mdp


def random_instance(S, A, k, m, seed, gamma=0.9, concentration=0.7, state_features=False):
    """A random MDP with dense transitions and normal features, and a random posterior
    (``broil.envs.random_mdp``; the LP and column-generation tests use concentration 0.7)."""
    return random_mdp(S, A, k, m, seed, gamma, concentration, state_features)


def random_policy(mdp, seed=0):
    """A random stochastic (S, A) policy."""
    return np.random.default_rng(seed).dirichlet(np.ones(mdp.n_actions), size=mdp.n_states)
