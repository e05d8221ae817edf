"""Figures shared by the command line and paper_figures/ (matplotlib, no display needed).

Every figure is a ``matplotlib.figure.Figure`` of its own (``subplots``), not one of pyplot's:
importing this module or plotting with it never selects or switches a backend, so it leaves
a notebook's inline backend (or any other) as it was.
"""

from __future__ import annotations

import io
import sys
import textwrap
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


def small_png(data: bytes) -> bytes:
    """A PNG as a 256-colour palette image (Pillow's fast octree, optimised): a plot's
    few colours survive, and the file is about a quarter of matplotlib's RGBA one (the
    documentation site's figures: 6.4 MB -> 1.7 MB)."""
    from PIL import Image

    image = Image.open(io.BytesIO(data)).convert("RGBA")
    out = io.BytesIO()
    image.quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(out, format="PNG",
                                                                      optimize=True)
    return out.getvalue()


def save_figure(fig, path) -> Path:
    """Write ``fig`` atomically (format from the suffix; a PNG as ``small_png``) and
    release it."""
    path = Path(path)
    kind = path.suffix.lstrip(".") or "png"

    def write(fh):
        if kind != "png":
            fig.savefig(fh, format=kind, dpi=120, bbox_inches="tight")
            return
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=120, bbox_inches="tight")
        fh.write(small_png(buffer.getvalue()))

    try:
        return atomic_write(path, write, path.suffix)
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
        ax.plot(*pos[env.goal], "*", color="gold", ms=14, mec="black", label="goal")
    else:  # say so, rather than leave the reader looking for it
        ax.plot([], [], ls="none", label="no goal state (the task never ends)")
    if env.info.get("cell_size"):  # positions are coordinates (the PointBot arena)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    else:  # positions are (column, -row): ticks at the cells, rows numbered from the top
        cols, rows = xs[:: max(1, len(xs) // 10)], ys[:: -max(1, len(ys) // 10)]
        ax.set_xticks(cols, [str(round(c)) for c in cols])
        ax.set_yticks(rows, [str(round(-r)) for r in rows])  # an int: no "-0"
        ax.set_xlabel("column")
        ax.set_ylabel("row")
    # below the x label whatever the figure's height: the gap is in font sizes, not axes
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, 0), borderaxespad=5.5, ncol=4,
              fontsize=7)
    ax.set_title(title or f"{env.name}: alpha={solution.alpha}, lam={solution.lam}")
    return save_figure(fig, path)


def _action_vectors(env) -> np.ndarray:
    """(A, 2) plotting direction (x, y) of each action."""
    if env.mdp.n_actions == len(COMPASS_MOVES) and env.info.get("cell_size"):
        return COMPASS_MOVES[:, ::-1].astype(float)  # (d_row = dy, d_col = dx) -> (dx, dy)
    return np.stack([GRID_MOVES[:, 1], -GRID_MOVES[:, 0]], axis=1).astype(float)


#: values closer than this, relative to their scale (at least 1), are shown as equal, and
#: values this close to 0 as 0: the LP solvers' optima are accurate to about 1e-7 of the
#: returns (the PointBot grid's equal policies differ by 1e-4 at -1,600)
SHOW_REL_TOL = 1e-6


def snap(values, rel: float = SHOW_REL_TOL, scale: float | None = None) -> np.ndarray:
    """``values`` as a figure or a table shows them: within ``rel * scale`` of 0 becomes 0,
    and values within ``rel * scale`` of each other (runs of the sorted values no wider than
    that) become their mean. ``scale`` defaults to max(1, max |values|); nan stays nan."""
    x = np.array(values, dtype=float, copy=True).reshape(-1)
    finite = np.flatnonzero(np.isfinite(x))
    if finite.size == 0:
        return x
    scale = max(1.0, float(np.abs(x[finite]).max())) if scale is None else float(scale)
    tol = rel * scale
    x[finite[np.abs(x[finite]) <= tol]] = 0.0
    order = finite[np.argsort(x[finite], kind="stable")]
    first = 0
    for i in range(1, order.size + 1):
        if i == order.size or x[order[i]] - x[order[first]] > tol:
            if i - first > 1:
                x[order[first:i]] = x[order[first:i]].mean()
            first = i
    return x


def _snap_together(arrays, rel: float = SHOW_REL_TOL) -> list[np.ndarray]:
    """``snap`` over the values of all ``arrays`` at once (one axis of one figure)."""
    arrays = [np.asarray(a, float).reshape(-1) for a in arrays]
    flat = snap(np.concatenate(arrays) if arrays else np.zeros(0), rel)
    return np.split(flat, np.cumsum([a.size for a in arrays])[:-1])


def settle_axes(ax, xs, ys, rel: float = SHOW_REL_TOL) -> None:
    """No offset (``-1.600015e3`` above the ticks) on either axis, and an axis whose values
    are all equal within ``rel`` a range of 5% of their size around them, so that a flat
    line looks flat instead of a zigzag of round-off."""
    ax.ticklabel_format(axis="both", useOffset=False)
    for values, set_lim in ((xs, ax.set_xlim), (ys, ax.set_ylim)):
        v = np.asarray(values, float).reshape(-1)
        v = v[np.isfinite(v)]
        if v.size and np.ptp(v) <= rel * max(1.0, float(np.abs(v).max())):
            centre = float(v.mean())
            pad = max(0.05 * abs(centre), 1.0)
            set_lim(centre - pad, centre + pad)


def _group_points(lams, x, y) -> dict:
    """Points that coincide (after ``snap``: equal values) -> their lams, in order."""
    groups: dict = {}
    for lam, xi, yi in zip(lams, x, y, strict=True):
        groups.setdefault((float(xi), float(yi)), []).append(float(lam))
    return groups


def _lams_text(lams) -> str:
    """``0, 0.5, 1``; ``0, 0.05, ..., 1 (21 lams)``; or ``30 lams from 0 to 1``."""
    lams = np.asarray(lams, float)
    if len(lams) <= 6:
        return ", ".join(f"{lam:g}" for lam in lams)
    if np.allclose(np.diff(lams), lams[1] - lams[0], atol=1e-9):
        return f"{lams[0]:g}, {lams[1]:g}, ..., {lams[-1]:g} ({len(lams)} lams)"
    return f"{len(lams)} lams from {lams.min():g} to {lams.max():g}"


def _line_label(front) -> str:
    """Legend text of a frontier's line: which lams it was drawn from (``lp.exact_frontier``
    says so in its ``note``; a plain ``lp.frontier`` is a polyline through its optima)."""
    note = front.note or (f"optima at lam = {_lams_text(front.lams)} (a polyline through "
                          "them: a policy may lie above it)")
    return "exact LP frontier,\n" + textwrap.fill(note, 48)


def _frontier_axes(alpha, title: str):
    fig, ax = subplots(figsize=(6.4, 4.8))
    ax.set_xlabel(f"CVaR (alpha = {alpha})")
    ax.set_ylabel("expected return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return fig, ax


#: hollow markers of decreasing size, so that points at the same place all stay visible
_MARKERS = ("s", "D", "^", "v", "P", "X")


def _marker_style(i: int) -> dict:
    return dict(marker=_MARKERS[i % len(_MARKERS)], ms=max(13 - 3 * i, 4), mfc="none",
                mew=1.8, ls="none", zorder=3 + i)


def draw_frontier(ax, frontier, baselines=None, exact=None) -> None:
    """The LP's expected return against CVaR: a line through ``exact`` (from
    ``lp.exact_frontier``: no policy lies above it), or else through ``frontier``'s
    optima; those optima as dots labelled with their lams; the baselines as hollow markers
    of decreasing size. Values within ``SHOW_REL_TOL`` are drawn equal, without offsets."""
    baselines = baselines or {}
    line = frontier if exact is None else exact
    xs = _snap_together([line.cvars, frontier.cvars, *([ev.cvar] for ev in baselines.values())])
    ys = _snap_together([line.expected_returns, frontier.expected_returns,
                         *([ev.expected_return] for ev in baselines.values())])
    ax.plot(xs[0], ys[0], "-", color="C0", lw=1.5, label=_line_label(line),
            zorder=1)
    ax.plot(xs[1], ys[1], "o", color="C0", ms=4, zorder=2,
            label=f"BROIL optima at lam = {_lams_text(frontier.lams)}")
    groups = _group_points(frontier.lams, xs[1], ys[1])
    for (x, y), lams in groups.items():
        label = f"lam {lams[0]:g}" if len(lams) == 1 else f"lam {lams[0]:g}-{lams[-1]:g}"
        if len(groups) == 1 and len(lams) > 1:
            label += ": one policy is optimal for every lam"
        ax.annotate(label, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    for i, name in enumerate(baselines):
        ax.plot(xs[2 + i], ys[2 + i], color=f"C{i + 1}", label=name, **_marker_style(i))
    settle_axes(ax, np.concatenate(xs), np.concatenate(ys))
    ax.legend(fontsize=7)


def plot_frontier(frontier, path, baselines=None, title: str | None = None,
                  exact=None) -> Path:
    """Expected return against CVaR over lam (``draw_frontier``), with the baselines as
    labelled points; ``exact`` (``lp.exact_frontier``) is the line to draw, if given."""
    fig, ax = _frontier_axes(frontier.alpha, title or "BROIL frontier over lam (lam = 1 is "
                             "risk-neutral)")
    draw_frontier(ax, frontier, baselines, exact)
    return save_figure(fig, path)


def plot_erm_frontier(frontier, path, title: str | None = None) -> Path:
    """Expected return against the entropic risk over lam (a frontier solved with
    ``risk="erm"``): its optima as a line of dots, the first and last labelled with their
    lams."""
    fig, ax = subplots(figsize=(6.4, 4.8))
    xs = [s.erm for s in frontier.solutions]
    ys = [s.expected_return for s in frontier.solutions]
    ax.plot(xs, ys, "o-", color="C0", ms=4, lw=1.2,
            label=f"ERM-BROIL optima at lam = {_lams_text(frontier.lams)}")
    for i in {0, len(xs) - 1}:
        ax.annotate(f"lam {frontier.lams[i]:g}", (xs[i], ys[i]), textcoords="offset points",
                    xytext=(4, 4), fontsize=7)
    beta = frontier.solutions[0].beta
    ax.set_xlabel(f"entropic risk (beta = {beta:g})")
    ax.set_ylabel("expected return")
    ax.set_title(title or "ERM-BROIL frontier over lam (lam = 1 is risk-neutral)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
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
    """``draw_trace`` of a ``BrexResult`` (its chains (n_chains, n_draws, k)) on a figure of
    its own, written to ``path``; returns the path."""
    fig, ax = subplots(figsize=(7, 4))
    draw_trace(ax, result, feature_names)
    return save_figure(fig, path)


def plot_distribution(posterior, path, feature_names=None) -> Path:
    """``draw_distribution`` of a ``RewardPosterior`` (weights (m, k)) on a figure of its
    own, written to ``path``; returns the path."""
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


def draw_agreement_frontier(ax, frontier, rows) -> None:
    """The LP's frontier as a line (pass ``lp.exact_frontier``'s, which no policy lies
    above) and the rows' policies at its alpha as hollow markers, one size per method."""
    methods = sorted({r["method"] for r in rows})
    sel = {m: [r for r in rows if r["method"] == m and r["alpha"] == frontier.alpha]
           for m in methods}
    xs = _snap_together([frontier.cvars, *([r["cvar"] for r in sel[m]] for m in methods)])
    ys = _snap_together([frontier.expected_returns,
                         *([r["expected_return"] for r in sel[m]] for m in methods)])
    ax.plot(xs[0], ys[0], "-", color="k", lw=1.5, label=_line_label(frontier),
            zorder=1)
    for i, method in enumerate(methods):
        ax.plot(xs[1 + i], ys[1 + i], color=f"C{i}", label=method, **_marker_style(i))
        groups = _group_points([r["lam"] for r in sel[method]], xs[1 + i], ys[1 + i])
        for (x, y), lams in groups.items():  # one label for the lams of coinciding points
            ax.annotate(", ".join(f"{lam:g}" for lam in lams), (x, y),
                        textcoords="offset points", xytext=(9, -14 - 8 * i), fontsize=7,
                        color=f"C{i}")
    settle_axes(ax, np.concatenate(xs), np.concatenate(ys))
    ax.legend(fontsize=7)


def plot_agreement_frontier(frontier, rows, path, title=None) -> Path:
    """The LP's expected-return-versus-CVaR frontier with policy-gradient policies on it
    (``draw_agreement_frontier``)."""
    fig, ax = _frontier_axes(frontier.alpha, title or "policy-gradient BROIL on the exact "
                             "frontier (labels: lam)")
    draw_agreement_frontier(ax, frontier, rows)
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
