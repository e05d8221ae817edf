"""Shared test fixtures that are plain functions (imported as ``from helpers import ...``)."""

import numpy as np

from broil import RewardPosterior, TabularMDP


def random_instance(S, A, k, m, seed, gamma=0.9):
    """A random MDP with dense transitions and normal features, and a random posterior."""
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(S) * 0.7, size=(S, A))
    mdp = TabularMDP(P, rng.dirichlet(np.ones(S)), gamma, rng.normal(size=(S, A, k)))
    post = RewardPosterior(rng.normal(size=(m, k)), rng.dirichlet(np.ones(m)))
    return mdp, post
