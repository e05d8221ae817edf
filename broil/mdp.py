"""Tabular MDPs with linear reward features: exact policy evaluation and policy iteration.

Transitions are stored once, as a sparse matrix ``T`` of shape ``(S*A, S)`` whose row
``s*A + a`` is ``P[s, a, :]``. For a stochastic policy pi let ``Pi`` be the ``(S, S*A)``
matrix with ``Pi[s, s*A + a] = pi(a|s)``; then the state transition matrix of pi is
``P_pi = Pi @ T`` and the discounted state occupancy solves ``(I - gamma P_pi)^T d = p0``.
Every solve is a sparse direct solve, so MDPs of 10^5 states and more are fine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from broil._validation import as_finite_array, check_gamma, check_probabilities
from broil.posterior import RewardPosterior

ROW_SUM_TOL = 1e-6
#: systems larger than this are solved by BiCGSTAB (warm-started) instead of sparse LU
DIRECT_SOLVE_MAX = 5_000


def solve_discounted(A: sp.csc_matrix, b: np.ndarray, x0=None) -> np.ndarray:
    """Solve ``A x = b`` for ``A = I - gamma P`` (or its transpose), P stochastic.

    Small systems use sparse LU. Large ones use BiCGSTAB: A is diagonally dominant with
    condition number at most (1 + gamma) / (1 - gamma), so a Krylov method converges in
    a few dozen sparse products, far cheaper than LU fill-in on 10^5-10^6 states. The
    residual is checked; BiCGSTAB can break down on the permutation-like systems of
    deterministic policies (and does at once on approximating chains, ``broil.chain``),
    and then GMRES (which cannot) takes over, LU last (its fill-in on a 4-D grid of
    3 x 10^4 states took 20 s where GMRES takes 0.3 s).
    """
    if A.shape[0] <= DIRECT_SOLVE_MAX:
        return np.atleast_1d(spla.spsolve(A, b))
    bound = 1e-10 * max(1.0, np.linalg.norm(b))
    x, info = spla.bicgstab(A, b, x0=x0, rtol=1e-13, atol=0.0, maxiter=1_000)
    if info == 0 and np.linalg.norm(A @ x - b) <= bound:
        return x
    start = x if np.all(np.isfinite(x)) else x0
    x, info = spla.gmres(A, b, x0=start, rtol=1e-13, atol=0.0, restart=50, maxiter=200)
    if info == 0 and np.linalg.norm(A @ x - b) <= bound:
        return x
    return np.atleast_1d(spla.spsolve(A, b))


@dataclass(frozen=True)
class PolicyIterationResult:
    """Optimal deterministic policy for one reward: ``actions`` (S,), ``policy`` (S, A)
    one-hot, ``values`` V* (S,), ``q_values`` (S, A), ``value`` = p0 . V*."""

    actions: np.ndarray  # (S,) int: the chosen action per state
    policy: np.ndarray  # (S, A) one-hot
    values: np.ndarray  # (S,) V*(s)
    q_values: np.ndarray  # (S, A)
    value: float  # p0 . V*: the optimal (unnormalised) discounted return
    iterations: int


@dataclass(frozen=True)
class BellmanBracket:
    """A near-optimal deterministic policy for one reward, with bounds on the optimum.

    ``lower <= p0 . V* <= upper`` from the Bellman residual of ``values`` (S,), with
    ``actions`` (S,) greedy for them (see ``TabularMDP.modified_policy_iteration``).
    """

    actions: np.ndarray  # (S,) int: greedy with respect to ``values``
    values: np.ndarray  # (S,) the last value estimate V
    lower: float  # p0 . V + min_s (TV - V)(s) / (1 - gamma)
    upper: float  # p0 . V + max_s (TV - V)(s) / (1 - gamma)
    iterations: int  # greedy steps taken


class TabularMDP:
    """A finite discounted MDP whose rewards are linear in features.

    Parameters
    ----------
    transitions : array (S, A, S) or scipy.sparse matrix (S*A, S)
        ``P[s, a, s2]``; every row sums to 1 (model termination with absorbing states).
    initial : array (S,)
        Initial state distribution ``p0``.
    gamma : float in [0, 1)
    features : array (S, A, k) or (S, k)
        ``phi(s, a)``; state-only features are broadcast over actions.
    n_actions : int, optional
        Needed only when ``transitions`` is sparse and ``features`` is state-only.

    Raises
    ------
    ValueError
        Naming the argument: shapes that do not fit (S, A, S) / (S*A, S), (S,) and
        (S, A, k) / (S, k); negative, non-finite or not row-stochastic transitions;
        ``initial`` not a probability vector; ``gamma`` outside [0, 1); no feature.
    """

    def __init__(self, transitions, initial, gamma, features, n_actions=None):
        self.gamma = check_gamma(gamma)
        feats = as_finite_array(features, "features", ndim=(2, 3))
        if sp.issparse(transitions):
            T = sp.csr_matrix(transitions, dtype=float)
            n_states = T.shape[1]
            if n_actions is None:
                if feats.ndim != 3:
                    raise ValueError(
                        "n_actions is required when transitions is sparse and features is (S, k)"
                    )
                n_actions = feats.shape[1]
            if T.shape[0] != n_states * n_actions:
                raise ValueError(
                    f"transitions must have shape (S*A, S) = ({n_states * n_actions}, {n_states}), "
                    f"got {T.shape}"
                )
            if not np.all(np.isfinite(T.data)):
                raise ValueError("transitions must contain only finite numbers (found NaN or inf)")
        else:
            P = as_finite_array(transitions, "transitions", ndim=3)
            n_states, n_actions, n_next = P.shape
            if n_next != n_states:
                raise ValueError(f"transitions must have shape (S, A, S), got {P.shape}")
            T = sp.csr_matrix(P.reshape(n_states * n_actions, n_states))
        if n_states == 0 or n_actions == 0:
            raise ValueError("transitions must have at least one state and one action")
        if T.nnz and T.data.min() < 0:
            raise ValueError("transitions must be non-negative")
        row_sums = np.asarray(T.sum(axis=1)).ravel()
        bad = np.flatnonzero(np.abs(row_sums - 1.0) > ROW_SUM_TOL)
        if bad.size:
            s, a = divmod(int(bad[0]), n_actions)
            raise ValueError(
                f"transitions rows must sum to 1: P[{s}, {a}, :] sums to {row_sums[bad[0]]:.6g}"
                f" ({bad.size} bad rows)"
            )
        T.eliminate_zeros()
        self.transition_matrix = T
        self.n_states = n_states
        self.n_actions = n_actions
        self.initial = check_probabilities(initial, "initial", size=n_states)

        if feats.shape[0] != n_states:
            raise ValueError(f"features must have S={n_states} rows, got shape {feats.shape}")
        if feats.ndim == 3:
            if feats.shape[1] != n_actions:
                raise ValueError(
                    f"features must have shape (S, A, k) = ({n_states}, {n_actions}, k), "
                    f"got {feats.shape}"
                )
            self.state_features = None
        else:
            self.state_features = feats
            feats = np.broadcast_to(feats[:, None, :], (n_states, n_actions, feats.shape[1]))
        if feats.shape[-1] == 0:
            raise ValueError("features must have at least one feature (k >= 1)")
        self.features = feats

    # ----------------------------------------------------------------- basic views
    @property
    def k(self) -> int:
        """The number of features (``features`` has shape (S, A, k))."""
        return self.features.shape[-1]

    @property
    def transitions(self) -> np.ndarray:
        """Dense ``P`` of shape (S, A, S); only for small MDPs."""
        return self.transition_matrix.toarray().reshape(self.n_states, self.n_actions, -1)

    def feature_matrix(self) -> np.ndarray:
        """``Phi`` of shape (S*A, k), row ``s*A + a`` is phi(s, a)."""
        return self.features.reshape(self.n_states * self.n_actions, self.k)

    def reward(self, weights) -> np.ndarray:
        """``r(s, a) = phi(s, a) . w`` for one weight vector w (k,); returns shape (S, A).
        ``ValueError`` unless ``weights`` is a finite (k,) array."""
        w = as_finite_array(weights, "weights", ndim=1)
        if w.shape != (self.k,):
            raise ValueError(f"weights must have shape ({self.k},), got {w.shape}")
        if self.state_features is not None:
            return np.repeat((self.state_features @ w)[:, None], self.n_actions, axis=1)
        return self.features @ w

    def flow_matrix(self) -> sp.csr_matrix:
        """``M`` of shape (S, S*A) with ``M u = p0`` the Bellman flow constraint (Eq. 3).

        ``M = E - gamma T^T`` where ``E[s, s*A + a] = 1`` sums the actions of each state.
        """
        S, A = self.n_states, self.n_actions
        E = sp.kron(sp.identity(S, format="csr"), np.ones((1, A)), format="csr")
        return (E - self.gamma * self.transition_matrix.T).tocsr()

    # ----------------------------------------------------------------- policies
    def check_policy(self, policy, name: str = "policy") -> np.ndarray:
        """Return ``policy`` as an (S, A) stochastic matrix (an (S,) int array is one-hot).

        ``ValueError`` (naming ``name``) when it has another shape, an action out of range,
        a negative or non-finite entry, or a row that does not sum to 1."""
        S, A = self.n_states, self.n_actions
        arr = np.asarray(policy)
        if arr.ndim == 1 and arr.shape == (S,) and np.issubdtype(arr.dtype, np.integer):
            if arr.min() < 0 or arr.max() >= A:
                raise ValueError(f"{name} actions must be in [0, {A}), got range "
                                 f"[{arr.min()}, {arr.max()}]")
            out = np.zeros((S, A))
            out[np.arange(S), arr] = 1.0
            return out
        arr = as_finite_array(arr, name, ndim=2)
        if arr.shape != (S, A):
            raise ValueError(f"{name} must have shape (S, A) = ({S}, {A}), got {arr.shape}")
        if arr.min() < 0:
            raise ValueError(f"{name} must be non-negative")
        sums = arr.sum(axis=1)
        if np.max(np.abs(sums - 1.0)) > ROW_SUM_TOL:
            s = int(np.argmax(np.abs(sums - 1.0)))
            raise ValueError(f"{name} rows must sum to 1: row {s} sums to {sums[s]:.6g}")
        return arr / sums[:, None]

    def policy_from_occupancy(self, occupancy, tol: float = 1e-12) -> np.ndarray:
        """``pi(a|s) = u(s, a) / sum_a u(s, a)`` (Eq. 5), uniform where a state has no occupancy.

        ``occupancy`` (S, A) or (S*A,); returns (S, A). ``ValueError`` when it has another
        shape or is not finite."""
        u = as_finite_array(occupancy, "occupancy")
        if u.shape not in ((self.n_states, self.n_actions), (self.n_states * self.n_actions,)):
            raise ValueError(
                f"occupancy must have shape (S, A) = ({self.n_states}, {self.n_actions}), "
                f"got {u.shape}"
            )
        u = u.reshape(self.n_states, self.n_actions)
        u = np.clip(u, 0.0, None)
        d = u.sum(axis=1, keepdims=True)
        visited = d[:, 0] > tol * max(1.0, float(d.max()))
        policy = np.full_like(u, 1.0 / self.n_actions)
        policy[visited] = u[visited] / d[visited]
        return policy

    def policy_transitions(self, policy) -> sp.csr_matrix:
        """State transition matrix ``P_pi`` (S, S) of a policy (S, A) or (S,) actions;
        ``ValueError`` as ``check_policy``."""
        pi = self.check_policy(policy)
        S, A = self.n_states, self.n_actions
        Pi = sp.csr_matrix(
            (pi.ravel(), np.arange(S * A), np.arange(0, S * A + 1, A)), shape=(S, S * A)
        )
        return (Pi @ self.transition_matrix).tocsr()

    def _system(self, P_pi) -> sp.csc_matrix:
        return (sp.identity(self.n_states, format="csc") - self.gamma * P_pi).tocsc()

    def state_occupancy(self, policy) -> np.ndarray:
        """``d(s) = E[sum_t gamma^t 1{s_t = s}]``, shape (S,), sums to 1/(1-gamma), for a
        policy (S, A) or (S,) actions; ``ValueError`` as ``check_policy``."""
        P_pi = self.policy_transitions(policy)
        return solve_discounted(self._system(P_pi).T.tocsc(), self.initial)

    def occupancy(self, policy) -> np.ndarray:
        """``u(s, a) = d(s) pi(a|s)``, shape (S, A), sums to 1/(1-gamma), for a policy
        (S, A) or (S,) actions; ``ValueError`` as ``check_policy``."""
        pi = self.check_policy(policy)
        return self.state_occupancy(pi)[:, None] * pi

    def feature_expectations(self, policy=None, occupancy=None) -> np.ndarray:
        """``mu = sum_{s,a} u(s, a) phi(s, a)``, shape (k,); give a policy (S, A) or an
        occupancy (S, A). ``ValueError`` unless exactly one is given (and the policy is
        valid, ``check_policy``)."""
        if (policy is None) == (occupancy is None):
            raise ValueError("give exactly one of policy and occupancy")
        u = self.occupancy(policy) if occupancy is None else np.asarray(occupancy, float)
        if self.state_features is not None:
            return u.sum(axis=1) @ self.state_features
        return np.einsum("sa,sak->k", u, self.features)

    def check_posterior(self, posterior, name: str = "posterior") -> RewardPosterior:
        """``ValueError`` unless ``posterior`` is a ``RewardPosterior`` over this MDP's k
        features; returns it."""
        if not isinstance(posterior, RewardPosterior):
            raise ValueError(f"{name} must be a RewardPosterior, got {type(posterior).__name__}")
        if posterior.k != self.k:
            raise ValueError(f"{name} has k={posterior.k} features, the MDP has k={self.k}")
        return posterior

    def returns(self, policy, posterior: RewardPosterior) -> np.ndarray:
        """Discounted return of ``policy`` (S, A) under every hypothesis: psi_i = mu . w_i,
        shape (m,). ``ValueError`` as ``check_policy`` and ``check_posterior``."""
        return self.check_posterior(posterior).returns(self.feature_expectations(policy))

    def deterministic_state_occupancy(self, actions) -> np.ndarray:
        """``d(s)`` (S,) of the deterministic policy ``s -> actions[s]``: one sparse solve,
        without building an (S, A) policy (what column generation needs at 10^6 states).
        ``ValueError`` unless ``actions`` is S integers in [0, A)."""
        actions = self._check_actions(actions, "actions")
        P_pi = self.transition_matrix[np.arange(self.n_states) * self.n_actions + actions]
        return solve_discounted(self._system(P_pi).T.tocsc(), self.initial)

    def _check_actions(self, actions, name: str) -> np.ndarray:
        arr = np.asarray(actions)
        S, A = self.n_states, self.n_actions
        if arr.shape != (S,) or not np.issubdtype(arr.dtype, np.integer) or (
                S and (arr.min() < 0 or arr.max() >= A)):
            raise ValueError(f"{name} must be {S} integers in [0, {A}), got shape {arr.shape}")
        return arr.astype(np.int64, copy=False)

    def evaluate(self, policy, reward) -> np.ndarray:
        """State values V_pi (S,) of a policy (S, A) for a reward of shape (S, A);
        ``ValueError`` when either has the wrong shape or is invalid."""
        pi = self.check_policy(policy)
        r = self._check_reward(reward)
        r_pi = np.sum(pi * r, axis=1)
        return solve_discounted(self._system(self.policy_transitions(pi)), r_pi)

    def advantage(self, policy, reward) -> np.ndarray:
        """``A_pi(s, a) = r(s, a) + gamma E[V_pi(s')] - V_pi(s)`` (S, A) for a policy (S, A)
        and a reward (S, A); ``ValueError`` as ``evaluate``."""
        values = self.evaluate(policy, reward)
        return (self._check_reward(reward) + self.gamma * (self.transition_matrix @ values)
                .reshape(self.n_states, self.n_actions) - values[:, None])

    def _check_reward(self, reward) -> np.ndarray:
        r = as_finite_array(reward, "reward")
        if r.shape != (self.n_states, self.n_actions):
            raise ValueError(
                f"reward must have shape (S, A) = ({self.n_states}, {self.n_actions}), "
                f"got {r.shape}"
            )
        return r

    # ----------------------------------------------------------------- planning
    def policy_iteration(self, reward, max_iter: int = 10_000, tol: float = 1e-10,
                         initial_actions=None):
        """Optimal deterministic policy for one reward (S, A) by Howard's policy iteration.

        Each iteration is one sparse linear solve and one sparse matrix-vector product;
        the number of iterations is typically small and independent of S. It starts from
        ``initial_actions`` (S,) when given (a warm start), else from the greedy policy.
        Returns a ``PolicyIterationResult``; ``ValueError`` when ``reward`` is not a finite
        (S, A) array or ``initial_actions`` not S actions in [0, A).
        """
        r = self._check_reward(reward)
        S, A = self.n_states, self.n_actions
        T = self.transition_matrix
        rows = np.arange(S)
        if initial_actions is None:
            actions = np.argmax(r, axis=1)  # greedy start
        else:
            actions = self._check_actions(initial_actions, "initial_actions")
        V = None
        for iterations in range(1, max_iter + 1):  # noqa: B007 (reported below)
            P_pi = T[rows * A + actions]
            V = solve_discounted(self._system(P_pi), r[rows, actions], x0=V)
            Q = r + self.gamma * (T @ V).reshape(S, A)
            best = np.argmax(Q, axis=1)
            # switch only on a strict improvement, so ties cannot make the loop cycle
            scale = tol * max(1.0, np.abs(Q).max())
            improve = Q[rows, best] > Q[rows, actions] + scale
            if not improve.any():
                break
            actions = np.where(improve, best, actions)
        else:
            raise RuntimeError(f"policy iteration did not converge in {max_iter} iterations")
        policy = np.zeros((S, A))
        policy[rows, actions] = 1.0
        return PolicyIterationResult(
            actions=actions, policy=policy, values=V, q_values=Q,
            value=float(self.initial @ V), iterations=iterations,
        )

    def modified_policy_iteration(self, reward, accuracy: float, values=None,
                                  sweeps: int = 20, max_iter: int = 100_000) -> BellmanBracket:
        """A near-optimal deterministic policy for ``reward`` (S, A) with certified bounds.

        Greedy steps, each followed by ``sweeps`` evaluation sweeps of the greedy policy,
        starting from ``values`` (S,) when given (a warm start), else ``max_a r(s, a)``. For
        any V, with ``e_hi = max_s (TV - V)(s)`` and ``e_lo = min_s (TV - V)(s)``,
        ``V + e_lo / (1 - gamma) <= V* <= V + e_hi / (1 - gamma)`` (T is a monotone
        gamma-contraction), so it stops once that bracket on ``p0 . V*`` is at most
        ``accuracy`` wide (``accuracy=inf``: after the first greedy step).
        ``ValueError`` when ``reward`` is not a finite (S, A) array, ``values`` not (S,) or
        ``accuracy`` not positive.
        """
        r = self._check_reward(reward)
        if not accuracy > 0:
            raise ValueError(f"accuracy must be positive, got {accuracy}")
        S, A, gamma = self.n_states, self.n_actions, self.gamma
        T, rows = self.transition_matrix, np.arange(S)
        if values is None:
            V = r.max(axis=1)
        else:
            V = as_finite_array(values, "values", ndim=1)
            if V.shape != (S,):
                raise ValueError(f"values must have shape ({S},), got {V.shape}")
        for iterations in range(1, max_iter + 1):  # noqa: B007 (reported below)
            Q = r + gamma * (T @ V).reshape(S, A)
            actions = np.argmax(Q, axis=1)
            residual = Q[rows, actions] - V  # (TV - V)(s)
            e_hi, e_lo = float(residual.max()), float(residual.min())
            if (e_hi - e_lo) / (1.0 - gamma) <= accuracy:
                break
            P_pi, r_pi = T[rows * A + actions], r[rows, actions]
            V = Q[rows, actions]
            for _ in range(sweeps):
                V = r_pi + gamma * (P_pi @ V)
        else:
            raise RuntimeError(f"modified policy iteration did not reach accuracy "
                               f"{accuracy:g} in {max_iter} greedy steps")
        value = float(self.initial @ V)
        return BellmanBracket(actions=actions, values=V, lower=value + e_lo / (1.0 - gamma),
                              upper=value + e_hi / (1.0 - gamma), iterations=iterations)

    def __repr__(self) -> str:
        return (f"TabularMDP(S={self.n_states}, A={self.n_actions}, k={self.k}, "
                f"gamma={self.gamma})")
