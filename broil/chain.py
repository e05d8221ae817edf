"""Approximating Markov chains of continuous control problems: a tabular MDP that ``lp``
solves exactly and that converges to the continuous problem as its grid is refined.

The construction is Kushner and Dupuis's (*Numerical Methods for Stochastic Control
Problems in Continuous Time*, ch. 5; the interpolated form of Munos and Moore, *Variable
resolution discretization in optimal control*, 2002). The nodes are a tensor grid over a
box of the state space. From node ``x`` under action ``a`` the continuous successor is
``f(x, a) + noise``, with independent Gaussian noise of standard deviation ``sigma_j`` on
coordinate j. The chain moves to the grid's nodes with the successor's multilinear
interpolation weights, in expectation over the noise:

    P(x, a, y) = E_Z[ prod_j hat_j(f_j(x, a) + sigma_j Z_j, y_j) ] * (1 - p_end(x, a))

where ``hat_j(v, y_j)`` is the 1-D linear ("hat") interpolation weight of node
coordinate y_j at v. The expectation factorises over coordinates and has a closed form
(a hat is a second difference of ramps ``(v - y)^+``, whose Gaussian expectation is
``sigma phi(d) + sigma d Phi(d)``), so the noise is integrated exactly, not by a
quadrature whose atoms a discrete-time policy could exploit. The weights are
non-negative and sum to 1, and multilinear interpolation reproduces linear functions:
the chain's expected successor is ``f(x, a)`` exactly (inside the box) and its variance
is the noise's plus at most ``h_j^2 / 4`` of interpolation spread per coordinate, which
vanishes as the grid is refined (Kushner and Dupuis's local consistency; a smooth value
converges at second order, ``tests/test_reference.py``). A successor outside the box is
projected onto it (the coordinates are clipped); the features and the end of an episode
are evaluated at the unclipped successor, by Gauss-Hermite quadrature over the noise of
the coordinates they read. ``p_end(x, a)`` is the quadrature's probability that the
successor ends the episode; that mass goes to one absorbing node with zero features
(the last state, index ``grid.n_nodes``).

The grid may live in linear coordinates ``g = M s`` of the state (``model.coordinates``,
M (d, d) invertible; the identity by default). The dynamics, the features and the end are
evaluated in the state's own coordinates, and only the interpolation is done in g. Why:
interpolation spreads every step's successor, and in the coordinates where a coordinate
of the dynamics moves by whole grid steps (PointBot's resting position ``x + v / (1 -
decay)`` moves by exactly ``force / (1 - decay)``) that spread does not accumulate from
step to step. The state's independent noise becomes correlated in g: the noise of every
state coordinate that M mixes into several grid coordinates is integrated by a
``quadrature``-point Gauss-Hermite rule (the successor's mean and variance are kept), the
rest in closed form as above.

With ``noise_moments`` (``build_chain``; ``ContinuousModel.noise_moments``) the noise is
taken another way, Kushner and Dupuis's moment matching: each grid coordinate's noise
alone (its standard deviation from every state noise that M mixes into it, their
correlation dropped), with weights that keep the successor's mean and match the noise's
variance wherever the grid allows it (``_moment_windows``). Why: the expected hat weights
of a noise much narrower than the spacing h spread the successor by about ``0.8 h
sigma`` a step, first order in h, and along a coordinate that does not decay (PointBot's
resting position) that spread accumulates; matched moments add none where the mean falls
on a node. The price is the mixed noises' correlation: PointBot's position ``z - 5 v``
is spread by the speed's noise once more (about 25 sigma_v^2 at a step), which decays
with the speed. Measured on PointBot it is not the better chain where the speeds are
fine (docs/references.md), so no task uses it by default.

A policy of the chain acts on the continuous state through the same weights: at state s
it draws a node with probability equal to the interpolation weight of ``M s`` and takes
that node's action (``ChainPolicy``), which is the chain's own randomisation, so rolling
it out on the continuous system reproduces the chain's value up to the discretisation
error.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.special import ndtr

from broil._validation import as_finite_array
from broil.io import atomic_write, reading
from broil.mdp import TabularMDP

#: rows of the chain built at once (bounds the memory of the (rows, W^d) products)
CHUNK_ROWS = 65_536
#: the noise is integrated this many standard deviations out (a node beyond weighs < 1e-6)
NOISE_REACH = 4.5
#: interpolation weights below this are dropped (and the row renormalised): they would
#: only fill the transition matrix
WEIGHT_FLOOR = 1e-7


def gauss_hermite(points: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes z (q,) and weights w (q,) (summing to 1) with ``sum_i w_i g(z_i) ~ E g(Z)`` for
    Z ~ N(0, 1), exact for polynomials of degree < 2q; ``ValueError`` when ``points`` < 1."""
    if int(points) < 1:
        raise ValueError(f"points must be at least 1, got {points}")
    z, w = np.polynomial.hermite_e.hermegauss(int(points))
    return z, w / w.sum()


@dataclass(frozen=True)
class Grid:
    """A tensor grid: ``axes[j]`` are the node coordinates (increasing, at least 2) of
    state coordinate j. Nodes are numbered in C order (the last coordinate fastest)."""

    axes: tuple[np.ndarray, ...]

    def __post_init__(self):
        axes = tuple(as_finite_array(a, f"axes[{j}]", ndim=1) for j, a in enumerate(self.axes))
        for j, a in enumerate(axes):
            if a.size < 2 or np.any(np.diff(a) <= 0):
                raise ValueError(f"axes[{j}] must hold at least 2 increasing coordinates")
        object.__setattr__(self, "axes", axes)

    @classmethod
    def regular(cls, lower, upper, counts) -> Grid:
        """Evenly spaced nodes from ``lower`` (d,) to ``upper`` (d,), ``counts[j]`` (>= 2)
        along coordinate j; ``ValueError`` when the shapes differ or a box is empty."""
        lower, upper = np.asarray(lower, float), np.asarray(upper, float)
        counts = np.asarray(counts)
        if not lower.shape == upper.shape == counts.shape or lower.ndim != 1:
            raise ValueError("lower, upper and counts must be 1-D of one length, got shapes "
                             f"{lower.shape}, {upper.shape}, {counts.shape}")
        if np.any(upper <= lower):
            raise ValueError("upper must exceed lower on every coordinate")
        if np.any(counts < 2):
            raise ValueError(f"counts must be at least 2, got {counts.tolist()}")
        return cls(tuple(np.linspace(lo, hi, int(n)) for lo, hi, n in zip(lower, upper,
                                                                         counts, strict=True)))

    @property
    def shape(self) -> tuple[int, ...]:
        """Nodes along each coordinate."""
        return tuple(a.size for a in self.axes)

    @property
    def ndim(self) -> int:
        """The state's dimension d."""
        return len(self.axes)

    @property
    def n_nodes(self) -> int:
        """The number of nodes, prod(shape)."""
        return int(np.prod(self.shape))

    @property
    def lower(self) -> np.ndarray:
        """The box's lower corner (d,)."""
        return np.array([a[0] for a in self.axes])

    @property
    def upper(self) -> np.ndarray:
        """The box's upper corner (d,)."""
        return np.array([a[-1] for a in self.axes])

    def nodes(self, index=None) -> np.ndarray:
        """Coordinates (n, d) of the nodes ``index`` (n,) (default: all, in order)."""
        index = np.arange(self.n_nodes) if index is None else np.asarray(index)
        coords = np.unravel_index(index, self.shape)
        return np.stack([a[c] for a, c in zip(self.axes, coords, strict=True)], axis=-1)

    def _axis_windows(self, j: int, values: np.ndarray, noise: float, moments: bool = False):
        """1-D interpolation of coordinate j: (first node (n,), weights (n, W)) such that
        value v's weight on node first + w is ``weights[:, w]``: the hat weights of v, or
        with ``noise`` > 0 their expectation over v + noise * Z, in closed form; or, with
        ``moments`` and a ``noise`` within the axis' smallest spacing, weights with v's
        mean and, where the grid allows it, exactly its variance (``_moment_windows``)."""
        axis = self.axes[j]
        if moments and 0 < noise <= np.diff(axis).min() and axis.size >= 4:
            return _moment_windows(axis, values, noise)
        if noise == 0:
            v = np.clip(values, axis[0], axis[-1])
            left = np.clip(np.searchsorted(axis, v, side="right") - 1, 0, axis.size - 2)
            frac = (v - axis[left]) / (axis[left + 1] - axis[left])
            return left, np.column_stack([1.0 - frac, frac])
        # nodes beyond NOISE_REACH standard deviations get weights below 1e-6: left out;
        # node k's hat covers (x_k-1, x_k+1): it meets v +- reach from the node before
        # the first one beyond v - reach to the first one at or beyond v + reach
        reach = NOISE_REACH * noise
        first = np.clip(np.searchsorted(axis, values - reach, side="right") - 1, 0,
                        axis.size - 1)
        last = np.clip(np.searchsorted(axis, values + reach, side="left"), 0, axis.size - 1)
        node = first[:, None] + np.arange(int((last - first).max()) + 1)[None, :]
        inside = node <= last[:, None]
        node = np.minimum(node, axis.size - 1)

        def ramp(k):  # E[(V - x_k)^+] for V ~ N(v, noise^2), k clipped to the axis
            d = (values[:, None] - axis[np.clip(k, 0, axis.size - 1)]) / noise
            return noise * np.exp(-0.5 * d * d) / np.sqrt(2 * np.pi) + noise * d * ndtr(d)

        def slope(k):  # (E[(V - x_k)^+] - E[(V - x_k+1)^+]) / (x_k+1 - x_k)
            k = np.clip(k, 0, axis.size - 2)
            return (ramp(k) - ramp(k + 1)) / (axis[k + 1] - axis[k])

        # hat_k = ramp'' written with ramps: (slope(k - 1) - slope(k)); the end nodes take
        # the mass beyond the box (the successor is projected onto it)
        weights = np.where(node == 0, 1.0 - slope(node),
                           np.where(node == axis.size - 1, slope(node - 1),
                                    slope(node - 1) - slope(node)))
        weights = np.where(inside & (weights > WEIGHT_FLOOR), weights, 0.0)
        weights /= weights.sum(axis=1, keepdims=True)
        return first, weights

    def interpolation(self, points, noise=None, moments: bool = False) -> sp.csr_matrix:
        """The interpolation matrix (n, n_nodes) of ``points`` (n, d): row i holds the
        multilinear weights of ``points[i] + noise * Z`` on the nodes, their expectation
        over Z ~ N(0, I) (``noise`` (d,) standard deviations, default none), computed in
        closed form per coordinate; with ``moments``, a coordinate whose noise is within
        its spacing gets weights that match the noise's mean and variance instead
        (``_moment_windows``). Points outside the box are projected onto it. Rows are
        non-negative and sum to 1. ``ValueError`` unless ``points`` is a finite (n, d)
        array."""
        points = as_finite_array(points, "points", ndim=2)
        if points.shape[1] != self.ndim:
            raise ValueError(f"points must have shape (n, {self.ndim}), got {points.shape}")
        noise = np.zeros(self.ndim) if noise is None else np.broadcast_to(
            np.asarray(noise, float), (self.ndim,))
        n = points.shape[0]
        index = np.zeros((n, 1), dtype=np.int64)
        weight = np.ones((n, 1))
        stride = 1
        for j in reversed(range(self.ndim)):  # C order: the last coordinate varies fastest
            first, w = self._axis_windows(j, points[:, j], float(noise[j]), moments)
            node = first[:, None] + np.arange(w.shape[1])[None, :]  # (n, W)
            index = (node[:, :, None] * stride + index[:, None, :]).reshape(n, -1)
            weight = (w[:, :, None] * weight[:, None, :]).reshape(n, -1)
            stride *= self.shape[j]
        keep = weight > 0
        rows = np.repeat(np.arange(n), keep.sum(axis=1))
        return sp.csr_matrix((weight[keep], (rows, index[keep])), shape=(n, self.n_nodes))

    def sample_nodes(self, points, rng: np.random.Generator) -> np.ndarray:
        """One node index (n,) per point (n, d), drawn with the point's interpolation
        weights (each coordinate's lower or upper neighbour independently, which is the
        product of the 1-D weights); points outside the box are projected onto it."""
        points = np.asarray(points, float)
        index = np.zeros(points.shape[0], dtype=np.int64)
        for j, axis in enumerate(self.axes):
            v = np.clip(points[:, j], axis[0], axis[-1])
            left = np.clip(np.searchsorted(axis, v, side="right") - 1, 0, axis.size - 2)
            frac = (v - axis[left]) / (axis[left + 1] - axis[left])
            index = index * axis.size + left + (rng.random(v.size) < frac)
        return index

    def spacing(self) -> np.ndarray:
        """(n_nodes, d): each node's wider gap to its two neighbours along each
        coordinate (the one gap at an end of an axis)."""
        gaps = [np.maximum(np.diff(a, prepend=a[0]), np.diff(a, append=a[-1]))
                for a in self.axes]
        coords = np.unravel_index(np.arange(self.n_nodes), self.shape)
        return np.stack([g[c] for g, c in zip(gaps, coords, strict=True)], axis=-1)


@dataclass(frozen=True, eq=False)
class FiberGrid:
    """A grid refined locally: a tensor ``base`` grid over the coordinates ``base_dims``,
    and at each base node b its own tensor grid over the other coordinates (in order),
    ``fibers[fiber_of[b]]``. The nodes are the pairs (base node b, node of b's fiber),
    numbered base node by base node (``offsets``). Interpolation is the base's
    multilinear weights times, at each base node, the weights on that node's fiber: the
    weights are non-negative, sum to 1 and reproduce linear functions (each factor does),
    so a chain on it keeps the mean successor and adds at most ``h^2 / 4`` of spread per
    coordinate, with h the local spacing. Every fiber spans the same box (what is outside
    is projected onto it).

    Why: a tensor grid can refine a coordinate only everywhere. Here the speeds can be
    refined only at the resting positions a route visits, and only over the speeds it
    has there (``refine``; Munos and Moore's refinement where the policy goes). The base
    may itself be a fiber grid, one axis whose nodes each carry their own axis of the
    second base coordinate (``refine_base``): then the resting positions too are
    refined only where a route meets what their interpolation smooths over."""

    base: Grid | FiberGrid
    base_dims: tuple[int, ...]
    fibers: tuple[Grid, ...]
    fiber_of: np.ndarray  # (base.n_nodes,) indices into fibers

    def __post_init__(self):
        fibers = tuple(self.fibers)
        if not fibers or any(not isinstance(f, Grid) for f in fibers):
            raise ValueError("fibers must be a non-empty sequence of Grids")
        base_dims = tuple(int(j) for j in self.base_dims)
        ndim = self.base.ndim + fibers[0].ndim
        if len(base_dims) != self.base.ndim or sorted(set(base_dims)) != sorted(base_dims) \
                or not all(0 <= j < ndim for j in base_dims):
            raise ValueError(f"base_dims must name {self.base.ndim} distinct coordinates of "
                             f"0..{ndim - 1}, got {base_dims}")
        for f in fibers:
            if f.ndim != fibers[0].ndim or not (np.allclose(f.lower, fibers[0].lower)
                                                and np.allclose(f.upper, fibers[0].upper)):
                raise ValueError("every fiber must span the same box")
        fiber_of = np.asarray(self.fiber_of)
        if fiber_of.shape != (self.base.n_nodes,) or fiber_of.min() < 0 \
                or fiber_of.max() >= len(fibers) or not np.issubdtype(fiber_of.dtype,
                                                                         np.integer):
            raise ValueError(f"fiber_of must hold one fiber index in 0..{len(fibers) - 1} "
                             f"per base node ({self.base.n_nodes})")
        sizes = np.array([f.n_nodes for f in fibers])[fiber_of]
        object.__setattr__(self, "fibers", fibers)
        object.__setattr__(self, "base_dims", base_dims)
        object.__setattr__(self, "fiber_of", fiber_of.astype(np.int64))
        object.__setattr__(self, "fiber_dims",
                           tuple(j for j in range(ndim) if j not in base_dims))
        object.__setattr__(self, "offsets", np.concatenate([[0], np.cumsum(sizes)]))

    @classmethod
    def from_grid(cls, grid: Grid, base_dims) -> FiberGrid:
        """The tensor ``grid`` as a fiber grid over its coordinates ``base_dims`` (the same
        nodes, numbered base node by base node)."""
        base_dims = tuple(int(j) for j in base_dims)
        rest = [j for j in range(grid.ndim) if j not in base_dims]
        return cls(Grid(tuple(grid.axes[j] for j in base_dims)), base_dims,
                   (Grid(tuple(grid.axes[j] for j in rest)),),
                   np.zeros(int(np.prod([grid.axes[j].size for j in base_dims])), np.int64))

    @property
    def ndim(self) -> int:
        """The state's dimension d."""
        return self.base.ndim + self.fibers[0].ndim

    @property
    def n_nodes(self) -> int:
        """The number of nodes (every base node's fiber's)."""
        return int(self.offsets[-1])

    @property
    def lower(self) -> np.ndarray:
        """The box's lower corner (d,)."""
        out = np.empty(self.ndim)
        out[list(self.base_dims)], out[list(self.fiber_dims)] = self.base.lower, \
            self.fibers[0].lower
        return out

    @property
    def upper(self) -> np.ndarray:
        """The box's upper corner (d,)."""
        out = np.empty(self.ndim)
        out[list(self.base_dims)], out[list(self.fiber_dims)] = self.base.upper, \
            self.fibers[0].upper
        return out

    def split(self, index=None) -> tuple[np.ndarray, np.ndarray]:
        """The base node (n,) and the node within its fiber (n,) of the nodes ``index``
        (default: all)."""
        index = np.arange(self.n_nodes) if index is None else np.asarray(index)
        base = np.searchsorted(self.offsets, index, side="right") - 1
        return base, index - self.offsets[base]

    def nodes(self, index=None) -> np.ndarray:
        """Coordinates (n, d) of the nodes ``index`` (n,) (default: all, in order)."""
        base, local = self.split(index)
        out = np.empty((base.size, self.ndim))
        out[:, list(self.base_dims)] = self.base.nodes(base)
        fiber = self.fiber_of[base]
        for k in np.unique(fiber):
            rows = fiber == k
            out[np.ix_(rows, self.fiber_dims)] = self.fibers[k].nodes(local[rows])
        return out

    def interpolation(self, points, noise=None, moments: bool = False) -> sp.csr_matrix:
        """The interpolation matrix (n, n_nodes) of ``points`` (n, d), as
        ``Grid.interpolation`` (in expectation over independent Gaussian ``noise`` (d,),
        or matching its moments): the base's weights times the weights on each base
        node's fiber. ``ValueError`` unless ``points`` is a finite (n, d) array."""
        points = as_finite_array(points, "points", ndim=2)
        if points.shape[1] != self.ndim:
            raise ValueError(f"points must have shape (n, {self.ndim}), got {points.shape}")
        noise = np.zeros(self.ndim) if noise is None else np.broadcast_to(
            np.asarray(noise, float), (self.ndim,))
        base_dims, fiber_dims = list(self.base_dims), list(self.fiber_dims)
        pairs = self.base.interpolation(points[:, base_dims], noise[base_dims],
                                        moments).tocoo()
        fiber = self.fiber_of[pairs.col]
        rows, cols, values = [], [], []
        for k in np.unique(fiber):
            pick = np.flatnonzero(fiber == k)
            # one fiber interpolation per point, shared by the point's base neighbours
            points_k, where = np.unique(pairs.row[pick], return_inverse=True)
            on_fiber = self.fibers[k].interpolation(points[np.ix_(points_k, fiber_dims)],
                                                    noise[fiber_dims], moments)[where]
            per_row = np.diff(on_fiber.indptr)
            rows.append(np.repeat(pairs.row[pick], per_row))
            cols.append(on_fiber.indices + np.repeat(self.offsets[pairs.col[pick]], per_row))
            values.append(on_fiber.data * np.repeat(pairs.data[pick], per_row))
        return sp.csr_matrix((np.concatenate(values), (np.concatenate(rows),
                                                       np.concatenate(cols))),
                             shape=(points.shape[0], self.n_nodes))

    def sample_nodes(self, points, rng: np.random.Generator) -> np.ndarray:
        """One node index (n,) per point (n, d), drawn with its interpolation weights (a
        base node by the base's, then a node of that base node's fiber by the fiber's)."""
        points = np.asarray(points, float)
        base = self.base.sample_nodes(points[:, list(self.base_dims)], rng)
        out = self.offsets[base].copy()
        fiber = self.fiber_of[base]
        for k in np.unique(fiber):
            rows = np.flatnonzero(fiber == k)
            out[rows] += self.fibers[k].sample_nodes(
                points[np.ix_(rows, self.fiber_dims)], rng)
        return out

    def refine(self, occupancy, threshold: float, margin: int = 2) -> FiberGrid:
        """This grid with finer fibers where ``occupancy`` (n_nodes,) is: at every base
        node whose fiber, or a base neighbour's (the 3^b block around it), holds a node
        of occupancy above ``threshold``, each fiber axis's spacing is halved over the
        span of such nodes' coordinates widened by ``margin`` of its spacings on each
        side. Other base nodes keep their fiber. ``ValueError`` when the occupancy does
        not fit the grid or ``threshold`` is not positive."""
        visited = visited_nodes(self, occupancy, threshold)
        base, _ = self.split(visited)
        coords = self.nodes(visited)[:, list(self.fiber_dims)]
        n_fiber_dims = len(self.fiber_dims)
        low = np.full((self.base.n_nodes, n_fiber_dims), np.inf)
        high = np.full((self.base.n_nodes, n_fiber_dims), -np.inf)
        np.minimum.at(low, base, coords)
        np.maximum.at(high, base, coords)
        # spread each visited base node's span to its base neighbours, one coordinate
        # after the other (on a tensor base, the 3^b block around it)
        for rows, cols in _neighbour_pairs(self.base):
            spread_low, spread_high = low.copy(), high.copy()
            np.minimum.at(spread_low, rows, low[cols])
            np.maximum.at(spread_high, rows, high[cols])
            low, high = spread_low, spread_high
        fibers, index, fiber_of = list(self.fibers), {}, self.fiber_of.copy()
        for b in np.flatnonzero(np.isfinite(low[:, 0])):
            old = self.fibers[self.fiber_of[b]]
            axes = tuple(_halve(axis, low[b, j], high[b, j], margin)
                         for j, axis in enumerate(old.axes))
            key = tuple(a.tobytes() for a in axes)
            if key not in index:
                index[key] = len(fibers)
                fibers.append(Grid(axes))
            fiber_of[b] = index[key]
        used, fiber_of = np.unique(fiber_of, return_inverse=True)
        return FiberGrid(self.base, self.base_dims, tuple(fibers[k] for k in used),
                         fiber_of.astype(np.int64))


    def spacing(self) -> np.ndarray:
        """(n_nodes, d): each node's wider gap to its neighbours along each coordinate
        (its base node's along the base coordinates, its fiber's along the others)."""
        base, local = self.split()
        out = np.empty((self.n_nodes, self.ndim))
        out[:, list(self.base_dims)] = self.base.spacing()[base]
        fiber = self.fiber_of[base]
        for k in np.unique(fiber):
            rows = fiber == k
            out[np.ix_(rows, self.fiber_dims)] = self.fibers[k].spacing()[local[rows]]
        return out

    def refine_base(self, marked, margin: int = 1) -> FiberGrid:
        """This grid with its base refined around the base nodes ``marked`` (indices):
        Munos and Moore's refinement where the policy meets what the interpolation
        smooths over. The base (2 coordinates; a tensor grid is taken as one fiber per
        node of its first axis) becomes a fiber grid over its first coordinate: that axis
        has its intervals within ``margin`` of a marked node's coordinate halved, and
        each of its nodes a fiber over the second coordinate with the intervals within
        ``margin`` of the marked nodes of its own and the neighbouring old columns
        halved (a new column takes the union of its two neighbours'). A base node that
        was one keeps its fiber; a new one takes the union of the fibers of the old base
        nodes that interpolate it. ``ValueError`` for a base of another dimension or a
        marked index that is not a base node."""
        marked = np.unique(np.asarray(marked, np.int64))
        if self.base.ndim != 2:
            raise ValueError(f"refine_base needs a 2-coordinate base, got {self.base.ndim}")
        if marked.size and (marked.min() < 0 or marked.max() >= self.base.n_nodes):
            raise ValueError(f"marked must index base nodes 0..{self.base.n_nodes - 1}")
        nested = self.base if isinstance(self.base, FiberGrid) \
            else FiberGrid.from_grid(self.base, (0,))
        if nested.base.ndim != 1 or nested.fibers[0].ndim != 1:
            raise ValueError("refine_base needs a base of one axis and fibers of one")
        outer = nested.base.axes[0]
        column, _ = nested.split()
        marked_xy = nested.nodes(marked)  # (m, 2)
        new_outer = _halve_at(outer, marked_xy[:, 0], margin)
        refined = []  # each old column's fiber axis, halved near the marked nodes
        for i in range(outer.size):
            near = np.abs(column[marked] - i) <= 1
            refined.append(_halve_at(nested.fibers[nested.fiber_of[i]].axes[0],
                                     marked_xy[near, 1], margin))
        inner = []
        for x in new_outer:
            i = int(np.searchsorted(outer, x))
            inner.append(refined[i] if i < outer.size and outer[i] == x
                         else np.union1d(refined[i - 1], refined[i]))
        keys = {}
        for axis in inner:
            keys.setdefault(axis.tobytes(), len(keys))
        new_base = FiberGrid(Grid((new_outer,)), (0,),
                             tuple(Grid((np.frombuffer(k),)) for k in keys),
                             np.array([keys[a.tobytes()] for a in inner], np.int64))
        # each new base node's fiber: its own if it was a node, else the union of those
        # of the old base nodes that interpolate it
        # (the new base numbers its nodes column by column, as a tensor base does)
        weights = self.base.interpolation(new_base.nodes()).tocsr()
        fibers, index, fiber_of = [], {}, np.empty(new_base.n_nodes, np.int64)
        for b in range(new_base.n_nodes):
            old = weights.indices[weights.indptr[b]:weights.indptr[b + 1]]
            here = [self.fibers[self.fiber_of[o]] for o in old]
            axes = tuple(functools.reduce(np.union1d, per_axis)
                         for per_axis in zip(*(f.axes for f in here), strict=True))
            key = tuple(a.tobytes() for a in axes)
            if key not in index:
                index[key] = len(fibers)
                fibers.append(Grid(tuple(axes)))
            fiber_of[b] = index[key]
        return FiberGrid(new_base, self.base_dims, tuple(fibers), fiber_of)


def visited_nodes(grid, occupancy, threshold: float) -> np.ndarray:
    """The indices of ``grid``'s nodes whose ``occupancy`` (n_nodes,) is above
    ``threshold``; ``ValueError`` when the occupancy does not fit the grid or
    ``threshold`` is not positive."""
    occupancy = as_finite_array(occupancy, "occupancy", ndim=1)
    if occupancy.size != grid.n_nodes:
        raise ValueError(f"occupancy must have one entry per node ({grid.n_nodes}), got "
                         f"{occupancy.size}")
    if not threshold > 0:
        raise ValueError(f"threshold must be positive, got {threshold}")
    return np.flatnonzero(occupancy > threshold)


def jump_nodes(model, grid: FiberGrid, occupancy, threshold: float, features) -> np.ndarray:
    """The base nodes (indices) where a route meets a jump that the base's interpolation
    smooths over: those holding a node of ``occupancy`` (n_nodes,) above ``threshold``
    whose ``features`` (indices into ``model.features``) or end (``model.ends``) differ
    from those one base spacing away along a base coordinate (what ``refine_base``
    refines around). ``ValueError`` when the occupancy does not fit the grid or
    ``threshold`` is not positive."""
    visited = visited_nodes(grid, occupancy, threshold)
    base, _ = grid.split(visited)
    points = grid.nodes(visited)
    spacing = grid.spacing()[visited]
    from_grid = np.linalg.inv(grid_coordinates(model, grid.ndim))
    features = list(features)

    def marks(at):  # the jumping features and the end at grid coordinates ``at``
        states = at @ from_grid.T
        return np.column_stack([model.features(states)[:, features], model.ends(states)])

    here = marks(points)
    jumps = np.zeros(visited.size, bool)
    for j in grid.base_dims:
        for sign in (-1.0, 1.0):
            shifted = points.copy()
            shifted[:, j] += sign * spacing[:, j]
            jumps |= np.any(np.abs(marks(shifted) - here) > 1e-9, axis=1)
    return np.unique(base[jumps])


def _moment_windows(axis: np.ndarray, values: np.ndarray, noise: float):
    """Weights on 4 nodes of ``axis`` (first node (n,), weights (n, 4)) for v + noise Z
    that keep v's mean and match its variance ``noise^2`` where the grid allows it:
    (1 - 2 eps) hat(v) + eps (hat(v - h) + hat(v + h)), h the spacing at v, whose
    variance is d (1 - d) h^2 + 2 eps h^2 (d: v's fraction of its cell), with eps >= 0 the
    variance left to match. Kushner and Dupuis's locally consistent chain: the noise's
    first two moments, and no more spread than the grid forces (the hat weights of v
    alone, when ``noise^2`` < d (1 - d) h^2). The expected hat weights instead spread a
    noise much narrower than h by about 0.8 h noise, first order in h. Beyond the box
    the weights are projected onto its end nodes."""
    v = np.clip(values, axis[0], axis[-1])
    left = np.clip(np.searchsorted(axis, v, side="right") - 1, 0, axis.size - 2)
    h = axis[left + 1] - axis[left]
    d = (v - axis[left]) / h
    eps = np.clip((noise * noise - d * (1.0 - d) * h * h) / (2.0 * h * h), 0.0, 0.5)
    # nodes left - 1 .. left + 2; the weights of hat(v - h), hat(v), hat(v + h) on them
    # (a spacing that changes at v's neighbours changes only the variance, not the mean)
    targets = left[:, None] + np.arange(-1, 3)[None, :]
    weights = np.column_stack([eps * (1 - d), eps * d + (1 - 2 * eps) * (1 - d),
                               (1 - 2 * eps) * d + eps * (1 - d), eps * d])
    first = np.clip(left - 1, 0, axis.size - 4)
    slot = np.clip(targets, 0, axis.size - 1) - first[:, None]
    out = np.zeros_like(weights)
    np.add.at(out, (np.repeat(np.arange(v.size), 4), slot.ravel()), weights.ravel())
    return first, out


def _neighbour_pairs(grid) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per coordinate j of ``grid`` (a ``Grid`` or ``FiberGrid``), the pairs (rows,
    cols) of nodes next to each other along j: the nodes that interpolate a point a
    hair beyond each node, on either side (on a tensor grid, the node before and after;
    on a fiber grid, across to the neighbouring base node's fiber, the fiber nodes that
    bracket the node's coordinates)."""
    nodes = grid.nodes()
    hair = 1e-6 * grid.spacing().min(axis=0)
    out = []
    for j in range(grid.ndim):
        pairs = []
        for sign in (-1.0, 1.0):
            shifted = nodes.copy()
            shifted[:, j] += sign * hair[j]
            weights = grid.interpolation(np.clip(shifted, grid.lower, grid.upper)).tocoo()
            pairs.append((weights.row, weights.col))
        out.append(tuple(np.concatenate(p) for p in zip(*pairs, strict=True)))
    return out


def _halve_at(axis: np.ndarray, coords: np.ndarray, margin: int) -> np.ndarray:
    """``axis`` with a midpoint in every interval within ``margin`` intervals of one of
    ``coords`` (an interval holding a coordinate, or the two beside a node, and
    ``margin`` - 1 more on each side)."""
    coords = np.asarray(coords, float)
    if coords.size == 0:
        return axis
    first = np.maximum(np.searchsorted(axis, coords, side="left") - margin, 0)
    last = np.minimum(np.searchsorted(axis, coords, side="right") - 1 + margin,
                      axis.size - 1)
    halve = np.zeros(axis.size, int)  # +1 where a run of halved intervals starts, -1 past
    np.add.at(halve, first, 1)
    np.add.at(halve, last, -1)
    intervals = np.flatnonzero(np.cumsum(halve)[:-1] > 0)
    return np.sort(np.concatenate([axis, 0.5 * (axis[intervals] + axis[intervals + 1])]))


def _halve(axis: np.ndarray, low: float, high: float, margin: int) -> np.ndarray:
    """``axis`` with a midpoint in every interval that meets [low, high] widened by
    ``margin`` intervals on each side."""
    first = max(int(np.searchsorted(axis, low, side="right")) - 1 - margin, 0)
    last = min(int(np.searchsorted(axis, high, side="left")) + margin, axis.size - 1)
    midpoints = 0.5 * (axis[first:last] + axis[first + 1:last + 1])
    return np.sort(np.concatenate([axis, midpoints]))


def grid_arrays(grid) -> dict:
    """A ``Grid`` or ``FiberGrid`` as named arrays (to save; ``grid_from_arrays`` reads
    them back)."""
    if isinstance(grid, Grid):
        return {f"axis{j}": axis for j, axis in enumerate(grid.axes)}
    fiber_axes = [axis for fiber in grid.fibers for axis in fiber.axes]
    # a base that is itself refined (``FiberGrid.refine_base``) under "base."
    base = {f"{NESTED}{k}": v for k, v in grid_arrays(grid.base).items()} \
        if isinstance(grid.base, FiberGrid) else {f"axis{j}": axis for j, axis in
                                                  enumerate(grid.base.axes)}
    return {**base,
            "base_dims": np.array(grid.base_dims), "fiber_of": grid.fiber_of,
            "fiber_axes": np.concatenate(fiber_axes),
            "fiber_axis_sizes": np.array([a.size for a in fiber_axes]).reshape(
                len(grid.fibers), -1)}


#: the arrays ``grid_arrays`` writes for a FiberGrid beyond the base's axes
FIBER_ARRAYS = ("base_dims", "fiber_of", "fiber_axes", "fiber_axis_sizes")
#: the prefix of a refined base's arrays
NESTED = "base."
#: every array a grid of a 2-coordinate base may have beyond ``axis0``
GRID_ARRAYS = (*FIBER_ARRAYS, *(f"{NESTED}{k}" for k in ("axis0", *FIBER_ARRAYS)))


def grid_from_arrays(arrays: dict, ndim: int):
    """The grid ``grid_arrays`` wrote (``ndim`` the state's dimension): a ``FiberGrid``
    when the fiber arrays are there, else a ``Grid``; ``ValueError`` (from the grids)
    when they do not fit together."""
    fibered = "fiber_of" in arrays
    base_dims = tuple(int(j) for j in arrays["base_dims"]) if "base_dims" in arrays else ()
    nested = {k[len(NESTED):]: v for k, v in arrays.items() if k.startswith(NESTED)}
    needed = [] if nested else [f"axis{j}" for j in range(len(base_dims) if fibered
                                                          else ndim)]
    missing = [k for k in needed + (list(FIBER_ARRAYS) if fibered else []) if k not in arrays]
    if missing:
        raise ValueError(f"the grid has no array named {', '.join(missing)}")
    if not fibered:
        return Grid(tuple(arrays[k] for k in needed))
    sizes = np.asarray(arrays["fiber_axis_sizes"], np.int64)
    if sizes.ndim != 2 or sizes.sum() != np.asarray(arrays["fiber_axes"]).size:
        raise ValueError("fiber_axis_sizes does not fit fiber_axes")
    axes = np.split(np.asarray(arrays["fiber_axes"], float), np.cumsum(sizes.ravel())[:-1])
    fibers = tuple(Grid(tuple(axes[i * sizes.shape[1]:(i + 1) * sizes.shape[1]]))
                   for i in range(sizes.shape[0]))
    base = grid_from_arrays(nested, len(base_dims)) if nested \
        else Grid(tuple(arrays[k] for k in needed))
    return FiberGrid(base, base_dims, fibers, np.asarray(arrays["fiber_of"], np.int64))


def save_grids(path, grids: dict) -> Path:
    """An archive of grids, {resolution (int): Grid or FiberGrid} (``grid_arrays``, each
    under ``r<resolution>/``), compressed and written atomically."""
    arrays = {f"r{int(r)}/{k}": v for r, grid in grids.items()
              for k, v in grid_arrays(grid).items()}
    return atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays), ".npz")


def read_grids(path, ndim: int = 4) -> dict:
    """The archive ``save_grids`` wrote, {resolution: grid} (``ndim`` the state's
    dimension); ``ValueError`` naming the file when it is missing or damaged."""
    with reading(path, "the grids archive", fix="rerun paper_figures/reference_convergence.py "
                 "to write it"), np.load(path) as archive:
        if isinstance(archive, np.ndarray):
            raise ValueError("it holds a single .npy array, not an .npz archive")
        out = {}
        for name in archive.files:
            head, _, key = name.partition("/")
            if not (head[:1] == "r" and head[1:].isdigit() and key):
                raise ValueError(f"it holds an array {name!r}, not r<resolution>/<name>")
            out.setdefault(int(head[1:]), {})[key] = archive[name]
        return {r: grid_from_arrays(arrays, ndim) for r, arrays in sorted(out.items())}


@dataclass(frozen=True)
class Chain:
    """An approximating chain: ``mdp`` (S = grid.n_nodes + 1 states, the last absorbing;
    A = len(actions)), its ``grid``, the continuous ``actions`` (A, action_dim) and the
    grid's ``coordinates`` M (d, d) (a node g is the state ``M^-1 g``)."""

    mdp: TabularMDP
    grid: Grid
    actions: np.ndarray
    coordinates: np.ndarray

    @property
    def absorbing(self) -> int:
        """The index of the absorbing state (the episode has ended)."""
        return self.grid.n_nodes


def build_chain(model, grid: Grid, actions, gamma: float, quadrature: int = 3,
                noise_moments: bool = False) -> Chain:
    """The approximating chain of ``model`` on ``grid`` for the finite ``actions``
    (A, action_dim), discount ``gamma``; with ``noise_moments`` each grid coordinate's
    noise is taken alone with its moments matched (the module docstring).

    ``model`` provides ``step_mean(states (n, d), action (action_dim,)) -> (n, d)`` (the
    noise-free successor), ``noise`` (d,) (standard deviations), ``features(states (n, d))
    -> (n, k)`` and ``ends(states (n, d)) -> (n,)`` 0 or 1 (both at the successor; they
    read only the coordinates ``reward_dims``, over whose noise they are averaged by a
    ``quadrature``-point Gauss-Hermite rule per coordinate), and ``initial_points``
    (n0, d) with ``initial_weights`` (n0,), a quadrature of the start distribution,
    all in the state's coordinates; optionally ``coordinates`` M (d, d), the grid's (the
    grid's nodes are ``M s``). Features of step (x, a) are their expectation at the
    successor. ``ValueError`` when ``actions`` is not a finite 2-D array (and from
    ``TabularMDP`` when the model's pieces do not fit together, and from
    ``grid_coordinates``).
    """
    actions = as_finite_array(actions, "actions", ndim=2)
    noise = np.broadcast_to(np.asarray(model.noise, float), (grid.ndim,))
    n, n_actions = grid.n_nodes, actions.shape[0]
    dims = tuple(model.reward_dims)
    to_grid = grid_coordinates(model, grid.ndim)
    from_grid = np.linalg.inv(to_grid)
    if noise_moments:  # each grid coordinate's noise alone, its moments matched
        noise_offsets, noise_weights = np.zeros((1, noise.size)), np.ones(1)
        residual_noise = np.sqrt(np.square(to_grid) @ np.square(noise))
    else:
        noise_offsets, noise_weights, residual_noise = _grid_noise(to_grid, noise,
                                                                   quadrature)
    # quadrature over the coordinates the features and the end read
    if np.any(noise[list(dims)] > 0):
        z, w = gauss_hermite(quadrature)
        grids = np.meshgrid(*([z] * len(dims)), indexing="ij")
        offsets = np.stack([g.ravel() for g in grids], axis=-1) * noise[list(dims)]
        offset_weights = np.prod(np.meshgrid(*([w] * len(dims)), indexing="ij"), axis=0).ravel()
    else:
        offsets, offset_weights = np.zeros((1, len(dims))), np.ones(1)
    chunks, features = [], None
    for start in range(0, n, CHUNK_ROWS):
        nodes = grid.nodes(np.arange(start, min(n, start + CHUNK_ROWS))) @ from_grid.T
        per_action = []
        for a in range(n_actions):
            mean = model.step_mean(nodes, actions[a])
            phi, ends = 0.0, 0.0
            for offset, weight in zip(offsets, offset_weights, strict=True):
                successor = mean.copy()
                successor[:, dims] += offset
                phi = phi + weight * model.features(successor)
                ends = ends + weight * model.ends(successor)
            if features is None:
                features = np.zeros((n + 1, n_actions, phi.shape[1]))
            features[start:start + nodes.shape[0], a] = phi
            move = sum(weight * grid.interpolation((mean + offset) @ to_grid.T, residual_noise,
                                                   noise_moments)
                       for offset, weight in zip(noise_offsets, noise_weights, strict=True))
            move = sp.csr_matrix(move.multiply((1.0 - ends)[:, None]))
            per_action.append(sp.hstack([move, sp.csr_matrix(ends[:, None])]))
        # rows a * rows + s within the chunk, reordered to s * A + a (TabularMDP's order)
        rows = nodes.shape[0]
        order = (np.arange(n_actions)[None, :] * rows + np.arange(rows)[:, None]).ravel()
        chunks.append(sp.vstack(per_action).tocsr()[order])
    # the absorbing state loops under every action
    chunks.append(sp.csr_matrix((np.ones(n_actions), (np.arange(n_actions),
                                                      np.full(n_actions, n))),
                                shape=(n_actions, n + 1)))
    transitions = sp.vstack(chunks).tocsr()
    initial_points = as_finite_array(model.initial_points, "initial_points", ndim=2)
    initial_weights = np.asarray(model.initial_weights, float)
    initial = np.append(grid.interpolation(initial_points @ to_grid.T).T @ initial_weights,
                        0.0)
    mdp = TabularMDP(transitions, initial / initial.sum(), gamma, features,
                     n_actions=n_actions)
    return Chain(mdp=mdp, grid=grid, actions=actions, coordinates=to_grid)


def grid_coordinates(model, ndim: int) -> np.ndarray:
    """The model's ``coordinates`` M (d, d), the grid's coordinates ``g = M s`` of a state
    s (the identity when the model has none); ``ValueError`` unless M is a finite,
    invertible (d, d) matrix."""
    matrix = getattr(model, "coordinates", None)
    if matrix is None:
        return np.eye(ndim)
    matrix = as_finite_array(matrix, "coordinates", ndim=2)
    if matrix.shape != (ndim, ndim) or abs(np.linalg.det(matrix)) < 1e-12:
        raise ValueError(f"coordinates must be an invertible ({ndim}, {ndim}) matrix, got "
                         f"shape {matrix.shape}")
    return matrix


def _grid_noise(to_grid: np.ndarray, noise: np.ndarray, quadrature: int):
    """The state's independent noise (d,) seen in grid coordinates: quadrature atoms
    (offsets (q^m, d) in the state's coordinates, weights (q^m,)) over the m noises that
    ``to_grid`` mixes into more than one grid coordinate, and the residual standard
    deviation (d,) of each grid coordinate, independent, from the noises it alone reads."""
    mixed = [j for j in range(noise.size)
             if noise[j] > 0 and np.count_nonzero(to_grid[:, j]) > 1]
    residual = np.sqrt(np.square(np.delete(to_grid, mixed, axis=1))
                       @ np.square(np.delete(noise, mixed)))
    if not mixed:
        return np.zeros((1, noise.size)), np.ones(1), residual
    z, w = gauss_hermite(quadrature)
    points = np.meshgrid(*([z] * len(mixed)), indexing="ij")
    offsets = np.zeros((z.size ** len(mixed), noise.size))
    offsets[:, mixed] = np.stack([p.ravel() for p in points], axis=-1) * noise[mixed]
    weights = np.prod(np.meshgrid(*([w] * len(mixed)), indexing="ij"), axis=0).ravel()
    return offsets, weights, residual


@dataclass(frozen=True)
class ChainPolicy:
    """A mixture of deterministic chain policies acting on the continuous state.

    ``tables`` (C, n_nodes) are the deterministic policies' action indices, ``mixture``
    (C,) their probabilities: an episode draws one policy at its start (the mixture's
    feature expectations are the mixture of theirs, which is all BROIL's objective reads),
    and each step draws a node with the interpolation weights of the state (of ``M s`` when
    the grid has ``coordinates`` M) and takes that policy's action there,
    ``actions[table[node]]`` (action_dim,).
    """

    grid: Grid
    actions: np.ndarray  # (A, action_dim)
    tables: np.ndarray  # (C, n_nodes) action indices
    mixture: np.ndarray  # (C,)
    coordinates: np.ndarray | None = None  # (d, d): the grid's coordinates M s; None: s

    def start(self, episodes: int, rng: np.random.Generator) -> np.ndarray:
        """The policy each of ``episodes`` episodes follows, (episodes,) indices into
        ``tables``."""
        return rng.choice(len(self.mixture), size=int(episodes), p=self.mixture)

    def act(self, states, which: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Actions (n, action_dim) for continuous ``states`` (n, d) under the policies
        ``which`` (n,)."""
        states = np.asarray(states, float)
        if self.coordinates is not None:
            states = states @ np.asarray(self.coordinates).T
        nodes = self.grid.sample_nodes(states, rng)
        return self.actions[self.tables[which, nodes]]
