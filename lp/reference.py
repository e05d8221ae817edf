"""Exact BROIL references for the continuous tasks: the approximating chain of a
``broil.envs.continuous`` model (``broil.chain``) solved by column generation.

The reference problem is the continuous one the policy gradient optimises: the task's
dynamics, noise and start distribution, its figures' posterior, the discount gamma
(``pg.Config.gamma`` = 0.99 by default) and no episode limit (the episode ends only when
the task ends it; gamma^1800 < 1e-8 ends what counts). The chain is that problem on a
grid (``ContinuousModel.grid``) and a finite action set (``ContinuousModel.actions``); as
both are refined its optimum converges to the continuous one (Kushner and Dupuis).

    references = solve_references("PointBot-v0", alpha=0.95, lams=[0.0, 0.5, 1.0],
                                  resolution=2)
    references[0].save("results/reference/pointbot-l0", references[0].check())
    Reference.load("results/reference/pointbot-l0").policy      # a ChainPolicy
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from broil.chain import GRID_ARRAYS, ChainPolicy, grid_arrays, grid_from_arrays
from broil.envs.continuous import get_model
from broil.envs.posteriors import get_posterior
from broil.evaluation import monte_carlo_summary
from broil.io import read_json, read_npz, reading, save_npz, write_json
from lp.colgen import BroilColumnGeneration

RECORD, POLICY = "reference.json", "policy.npz"


@dataclass
class Reference:
    """One exact reference: the chain's BROIL optimum at (alpha, lam) and its policy.

    ``objective``, ``expected_return`` and ``cvar`` are the chain's exact values (the
    mixture's, evaluated by a sparse solve), ``returns`` (m,) its returns under each
    hypothesis, ``certified_gap`` column generation's relative optimality gap;
    ``solve_seconds`` the column generation at this lam (warm-started from the previous
    lam's columns when several are solved), ``build_seconds`` the chain's construction.
    """

    env: str
    """The gymnasium id of the continuous task (``PointBot-v0``, ``CartPole-v1``, ...)."""
    posterior: str
    """The posterior's name (``lp.reference`` builds it for the task)."""
    alpha: float
    """The CVaR tail level."""
    lam: float
    """The weight on the expected return, in [0, 1]."""
    gamma: float
    """The discount of the chain and of the objective."""
    resolution: int
    """The grid's refinement level (1 the coarsest; each level refines every axis)."""
    levels: int | None
    """Evenly spaced forces per action axis (PointBot; ``None`` for the task's default)."""
    states: int
    """States of the chain."""
    actions: int
    """Actions of the chain."""
    objective: float
    """The chain's exact BROIL objective (the mixture's, evaluated by a sparse solve)."""
    expected_return: float
    """The chain's exact posterior expected return."""
    cvar: float
    """The chain's exact CVaR at ``alpha``."""
    returns: list
    """(m,): the chain's return under each hypothesis."""
    certified_gap: float
    """Column generation's certified relative optimality gap."""
    iterations: int
    """Column generation's master iterations."""
    columns: int
    """Deterministic policies in the optimal mixture."""
    solve_seconds: float
    """Seconds of column generation at this lam (warm from the previous lam's columns)."""
    build_seconds: float
    """Seconds to build the chain."""
    policy: ChainPolicy = field(repr=False)
    """The optimal policy on the chain (a mixture of deterministic tables), to deploy on the
    continuous task."""
    occupancy: np.ndarray | None = field(default=None, repr=False)
    """(n_nodes,): the policy's discounted occupancy of the grid's nodes, when asked for
    (``solve_references``; not saved)."""

    def record(self) -> dict:
        """The JSON record (every field but ``policy``)."""
        out = asdict(self)
        out.pop("policy")
        out.pop("occupancy")
        return out

    def save(self, folder, extra: dict | None = None) -> Path:
        """Write ``folder/reference.json`` (the record, and ``extra`` fields such as
        ``check``'s) and ``folder/policy.npz``, each atomically."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        policy = self.policy
        coordinates = np.eye(policy.grid.ndim) if policy.coordinates is None \
            else policy.coordinates
        save_npz(folder / POLICY, tables=policy.tables, mixture=policy.mixture,
                 actions=policy.actions, coordinates=coordinates,
                 **grid_arrays(policy.grid))
        return write_json(folder / RECORD, self.record() | (extra or {}))

    @classmethod
    def load(cls, folder) -> Reference:
        """The reference saved in ``folder``; ``ValueError`` (naming the file) when it is
        missing or damaged."""
        folder = Path(folder)
        record = read_json(folder / RECORD, "the reference record",
                           fix="rerun broil reference to write it")
        needed = [k for k in cls.__dataclass_fields__ if k not in ("policy", "occupancy")]
        if not isinstance(record, dict) or any(k not in record for k in needed):
            raise ValueError(f"{folder / RECORD} is not a reference record (it needs "
                             f"{', '.join(needed)})")
        ndim = len(get_model(record["env"]).state_names)
        with reading(folder / POLICY, "the reference policy",
                     fix="rerun broil reference to write it"):
            # a policy saved before grids had coordinates is on the state's own; a
            # locally refined grid has its base's axes (or a refined base's arrays) and
            # the fibers'
            arrays = read_npz(folder / POLICY, ["tables", "mixture", "actions"],
                              optional=["coordinates", *GRID_ARRAYS,
                                        *(f"axis{j}" for j in range(ndim))])
            grid = grid_from_arrays(arrays, ndim)
        policy = ChainPolicy(grid=grid, actions=arrays["actions"],
                             tables=arrays["tables"].astype(np.int64),
                             mixture=arrays["mixture"], coordinates=arrays.get("coordinates"))
        return cls(**{k: record[k] for k in needed}, policy=policy)

    def check(self, episodes: int = 2000, seed: int = 0, observe=None) -> dict:
        """Roll the reference's policy out on the continuous system (``ContinuousModel.
        simulate``, no episode limit; ``observe`` as there) and summarise it with 95%
        intervals (``broil.evaluation.monte_carlo_summary``): ``mc_objective``,
        ``mc_half_width``, ``mc_expected_return``, ``mc_cvar``, ``mc_episodes`` and
        ``mc_feature_means`` (k,), the discounted feature sums' mean."""
        model = get_model(self.env)
        act, start = policy_actor(self.policy)
        sums = model.simulate(act, episodes=episodes, gamma=self.gamma, seed=seed,
                              start=start, observe=observe)
        mc = monte_carlo_summary(sums, get_posterior(self.posterior).posterior,
                                 self.alpha, self.lam)
        return {"mc_objective": mc["objective"],
                "mc_half_width": float(mc["objective_half_width"]),
                "mc_expected_return": mc["expected_return"], "mc_cvar": mc["cvar"],
                "mc_episodes": int(episodes), "mc_feature_means": sums.mean(axis=0).tolist()}


def policy_actor(policy: ChainPolicy):
    """``(act, start)`` for ``ContinuousModel.simulate``: each episode follows one of the
    mixture's deterministic chain policies, drawn at its start."""
    chosen = {}

    def start(episodes, rng):
        chosen["which"] = policy.start(episodes, rng)

    def act(states, alive, rng):
        return policy.act(states, chosen["which"][alive], rng)

    return act, start


def solve_references(env: str, alpha: float, lams, resolution: int, gamma: float = 0.99,
                     levels: int | None = None, posterior: str | None = None,
                     tol: float = 1e-6, progress=None, grid=None,
                     occupancy: bool = False) -> list[Reference]:
    """The exact references of ``env`` (a ``broil.envs.continuous`` model) at ``alpha``
    and every lam of ``lams``, on the chain of ``resolution`` (and ``levels`` forces per
    axis for PointBot), under ``posterior`` (default: the model's, the figures').

    One chain is built and one column generation solves the lams in order, each warm from
    the previous one's columns. ``progress(text)`` is called after the build and after
    each lam. ``grid`` replaces the resolution's grid (a locally refined one,
    ``broil.chain.FiberGrid``; ``resolution`` then only labels it). With ``occupancy``
    each reference's ``occupancy`` is its policy's discounted occupancy of the grid's
    nodes (n_nodes,), what ``FiberGrid.refine`` reads. ``ValueError`` for an unknown env
    or posterior, a bad resolution or levels, and as ``BroilColumnGeneration``.
    """
    model = get_model(env)
    spec = get_posterior(posterior or model.posterior)
    lams = [float(lam) for lam in np.atleast_1d(lams)]
    start = time.perf_counter()
    chain = model.chain(resolution, gamma=gamma, levels=levels, grid=grid)
    build_seconds = time.perf_counter() - start
    mdp = chain.mdp
    if progress:
        progress(f"{env} resolution {resolution}: {mdp.n_states:,} states x "
                 f"{mdp.n_actions} actions, {mdp.transition_matrix.nnz:,} transitions, "
                 f"built in {build_seconds:.1f} s")
    solver = BroilColumnGeneration(mdp, spec.posterior, alpha, tol=tol)
    out = []
    for lam in lams:
        if progress:
            progress(f"  lam {lam:g}: solving ...")
        solution = solver.solve(lam)
        tables, mixture = solver.mixture()
        policy = ChainPolicy(grid=chain.grid, actions=chain.actions,
                             tables=tables[:, : chain.grid.n_nodes].astype(np.int64),
                             mixture=mixture, coordinates=chain.coordinates)
        out.append(Reference(
            env=env, posterior=spec.name, alpha=float(alpha), lam=lam, gamma=float(gamma),
            resolution=int(resolution), levels=levels, states=int(mdp.n_states),
            actions=int(mdp.n_actions), objective=float(solution.objective),
            expected_return=float(solution.expected_return), cvar=float(solution.cvar),
            returns=[float(r) for r in solution.returns],
            certified_gap=float(solution.certified_gap), iterations=int(solution.iterations),
            columns=int(solution.columns), solve_seconds=float(solution.solve_time),
            build_seconds=build_seconds, policy=policy))
        if occupancy:
            out[-1].occupancy = sum(
                weight * mdp.deterministic_state_occupancy(table)[: chain.grid.n_nodes]
                for table, weight in zip(tables, mixture, strict=True))
        if progress:
            progress(f"  lam {lam:g}: objective {solution.objective:.6g} (E "
                     f"{solution.expected_return:.6g}, CVaR {solution.cvar:.6g}), "
                     f"{solution.solve_time:.1f} s, {solution.columns} column(s)")
    return out
