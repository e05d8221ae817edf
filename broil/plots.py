"""Figures shared by the command line and paper_figures/ (matplotlib, no display needed).

Every figure is a ``matplotlib.figure.Figure`` of its own (``subplots``), not one of pyplot's:
importing this module or plotting with it never selects or switches a backend, so it leaves
a notebook's inline backend (or any other) as it was.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from broil.envs.tabular import COMPASS_MOVES, GRID_MOVES
from broil.io import atomic_write


def subplots(nrows: int = 1, ncols: int = 1, figsize=None, **subplot_kw):
    """``(figure, axes)`` like ``pyplot.subplots``, on a Figure outside pyplot's state."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **subplot_kw)


def save_figure(fig, path) -> Path:
    """Write ``fig`` atomically (format from the suffix) and release it."""
    path = Path(path)
    try:
        return atomic_write(path, lambda fh: fig.savefig(
            fh, format=path.suffix.lstrip(".") or "png", dpi=120, bbox_inches="tight"),
            path.suffix)
    finally:
        pyplot = sys.modules.get("matplotlib.pyplot")
        if pyplot is not None:  # a figure made with pyplot by the caller: free it
            pyplot.close(fig)


def _draw_obstacles(ax, env):
    for box in env.info.get("obstacles", ()):
        ax.add_patch(Rectangle((box.x_min, box.y_min), box.x_max - box.x_min,
                               box.y_max - box.y_min, fill=False, ec="red", lw=2))


def plot_occupancy(env, solution, path, title: str | None = None) -> Path:
    """Heat map of the state occupancy with the most likely action of visited states."""
    n_rows, n_cols = env.shape
    state_occ = solution.occupancy.sum(axis=1)
    pos = env.positions
    fig, ax = subplots(figsize=(max(5.0, 1.5 + 0.3 * n_cols), max(3.0, 1.0 + 0.3 * n_rows)))
    xs, ys = np.unique(pos[:, 0]), np.unique(pos[:, 1])
    grid = np.full((len(ys), len(xs)), np.nan)
    grid[np.searchsorted(ys, pos[:, 1]), np.searchsorted(xs, pos[:, 0])] = state_occ
    dx = xs[1] - xs[0] if len(xs) > 1 else 1.0
    dy = ys[1] - ys[0] if len(ys) > 1 else 1.0
    extent = (xs[0] - dx / 2, xs[-1] + dx / 2, ys[0] - dy / 2, ys[-1] + dy / 2)
    image = ax.imshow(np.log10(grid + 1e-6), origin="lower", extent=extent, cmap="viridis",
                      aspect="equal")
    fig.colorbar(image, ax=ax, label="log10 discounted state occupancy")
    if env.risk_feature is not None and not env.info.get("obstacles"):
        risky = env.mdp.features[:, 0, env.risk_feature] > 0
        ax.scatter(pos[risky, 0], pos[risky, 1], marker="s", s=200, facecolors="none",
                   edgecolors="red", linewidths=1.5, label=env.feature_names[env.risk_feature])
    _draw_obstacles(ax, env)
    visited = state_occ > 1e-3 * state_occ.max()
    moves = _action_vectors(env)
    best = solution.policy.argmax(axis=1)
    vec = moves[best[visited]] * np.array([dx, dy]) * 0.4
    ax.quiver(pos[visited, 0], pos[visited, 1], vec[:, 0], vec[:, 1], angles="xy",
              scale_units="xy", scale=1, color="white", width=0.004)
    ax.plot(*pos[env.start], "o", color="orange", ms=9, label="start")
    if env.goal is not None:
        ax.plot(*pos[env.goal], "*", color="gold", ms=14, label="goal")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize=7)
    ax.set_title(title or f"{env.name}: alpha={solution.alpha}, lam={solution.lam}")
    return save_figure(fig, path)


def _action_vectors(env) -> np.ndarray:
    """(A, 2) plotting direction (x, y) of each action."""
    if env.mdp.n_actions == len(COMPASS_MOVES) and env.info.get("cell_size"):
        return COMPASS_MOVES[:, ::-1].astype(float)  # (d_row = dy, d_col = dx) -> (dx, dy)
    return np.stack([GRID_MOVES[:, 1], -GRID_MOVES[:, 0]], axis=1).astype(float)


def _group_points(frontier, rel: float = 1e-6) -> dict:
    """Frontier points that coincide (to ``rel`` of the frontier's extent) -> their lams."""
    x, y = frontier.cvars, frontier.expected_returns
    step = rel * max(np.ptp(x), np.ptp(y), np.abs(x).max(), np.abs(y).max(), 1e-12)
    groups: dict = {}
    for lam, xi, yi in zip(frontier.lams, x, y, strict=True):
        key = (round(xi / step) * step, round(yi / step) * step)
        groups.setdefault(key, []).append(float(lam))
    return groups


def _frontier_axes(frontier, title: str, **line):
    """A figure with the LP's expected-return-versus-CVaR frontier drawn and labelled."""
    fig, ax = subplots(figsize=(6, 4.5))
    ax.plot(frontier.cvars, frontier.expected_returns, **line)
    ax.set_xlabel(f"CVaR (alpha = {frontier.alpha})")
    ax.set_ylabel("expected return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return fig, ax


def plot_frontier(frontier, path, baselines=None, title: str | None = None) -> Path:
    """Expected return against CVaR over lam, with the baselines as labelled points."""
    fig, ax = _frontier_axes(frontier, title or "BROIL frontier over lam (lam = 1 is "
                             "risk-neutral)", ls="-", marker="o", color="C0", ms=4,
                             label="BROIL (exact LP)")
    for (x, y), lams in _group_points(frontier).items():
        label = f"lam {lams[0]:g}" if len(lams) == 1 else f"lam {lams[0]:g}-{lams[-1]:g}"
        ax.annotate(label, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    for i, (name, ev) in enumerate((baselines or {}).items()):
        ax.plot(ev.cvar, ev.expected_return, "s", color=f"C{i + 1}", ms=8, label=name)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def draw_trace(ax, result, feature_names=None) -> None:
    """MCMC trace of the first chain: each weight coordinate over the kept draws."""
    k = result.chains.shape[-1]
    names = feature_names or [f"w{d}" for d in range(k)]
    for d in range(k):
        ax.plot(result.chains[0, :, d], lw=0.4, color=f"C{d}", label=names[d])
    ax.set_xlabel("kept draw (after burn-in and thinning)")
    ax.set_ylabel("weight")
    ax.set_title(f"MCMC trace, chain 1 of {len(result.chains)} "
                 f"(acceptance {result.accept_rates[0]:.2f})")
    ax.legend(fontsize=8, loc="upper right")


def draw_distribution(ax, posterior, feature_names=None) -> None:
    """The discretised reward distribution: box centres, area and colour by probability."""
    names = feature_names or ["w0", "w1"]
    if posterior.k != 2:
        ax.bar(np.arange(posterior.m), posterior.probs)
        ax.set_xlabel("box")
        ax.set_ylabel("probability")
        return
    w, p = posterior.weights, posterior.probs
    points = ax.scatter(w[:, 0], w[:, 1], s=10 + 300 * p / p.max(),
                        c=p, cmap="viridis", alpha=0.8)
    ax.figure.colorbar(points, ax=ax, label="probability")
    ax.set_xlabel(f"{names[0]} weight")
    ax.set_ylabel(f"{names[1]} weight")
    ax.set_title(f"discretised posterior ({posterior.m} boxes)")
    ax.grid(alpha=0.3)


def plot_trace(result, path, feature_names=None) -> Path:
    fig, ax = subplots(figsize=(7, 4))
    draw_trace(ax, result, feature_names)
    return save_figure(fig, path)


def plot_distribution(posterior, path, feature_names=None) -> Path:
    fig, ax = subplots(figsize=(6, 5))
    draw_distribution(ax, posterior, feature_names)
    return save_figure(fig, path)


def plot_brex(result, posterior, path, title=None, feature_names=None) -> Path:
    """The paper's Figures 3-6 layout: trace on the left, distribution on the right."""
    fig, (left, right) = subplots(1, 2, figsize=(13, 4.5))
    draw_trace(left, result, feature_names)
    draw_distribution(right, posterior, feature_names)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def plot_agreement_frontier(frontier, rows, path, title=None) -> Path:
    """The LP's expected-return-versus-CVaR frontier with policy-gradient policies on it."""
    fig, ax = _frontier_axes(frontier, title or "policy-gradient BROIL on the exact frontier "
                             "(labels: lam)", ls="-", color="k", lw=1.5,
                             label="exact LP frontier", zorder=1)
    markers = {"exact": "o", "ppo": "s", "vpg": "^", "rtg": "D"}
    for i, method in enumerate(sorted({r["method"] for r in rows})):
        sel = [r for r in rows if r["method"] == method and r["alpha"] == frontier.alpha]
        ax.scatter([r["cvar"] for r in sel], [r["expected_return"] for r in sel],
                   marker=markers.get(method, "o"), s=50, color=f"C{i}", label=method,
                   zorder=2)
        for r in sel:
            ax.annotate(f"{r['lam']:g}", (r["cvar"], r["expected_return"]),
                        textcoords="offset points", xytext=(4, -10), fontsize=7)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def plot_gap_history(rows, path, title=None) -> Path:
    """Relative gap to the LP optimum over training, one line per (alpha, lam)."""
    fig, ax = subplots(figsize=(7, 4.5))
    colors = matplotlib.colormaps["viridis"]
    for i, r in enumerate(rows):
        gaps = np.maximum(np.asarray(r["gap_history"]), 1e-9)
        ax.plot(np.arange(1, len(gaps) + 1), gaps, color=colors(i / max(1, len(rows))),
                lw=1, label=f"alpha {r['alpha']:g}, lam {r['lam']:g}" if len(rows) <= 10 else None)
    ax.set_yscale("log")
    ax.set_xlabel("iteration" if rows and rows[0]["method"] == "exact" else "epoch")
    ax.set_ylabel("relative gap to the LP optimum")
    ax.set_title(title or "gap over training")
    ax.grid(alpha=0.3, which="both")
    if len(rows) <= 10:
        ax.legend(fontsize=7)
    return save_figure(fig, path)


def plot_gradient_errors(rows, path, title=None) -> Path:
    """Relative error of each gradient estimator against the number of episodes, log-log,
    one panel per policy (median over seeds, seeds as dots), with a 1/sqrt(N) guide."""
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    estimators = list(dict.fromkeys(r["estimator"] for r in rows))
    fig, axes = subplots(1, len(policies), figsize=(4.2 * len(policies), 3.6), sharey=True,
                         squeeze=False)
    for ax, policy in zip(axes[0], policies, strict=True):
        for i, estimator in enumerate(estimators):
            sel = [r for r in rows if r["policy"] == policy and r["estimator"] == estimator]
            ns = sorted({r["episodes"] for r in sel})
            med = [np.median([r["rel_error"] for r in sel if r["episodes"] == n]) for n in ns]
            ax.plot(ns, med, "o-", color=f"C{i}", label=estimator, ms=4)
            ax.scatter([r["episodes"] for r in sel], [r["rel_error"] for r in sel],
                       color=f"C{i}", s=6, alpha=0.4)
        ns = np.array(sorted({r["episodes"] for r in rows}), dtype=float)
        first = [np.median([r["rel_error"] for r in rows if r["policy"] == policy
                            and r["estimator"] == "gae" and r["episodes"] == ns[0]])]
        if np.isfinite(first[0]):
            ax.plot(ns, first[0] * np.sqrt(ns[0] / ns), "k:", lw=1, label="1/sqrt(N)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("episodes N")
        ax.set_title(f"policy: {policy}", fontsize=9)
        ax.grid(alpha=0.3, which="both")
    axes[0][0].set_ylabel("|g_hat - g| / |g|")
    axes[0][0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)
