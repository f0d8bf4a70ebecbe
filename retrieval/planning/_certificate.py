"""Certified infeasibility: a proof that no path exists, the only ground for "too narrow".

Idea
----
Whatever its orientation, the robot (a centrally symmetric convex body) contains the ball of
radius ``r = inscribed_radius(robot)`` about its centre. Any collision-free motion of the robot
inside the workspace therefore moves the centre of that ball along a path in ::

    F = {p in [lower + r, upper - r] : dist(p, O_i) > r for every obstacle i}.

If the start and goal positions lie in different connected components of ``F``, no motion
exists: for the real robot, in any orientation, for any planner. :func:`infeasibility_certificate`
proves exactly that, or gives up (``None``); it never guesses.

Method
------
An adaptive grid (a quadtree / octree below a root grid of at most 16 cells along the longest
axis) tiles the shrunk box ``[lower + r, upper - r]`` exactly. A closed cell with centre ``c``,
half-extents ``e`` and half-diagonal ``hd = |e|`` is

* BLOCKED when one obstacle has ``dist(c, O_i) + hd <= r - margin`` (by the triangle inequality
  every point ``q`` of the cell has ``dist(q, O_i) <= |q - c| + dist(c, O_i) < r``), or when all
  ``2^d`` corners have ``dist <= r - margin`` to one obstacle (``{x : dist(x, O_i) <= r - margin}``
  is convex, so it then holds the whole box). Either way the closed cell holds no point of ``F``;
* FREE when for every obstacle ``dist(c, O_i) - hd > r + margin``, or a supporting hyperplane
  ``u`` of the obstacle has ``u . c - h_i(u) - sum_k |u_k| e_k > r + margin`` (the hyperplane
  separates the whole box by more than ``r``): the cell lies inside ``F``;
* UNKNOWN otherwise. FREE and UNKNOWN cells are "maybe free".

Distances are bracketed, never estimated: a point of the obstacle gives an upper bound and a
supporting hyperplane (the closed-form support function) a lower bound; exact GJK
(:func:`retrieval.geometry.distances`, itself a certified bracket) runs only on the cell-obstacle
pairs those cheap bounds leave undecided. ``margin`` (1e-9 of the scene scale) absorbs
floating-point round-off. Obstacles are matched to cells through their exact bounding boxes on
the root grid and inherited parent to child, so no (cells x obstacles) array is ever formed.

Refinement (halving) applies to the UNKNOWN cells of the start's component that may hold points
of an obstacle they are wide enough to span (so that no maybe-free cell joins the two sides of a
thin obstacle), that lie near two or more blockers (obstacles within ``r + hd``, walls within
``3 hd``: a passage is always between two, so this is what proves separations), that lie on the
start-goal chain of maybe-free cells with the fewest UNKNOWN ones (this is what proves that the
ball passes) or that hold the start or goal; never below ``hd = r / 256``. Sibling groups that
all come out BLOCKED (FREE) merge back into their parent. Which cells get refined affects only
how often a proof is found, never whether a proof is right. After each round of refinement the
leaves are labelled; the search stops with a certificate (different labels), with ``None`` when
start and goal are joined by FREE cells (the ball provably passes, so no finer grid can help),
or with ``None`` when the cell budget (``max_cells``), the time limit or the refinable cells run
out.

Soundness (why 8-/26-connectivity)
----------------------------------
Two leaves are adjacent when their CLOSED cells share a point: an edge, a face or only a
corner. (In a nested grid: one of the ``3^d - 1`` same-level neighbours of the finer leaf lies in
the coarser one.) Let ``g`` be a path in ``F`` from start to goal. It meets no blocked cell, not
even its boundary, because a closed blocked cell holds no point of ``F``. The maybe-free cells it
meets are finitely many closed sets covering the connected set ``g``; were they split into two
groups with no intersecting pair, the two unions would be disjoint closed sets covering ``g``,
both met by it, contradicting connectedness. So the start and goal cells are joined by a chain of
pairwise intersecting maybe-free cells and get one label. Face connectivity alone would be
unsound: ``g`` can pass from a cell to its diagonal neighbour through their common corner,
squeezing between two blocked cells. Contrapositive: different labels, no path in ``F``, no robot
motion. The argument holds for any finite tiling by closed boxes, whatever the refinement.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from retrieval.errors import ValidationError
from retrieval.geometry import SQArray, distances, gauge_local, pairwise_distances, support_local

__all__ = [
    "DEFAULT_MAX_CELLS",
    "InfeasibilityCertificate",
    "inscribed_radius",
    "infeasibility_certificate",
]

#: Default cell budget (cells evaluated over all levels) by dimension.
DEFAULT_MAX_CELLS = {2: 2_000_000, 3: 250_000}

_BLOCKED, _FREE, _UNKNOWN = 0, 1, 2
# Root cells along the longest axis: coarse enough that empty space costs nothing, fine enough
# that the root pair list (cells x nearby obstacles) stays small.
_ROOT_CELLS = 16
# Pairs per batch of distance bounds / GJK (memory stays a few tens of MB in 3D).
_CHUNK = 1 << 16
# Closed forms are evaluated in floating point: shrink by a few hundred ulps to stay below.
_ROUND_DOWN = 1e-13
_AXES = "xyz"
# Resolution floor, relative to r: cells are not refined below hd = r * _MIN_HD. Junction
# points of overlapping grown obstacles stay UNKNOWN at every resolution; the floor stops
# refining them (gaps within a fraction of a percent of 2 r are too tight to call).
_MIN_HD = 1.0 / 256.0
# Passage cells (near two blockers) refined per round at least, when the budget allows.
_ROUND_CELLS = 20000


# -- inscribed radius ------------------------------------------------------------------------
def _inscribed_2d(a, b, eps):
    """``min_{|u| = 1} ||(a u1, b u2)||_q`` with ``q = 2 / (2 - eps)``, exact (see below)."""
    m, big = min(a, b), max(a, b)
    if eps <= 1.0:
        # q <= 2: the lq norm is at least the l2 norm, and u along the short axis attains m.
        return m
    # q > 2: the axes are local maxima and the unique interior critical point the minimum,
    # which simplifies to m * (1 + rho^(2/(eps-1)))^((1-eps)/2) with rho = m / big <= 1
    # (at eps = 2, the diamond: m big / sqrt(m^2 + big^2)). rho**k underflowing to 0 is fine.
    rho = m / big
    t = rho ** (2.0 / (eps - 1.0))
    return m * (1.0 + t) ** (0.5 * (1.0 - eps)) * (1.0 - _ROUND_DOWN)


def inscribed_radius(shape):
    """Certified lower bound on the radius of the largest centred ball inside the shape.

    The shape is centrally symmetric and convex, so the largest ball about its centre has
    radius ``min_{|u|=1} h(u)``, ``h`` the support function; the ball is rotation invariant, so
    the bound holds in every orientation. Computed ANALYTICALLY (closed form, no sampling):

    * 2D, ``h(u) = ||(a u1, b u2)||_q`` with ``q = 2 / (2 - eps)``: for ``eps <= 1`` the shortest
      semi-axis exactly; for ``1 < eps <= 2`` (diamond-like) ``m (1 + rho^(2/(eps-1)))^((1-eps)/2)``
      with ``m`` the shortest semi-axis and ``rho = m / longest``, from the one interior
      critical point (the axes are local maxima when ``q > 2``); ``eps = 2`` gives the diamond's
      ``ab / sqrt(a^2 + b^2)``.
    * 3D, ``h = ||(||(a1 u1, a2 u2)||_q2, a3 u3)||_q1``: the outer norm increases with the inner
      one, so the minimum nests: ``r2(r2(a1, a2, eps2), a3, eps1)``; with both exponents
      ``<= 1`` it is the shortest semi-axis.

    Values with ``eps > 1`` are rounded down by a relative ``1e-13`` so that floating-point
    error never lifts the result above the true value (for ``eps <= 1`` it is exact).

    Parameters
    ----------
    shape : Superellipse or Superquadric
        Exponents in ``(0, 2]``.

    Returns
    -------
    float
    """
    dim = getattr(shape, "dim", None)
    if dim not in (2, 3) or not hasattr(shape, "axes") or not hasattr(shape, "eps_array"):
        raise ValidationError("shape", shape, "expected a Superellipse or Superquadric")
    ax = np.asarray(shape.axes, float)
    ep = np.asarray(shape.eps_array, float)
    if ax.shape != (dim,) or not np.all(np.isfinite(ax)) or np.any(ax <= 0):
        raise ValidationError("shape.axes", shape.axes, "semi-axes must be finite and > 0")
    if ep.shape != (2,) or not np.all((ep > 0) & (ep <= 2)):
        raise ValidationError("shape.eps", shape.eps_array, "exponents must lie in (0, 2]")
    if dim == 2:
        return float(_inscribed_2d(ax[0], ax[1], ep[0]))
    inner = _inscribed_2d(ax[0], ax[1], ep[1])
    return float(_inscribed_2d(inner, ax[2], ep[0]))


# -- the certificate -------------------------------------------------------------------------
@dataclass(frozen=True)
class InfeasibilityCertificate:
    """A proof that the start and goal positions are in different free components.

    Attributes
    ----------
    radius : float
        Inscribed radius of the robot used (metres).
    resolution : float
        Finest cell size of the grid that separated them (metres, longest axis).
    obstacles : tuple of int
        Obstacles whose blocked cells bound the enclosed region and separate it from the rest.
    walls : tuple of str
        Workspace walls (``"x-"``, ``"y+"``, ...) the enclosed region touches.
    side : str
        ``"start"`` or ``"goal"``: whose region (the smaller one) is enclosed.
    message : str
        One human-readable line with the numbers.
    gaps : tuple of (str, str, float)
        Gaps narrower than ``2 * radius`` between the bounding obstacles and walls (labels such
        as ``"obstacle 3"``, ``"wall y+"``; widths in metres), widest first.
    cells : int
        Cells evaluated over all levels.
    """

    radius: float
    resolution: float
    obstacles: tuple
    walls: tuple
    side: str
    message: str
    gaps: tuple = ()
    cells: int = 0

    def to_dict(self):
        """JSON-ready mapping of every field."""
        return {
            "radius": float(self.radius),
            "resolution": float(self.resolution),
            "obstacles": [int(i) for i in self.obstacles],
            "walls": [str(w) for w in self.walls],
            "side": self.side,
            "message": self.message,
            "gaps": [{"between": [a, b], "width": float(w)} for a, b, w in self.gaps],
            "cells": int(self.cells),
        }


def _fmt_len(v, big):
    """A length in mm for shelf-scale scenes, in m for room-scale ones."""
    return f"{v:.3f} m" if big else f"{v * 1e3:.1f} mm"


# -- cheap certified distance bounds ------------------------------------------------------------
def _normals_local(y, ax, eps):
    """Gauge gradients (outward normals, not unit) at local points ``y``; shape (n, d)."""
    s = y / ax
    n = gauge_local(s, eps)
    n = np.where(n > 0, n, 1.0)
    p1 = 2.0 / eps[:, 0]
    if y.shape[1] == 2:
        g = np.sign(s) * (np.abs(s) / n[:, None]) ** (p1[:, None] - 1.0)
        return g / ax
    p2 = 2.0 / eps[:, 1]
    r = gauge_local(s[:, :2], np.stack([eps[:, 1], eps[:, 1]], 1))
    rs = np.where(r > 0, r, 1.0)
    d_r = (r / n) ** (p1 - 1.0)
    d_z = np.sign(s[:, 2]) * (np.abs(s[:, 2]) / n) ** (p1 - 1.0)
    d_xy = np.sign(s[:, :2]) * (np.abs(s[:, :2]) / rs[:, None]) ** (p2[:, None] - 1.0)
    g = np.column_stack([d_r[:, None] * d_xy, d_z])
    return g / ax


def _local_bounds(t, ax, eps, rot=None, half=None):
    """Certified ``lower <= dist <= upper`` from local points ``t`` to unit-gauge bodies.

    Upper bounds are distances to points of the body (radial projections, which lie on it);
    lower bounds are ``u . t - h(u)`` for unit normals ``u`` (a supporting hyperplane, valid for
    any ``u``). Two rounds: project radially, take the normal there, step back to the
    supporting plane and project again; on flat faces this is exact after one round.

    With ``rot`` and ``half`` the same hyperplanes also bound the distance from the whole
    axis-aligned box ``t +- half`` (world half-extents): ``u . t - h(u) - sum |R u| half``,
    up to sqrt(d) tighter than ``lower - |half|`` on faces parallel to the box.

    Parameters
    ----------
    t : ndarray, shape (n, d)
    ax : ndarray, shape (n, d)
    eps : ndarray, shape (n, 2)
    rot : ndarray, shape (n, d, d), optional
        Local-to-world rotations.
    half : ndarray, shape (d,), optional

    Returns
    -------
    lower, upper : ndarray, shape (n,)
    box_lower : ndarray, shape (n,)
        Only with ``rot`` and ``half``: lower bound on the distance from the box.
    """
    n_pts = len(t)
    lower = np.zeros(n_pts)
    upper = np.zeros(n_pts)
    box_lower = np.full(n_pts, -np.inf)
    with np.errstate(all="ignore"):
        g = gauge_local(t / ax, eps)
        out = ~(g <= 1.0)  # inside (distance 0) unless the gauge says otherwise (NaN: outside)
        t, ax, eps, g = t[out], ax[out], eps[out], g[out]
        y = t / g[:, None]
        up = np.sqrt(np.einsum("ij,ij->i", t - y, t - y))
        lo = np.zeros(len(t))
        blo = np.full(len(t), -np.inf)
        for _ in range(2):
            u = _normals_local(y, ax, eps)
            u /= np.sqrt(np.einsum("ij,ij->i", u, u))[:, None]
            h, _ = support_local(u * ax, eps)
            plane = np.einsum("ij,ij->i", u, t) - h
            lo = np.fmax(lo, plane)
            if rot is not None:
                uw = np.einsum("nij,nj->ni", rot[out], u)
                blo = np.fmax(blo, plane - np.abs(uw) @ half)
            q = t - lo[:, None] * u
            gq = gauge_local(q / ax, eps)
            y = q / np.fmax(gq, 1.0)[:, None]  # q itself when inside the body
            step = np.sqrt(np.einsum("ij,ij->i", t - y, t - y))
            up = np.fmin(up, step)
    bad = ~(np.isfinite(lo) & np.isfinite(up))
    lower[out] = np.where(bad, 0.0, np.maximum(lo, 0.0))
    upper[out] = np.where(bad, np.inf, up)
    if rot is None:
        return lower, upper
    box_lower[out] = np.where(bad | ~np.isfinite(blo), -np.inf, blo)
    return lower, upper, box_lower


# -- Morton keys of the nested grid ---------------------------------------------------------------
def _spread_table(d):
    v = np.arange(256, dtype=np.int64)
    out = np.zeros(256, dtype=np.int64)
    for i in range(8):
        out |= ((v >> i) & 1) << (i * d)
    return out


_SPREAD = {2: _spread_table(2), 3: _spread_table(3)}


def _spread(x, d, bits):
    """Bits of ``x`` moved to every ``d``-th position (the Morton interleave of one axis)."""
    table = _SPREAD[d]
    out = table[x & 255]
    for c in range(8, bits, 8):
        out |= table[(x >> c) & 255] << (c * d)
    return out


class _Search:
    """The adaptive grid of one scenario and one radius (see the module docstring)."""

    def __init__(self, scn, radius, max_cells, time_limit):
        self.t0 = time.perf_counter()
        self.scn = scn
        self.d = d = scn.dim
        self.r = float(radius)
        self.max_cells = max_cells
        self.time_limit = time_limit
        self.lo = scn.lower + self.r
        self.hi = scn.upper - self.r
        self.S = SQArray.from_shapes(scn.obstacles)
        bounds = [o.bounds() for o in scn.obstacles]
        self.blo = np.array([b[0] for b in bounds])
        self.thick = np.array([inscribed_radius(o) for o in scn.obstacles])
        self.bhi = np.array([b[1] for b in bounds])
        scale = max(
            self.r,
            float(np.max(np.abs(scn.lower))),
            float(np.max(np.abs(scn.upper))),
            float(np.max(self.S.axes)),
        )
        self.margin = 1e-9 * scale
        extent = self.hi - self.lo
        # Root size: 2^L0 times the cell with hd <= r / 2, at most _ROOT_CELLS along the longest
        # axis (the root only sets where refinement starts; any size would be sound).
        h_target = self.r / math.sqrt(d)
        self.L0 = max(
            0, math.ceil(math.log2(max(float(extent.max()) / (_ROOT_CELLS * h_target), 1.0)))
        )
        H = h_target * 2.0**self.L0
        self.n0 = np.maximum(1, np.ceil(extent / H - 1e-12)).astype(np.int64)
        self.h0 = extent / self.n0
        # Keys hold the root index and d bits per level in an int64.
        root_bits = int(np.prod(self.n0)).bit_length()
        self.Lcap = (62 - root_bits) // d
        grid = np.stack(np.meshgrid(*([np.arange(-1, 2)] * d), indexing="ij"), -1).reshape(-1, d)
        self.offsets = grid[np.any(grid != 0, axis=1)].astype(np.int64)
        kids = np.stack(np.meshgrid(*([np.arange(2)] * d), indexing="ij"), -1).reshape(-1, d)
        self.kid_offsets = kids.astype(np.int64)
        self.corner_offsets = 2 * self.kid_offsets - 1
        self.cells = 0
        self.outcome = None  # why the search ended: separated, passes, budget, time, ...
        self.levels = []  # per level: dict(idx, state, blocker, near, leaf, alive)
        self.big = float(np.linalg.norm(scn.upper - scn.lower)) > 5.0

    # -- geometry of levels --------------------------------------------------------------------
    def h(self, lvl):
        return self.h0 / 2.0**lvl

    def hd(self, lvl):
        h = self.h(lvl)
        return 0.5 * float(np.sqrt(h @ h))

    def index_of(self, p, lvl):
        """Index, at level ``lvl``, of the cell holding point ``p`` (clipped to the grid)."""
        n = self.n0 << lvl
        i = np.floor((p - self.lo) / self.h(lvl)).astype(np.int64)
        return np.clip(i, 0, n - 1)

    # -- classification ------------------------------------------------------------------------
    def root(self):
        """Root cells and their (cell, obstacle) pairs from the obstacles' index boxes."""
        d = self.d
        idx = np.stack(np.meshgrid(*[np.arange(k) for k in self.n0], indexing="ij"), -1)
        idx = idx.reshape(-1, d).astype(np.int64)
        reach = self.r + self.hd(0) + self.margin
        h = self.h0
        lo_i = np.floor((self.blo - reach - self.lo) / h).astype(np.int64)
        hi_i = np.floor((self.bhi + reach - self.lo) / h).astype(np.int64)
        lo_i = np.maximum(lo_i, 0)
        hi_i = np.minimum(hi_i, self.n0 - 1)
        ext = np.maximum(hi_i - lo_i + 1, 0)
        counts = np.prod(ext, axis=1)
        po = np.repeat(np.arange(len(counts)), counts)
        local = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
        cell = np.zeros((len(po), d), dtype=np.int64)
        for k in range(d - 1, -1, -1):  # mixed-radix digits of the position inside each box
            e = ext[po, k]
            cell[:, k] = lo_i[po, k] + local % e
            local //= e
        pc = np.ravel_multi_index(cell.T, self.n0)  # root rows are in C order
        return idx, pc, po

    def _bounds(self, cp, po, half=None):
        """Certified distance bounds of world points ``cp`` to obstacles ``po``, chunked; with
        ``half`` (cell half-extents) also a lower bound for the cells (see _local_bounds)."""
        S = self.S
        out = [np.empty(len(po)) for _ in range(2 if half is None else 3)]
        for s in range(0, len(po), _CHUNK):
            sl = slice(s, s + _CHUNK)
            o = po[sl]
            R = S.rotation[o]
            t = np.einsum("ni,nij->nj", cp[sl] - S.center[o], R)
            res = _local_bounds(t, S.axes[o], S.eps[o], None if half is None else R, half)
            for arr, v in zip(out, res, strict=True):
                arr[sl] = v
        return out

    def _exact(self, cp, po):
        """GJK brackets ``(lower, upper)`` for the pairs the cheap bounds left open."""
        lower = np.empty(len(po))
        upper = np.empty(len(po))
        for s in range(0, len(po), _CHUNK):
            sl = slice(s, s + _CHUNK)
            res = distances(self.S.take(po[sl]), SQArray.points(cp[sl]))
            upper[sl] = res.distance
            lower[sl] = res.distance - res.gap
        return lower, upper

    def classify(self, lvl, idx, pc, po):
        """States, blockers and blocker counts of cells ``idx`` at level ``lvl``.

        ``pc, po``: candidate (cell row, obstacle) pairs; every obstacle that might come within
        ``r + hd`` of a cell must be among its candidates. Returns ``state, blocker, near`` per
        cell and the pairs to hand down to children (non-far pairs of UNKNOWN cells).
        """
        n = len(idx)
        h = self.h(lvl)
        hd = self.hd(lvl)
        r, mg = self.r, self.margin
        tb, tf = r - hd - mg, r + hd + mg
        c = self.lo + (idx + 0.5) * h
        cp = c[pc]
        box = np.maximum(np.maximum(self.blo[po] - cp, cp - self.bhi[po]), 0.0)
        near_box = np.einsum("ij,ij->i", box, box) <= tf * tf  # else certainly far
        pc, po, cp = pc[near_box], po[near_box], cp[near_box]
        lo, up, cell_lo = self._bounds(cp, po, 0.5 * h)
        blk = up <= tb
        cell_blk = np.zeros(n, bool)
        cell_blk[pc[blk]] = True
        # A cell inside one grown obstacle is blocked even when hd > r (obstacle interiors at
        # coarse levels): {dist <= r - margin} is convex, so it holds the cell when it holds
        # the 2^d corners. Only worth trying when the centre is h/2 inside (else it fails).
        deep = ~cell_blk[pc] & (up <= r - mg) & (lo <= r - mg - 0.5 * float(h.min()))
        g = np.flatnonzero(deep)
        if len(g):
            k = len(self.corner_offsets)
            corners = (cp[g][:, None, :] + self.corner_offsets[None] * (0.5 * h)).reshape(
                -1, self.d
            )
            _, cu = self._bounds(corners, np.repeat(po[g], k))
            held = np.zeros(len(pc), bool)
            held[g[np.all(cu.reshape(-1, k) <= r - mg, axis=1)]] = True
            blk |= held
            cell_blk[pc[blk]] = True
        else:
            held = np.zeros(len(pc), bool)
        # Far: no point of the cell within r + margin (point bound minus hd, or the box bound).
        tr = r + mg
        far = (lo > tf) | (cell_lo > tr)
        touch = (lo > tb) & (up <= tf) & ~held & ~far  # near, not blocking: the cell is not FREE
        cell_touch = np.zeros(n, bool)
        cell_touch[pc[touch]] = True
        # GJK only where it can change the state (a pair that might block, or the last doubt
        # between FREE and UNKNOWN in a cell with no touching obstacle) and where the cheap
        # bracket is wider than hd: narrower doubts are settled as cheaply by refining (GJK
        # costs milliseconds per call, whatever the batch size).
        may_block = (lo <= tb) & (up > tb)
        may_free = (lo > tb) & ~far & (up > tf) & ~cell_touch[pc]
        g = np.flatnonzero(~cell_blk[pc] & (may_block | may_free) & (up - lo > hd))
        if len(g):
            glo, gup = self._exact(cp[g], po[g])
            lo[g] = np.maximum(lo[g], glo)
            up[g] = np.minimum(up[g], gup)
            blk = (up <= tb) | held
            far |= lo > tf
        near = np.bincount(pc[~far], minlength=n)
        # May the cell hold points of an obstacle thin enough for it to span (then it is
        # refined, see run: a maybe-free cell must not join the two sides of an obstacle)?
        # Obstacles are at least 2 * inscribed radius thick; cells with hd <= r / 2 that touch
        # an obstacle are blocked anyway.
        touching = np.zeros(n, bool)
        if hd > 0.5 * r:
            spans = (lo - hd <= mg) & (cell_lo <= mg) & (2.0 * hd > self.thick[po])
            touching[pc[spans]] = True
        state = np.full(n, _FREE, np.int8)
        state[near > 0] = _UNKNOWN
        state[pc[blk]] = _BLOCKED
        blocker = np.full(n, -1, np.int64)
        if blk.any():
            b = np.flatnonzero(blk)
            b = b[np.lexsort((up[b], pc[b]))]
            cells, first = np.unique(pc[b], return_index=True)
            blocker[cells] = po[b[first]]
        # Walls count as blockers within 3 hd (a passage between an obstacle and a wall).
        wall = np.minimum(c - self.lo, self.hi - c) <= 3.0 * hd
        near = near + wall.sum(axis=1)
        # Clearance of the centre (lower bound, obstacles only): how close to FREE a cell is.
        clear = np.full(n, np.inf)
        np.minimum.at(clear, pc[~far], lo[~far] - r)
        hand = ~far & (state[pc] == _UNKNOWN)
        return state, blocker, near, touching, clear, pc[hand], po[hand]

    def merge(self, lvl, parents, idx, state, blocker, near, touching, clear, pc):
        """Sibling groups all BLOCKED (or all FREE) become their parent again: the parent holds
        no point of F (lies in F), and fewer leaves make the labelling cheaper."""
        k = len(self.kid_offsets)
        st = state.reshape(-1, k)
        allb = np.all(st == _BLOCKED, axis=1)
        allf = np.all(st == _FREE, axis=1)
        m = allb | allf
        if not m.any():
            return idx, state, blocker, near, touching, clear, pc
        prev = self.levels[lvl - 1]
        prev["state"][parents[allb]] = _BLOCKED
        prev["blocker"][parents[allb]] = blocker.reshape(-1, k)[allb, 0]
        prev["state"][parents[allf]] = _FREE
        prev["leaf"][parents[m]] = True
        keep = np.repeat(~m, k)
        new = np.cumsum(keep) - 1
        return (
            idx[keep],
            state[keep],
            blocker[keep],
            near[keep],
            touching[keep],
            clear[keep],
            new[pc],
        )

    # -- labelling -----------------------------------------------------------------------------
    def keys(self, idx, lv, L):
        """Morton key, at level ``L``, of the first finest cell of each cell ``idx`` at ``lv``:
        every leaf is one contiguous key interval and the leaves tile the key range."""
        d = self.d
        lvc = lv[:, None]
        R = idx >> lvc
        sub = (idx - (R << lvc)) << (L - lvc)
        key = np.ravel_multi_index(R.T, self.n0).astype(np.int64) << (d * L)
        for k in range(d):
            key |= _spread(sub[:, k], d, max(L, 1)) << (d - 1 - k)
        return key

    def leaves(self):
        """Every leaf sorted by key: indices, level, state, blocker, alive, key, level row."""
        L = len(self.levels) - 1
        parts = [(lvl, np.flatnonzero(lev["leaf"])) for lvl, lev in enumerate(self.levels)]
        cat = lambda f: np.concatenate([self.levels[l][f][r] for l, r in parts])  # noqa: E731
        lv = np.concatenate([np.full(len(r), l, np.int64) for l, r in parts])
        idx = cat("idx")
        key = self.keys(idx, lv, L)
        order = np.argsort(key, kind="stable")
        lf = {f: cat(f)[order] for f in ("state", "blocker", "alive")}
        rows = np.concatenate([r for _, r in parts])
        lf.update(L=L, idx=idx[order], lv=lv[order], key=key[order], row=rows[order])
        return lf

    def adjacent(self, lf, src):
        """Pairs ``(a, b)`` of intersecting closed leaves, ``a`` in ``src``, ``level(b) <=
        level(a)``: each same-level neighbour of ``a`` looked up in the sorted keys (a finer
        leaf there finds ``a`` itself).

        A neighbour key is assembled from per-axis parts (root coordinate and interleaved bits
        of the axis for offsets -1, 0, +1) computed once per leaf, so each of the ``3^d - 1``
        offsets costs a few additions instead of a full key computation.
        """
        d, L, key, lv_all = self.d, lf["L"], lf["key"], lf["lv"]
        stride = np.ones(d, np.int64)
        for k in range(d - 2, -1, -1):
            stride[k] = stride[k + 1] * self.n0[k + 1]
        fine = self.n0 << L
        low = (np.int64(1) << L) - 1
        A, B = [], []
        for s0 in range(0, len(src), _CHUNK):
            s = src[s0 : s0 + _CHUNK]
            lv = lv_all[s]
            side = np.int64(1) << (L - lv)
            X = lf["idx"][s] << (L - lv)[:, None]
            parts = []
            for k in range(d):
                per = []
                for dk in (-1, 0, 1):
                    x = X[:, k] + dk * side
                    ok = (x >= 0) & (x < fine[k])
                    x = np.where(ok, x, 0)
                    dil = _spread(x & low, d, max(L, 1)) << (d - 1 - k)
                    per.append((ok, (x >> L) * stride[k], dil))
                parts.append(per)
            for off in self.offsets:
                ok, root, dil = parts[0][off[0] + 1]
                ok = ok.copy()
                root = root.copy()
                dil = dil.copy()
                for k in range(1, d):
                    ok_k, root_k, dil_k = parts[k][off[k] + 1]
                    ok &= ok_k
                    root += root_k
                    dil |= dil_k
                q = np.flatnonzero(ok)
                pos = np.searchsorted(key, (root[q] << (d * L)) | dil[q], side="right") - 1
                good = lv_all[pos] <= lv[q]
                A.append(s[q[good]])
                B.append(pos[good])
        if not A:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(A), np.concatenate(B)

    def find(self, lf, p):
        """Sorted position of the leaf holding point ``p``."""
        L = lf["L"]
        k = self.keys(self.index_of(p, L)[None], np.array([L]), L)
        return int(np.searchsorted(lf["key"], k, side="right")[0] - 1)

    @staticmethod
    def components(n, a, b):
        g = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(n, n)).tocsr()
        return connected_components(g, directed=False)[1]

    # -- the search ----------------------------------------------------------------------------
    def over_time(self):
        return self.time_limit is not None and time.perf_counter() - self.t0 > self.time_limit

    def clear(self, p):
        """Is the ball at ``p`` certainly clear of every obstacle (exact GJK lower bounds)?"""
        box = np.maximum(np.maximum(self.blo - p, p - self.bhi), 0.0)
        po = np.flatnonzero(np.einsum("ij,ij->i", box, box) <= (self.r + self.margin) ** 2)
        if len(po) == 0:
            return True
        pts = np.broadcast_to(p, (len(po), self.d))
        lower, _ = self._bounds(pts, po)
        doubt = lower <= self.r + self.margin
        if doubt.any():  # the cheap bound is not enough: exact GJK for those
            lower[doubt] = self._exact(pts[doubt], po[doubt])[0]
        return bool(np.all(lower > self.r + self.margin))

    def cost(self, st, lv, clear):
        """Chain cost of each leaf: UNKNOWN ones their size times their doubt.

        The doubt ``(hd - clearance) / (2 hd)``, clipped to ``[0.02, 1]``, is how far a cell
        is from FREE. Along a corridor with room for the ball it, hence the cost, falls with
        each refinement, so the chain keeps to that corridor down to a proof that the ball
        passes; cells straddling a grown obstacle's boundary keep a doubt of about one half at
        every level and do not attract it. FREE leaves cost almost nothing.
        """
        size = 0.5**lv
        hd = self.hd(0) * size
        doubt = np.clip((hd - clear) / (2.0 * hd), 0.02, 1.0)
        return np.where(st == _UNKNOWN, size * doubt, 1e-9 * size)

    @staticmethod
    def chain(graph, si, gi):
        """Leaves on the cheapest start-goal chain of the weighted leaf graph."""
        _, pred = dijkstra(graph, directed=False, indices=si, return_predecessors=True)
        on = np.zeros(graph.shape[0], bool)
        i = gi
        while i >= 0:
            on[i] = True
            i = pred[i]
        return on

    def add(self, lvl, idx, pc, po, parents=None):
        """Classify new cells at level ``lvl`` (children of level-``lvl - 1`` rows ``parents``,
        grouped by parent), merge uniform sibling groups back and append the rest."""
        self.cells += len(idx)
        state, blocker, near, touching, clear, pc, po = self.classify(lvl, idx, pc, po)
        if parents is not None:
            idx, state, blocker, near, touching, clear, pc = self.merge(
                lvl, parents, idx, state, blocker, near, touching, clear, pc
            )
        new = {
            "idx": idx,
            "state": state,
            "blocker": blocker,
            "near": near,
            "touching": touching,
            "clear": clear,
            "leaf": np.ones(len(idx), bool),
            "alive": np.ones(len(idx), bool),
            "pc": pc,
            "po": po,
        }
        if lvl == len(self.levels):
            self.levels.append(new)
            return
        lev = self.levels[lvl]
        off = len(lev["idx"])
        new["pc"] = new["pc"] + off
        for key, v in new.items():
            lev[key] = np.concatenate([lev[key], v])

    def stop(self, outcome):
        """Give up (or find that the ball passes): ``outcome`` says why, for diagnostics."""
        self.outcome = outcome
        return None

    def run(self, start, goal):
        d = self.d
        if not (self.clear(start) and self.clear(goal)):
            return self.stop("collision")  # start or goal in collision: not about passages
        self.add(0, *self.root())
        while True:
            lf = self.leaves()
            n = len(lf["key"])
            si, gi = self.find(lf, start), self.find(lf, goal)
            st = lf["state"]
            if st[si] == _BLOCKED or st[gi] == _BLOCKED:
                return self.stop("collision")
            mf = (st != _BLOCKED) & lf["alive"]
            a, b = self.adjacent(lf, np.flatnonzero(mf))
            lvs = lf["lv"]
            rows = lf["row"]
            # Maybe-free edges, each once (same-level pairs are found from both ends), weighted
            # for the chain search below; the same graph gives the components.
            keep = mf[b] & ((lvs[b] < lvs[a]) | (a < b))
            ak, bk = a[keep], b[keep]
            near = np.concatenate([lev["near"] for lev in self.levels])
            touching = np.concatenate([lev["touching"] for lev in self.levels])
            clear = np.concatenate([lev["clear"] for lev in self.levels])
            base = np.cumsum([0] + [len(lev["idx"]) for lev in self.levels])
            flat = base[lvs] + rows
            cost = self.cost(st, lvs, clear[flat])
            graph = coo_matrix((0.5 * (cost[ak] + cost[bk]), (ak, bk)), shape=(n, n)).tocsr()
            comp = connected_components(graph, directed=False)[1]
            if comp[si] != comp[gi]:
                self.outcome = "separated"
                return self.certificate(lf, comp, si, gi, a, b)
            if st[si] == _FREE and st[gi] == _FREE:
                both = (st[ak] == _FREE) & (st[bk] == _FREE)
                free = self.components(n, ak[both], bk[both])
                if free[si] == free[gi]:
                    return self.stop("passes")  # the ball provably passes: no grid separates
            # Leaves to refine (sorted positions): UNKNOWN ones of the start's component that
            # may hold obstacle points, lie near two blockers (a passage, for a proof of
            # separation), lie on the cheapest start-goal chain (for a proof that the ball
            # passes) or hold the start or goal. Other components can never rejoin the
            # start's: they die.
            must = touching[flat] | self.chain(graph, si, gi)
            must[[si, gi]] = True
            cand = (st == _UNKNOWN) & (comp == comp[si])
            dead = mf & (comp != comp[si])
            for lvl, lev in enumerate(self.levels):
                lev["alive"][rows[dead & (lvs == lvl)]] = False
            # No refinement below the resolution floor nor past the key capacity.
            top = len(self.levels) - 1
            ok = np.array(
                [self.hd(l + 1) >= self.r * _MIN_HD and l + 1 <= self.Lcap for l in range(top + 1)]
            )
            cand &= ok[lvs]
            sel = cand & must
            left = (self.max_cells - self.cells) // 2**d - int(sel.sum())
            if left < 0:
                return self.stop("budget")
            if self.over_time():
                return self.stop("time")
            # Passage cells fill whole slots in 3D: they get what the budget leaves, at most a
            # share of it per round, coarsest first, so that the chain can still be followed.
            extra = np.flatnonzero(cand & ~must & (near[flat] >= 2))
            room = min(left, max(_ROUND_CELLS // 2**d, left // 32))
            if len(extra) > room:
                extra = extra[np.argsort(lvs[extra], kind="stable")[:room]]
            sel[extra] = True
            if not sel.any():
                return self.stop("resolution")
            for lvl in range(top, -1, -1):  # finest first: children append to existing levels
                pick = rows[sel & (lvs == lvl)]
                if len(pick) == 0:
                    continue
                lev = self.levels[lvl]
                mask = np.zeros(len(lev["idx"]), bool)
                mask[pick] = True
                lev["leaf"][mask] = False
                parents = np.flatnonzero(mask)
                kids, pc, po = self.children(lev["idx"], mask, lev["pc"], lev["po"])
                # The parents' pairs are handed down: drop them (no longer leaves).
                drop = mask[lev["pc"]]
                lev["pc"], lev["po"] = lev["pc"][~drop], lev["po"][~drop]
                self.add(lvl + 1, kids, pc, po, parents)

    def children(self, idx, sel, pc, po):
        """Children of the selected cells (grouped by parent) and their inherited pairs."""
        k = len(self.kid_offsets)
        rank = np.cumsum(sel) - 1
        kids = (2 * idx[sel][:, None, :] + self.kid_offsets[None]).reshape(-1, self.d)
        m = sel[pc]
        pc2 = (rank[pc[m]][:, None] * k + np.arange(k)[None]).ravel()
        po2 = np.repeat(po[m], k)
        return kids, pc2, po2

    # -- the report ----------------------------------------------------------------------------
    def certificate(self, lf, comp, si, gi, a, b):
        """The certificate, from the labelling pairs ``(a, b)`` (``a`` maybe free and alive)."""
        d = self.d
        st, lv, idx, alive = lf["state"], lf["lv"], lf["idx"], lf["alive"]
        vol = float(np.prod(self.h0)) / 2.0 ** (d * lv)
        vs = float(vol[comp == comp[si]].sum())
        vg = float(vol[comp == comp[gi]].sum())
        side = "start" if vs <= vg else "goal"
        enc = comp[si] if side == "start" else comp[gi]
        blocked = st == _BLOCKED
        mf = ~blocked & alive
        # Blocked leaves next to maybe-free ones: found from the maybe-free side when coarser or
        # equal, else from the blocked side. FREE and BLOCKED cells never touch, so only blocked
        # leaves finer than the coarsest UNKNOWN leaf are left to look up.
        m = blocked[b]
        fre, blk = a[m], b[m]
        unknown = (st == _UNKNOWN) & alive
        lv_min = int(lv[unknown].min()) if unknown.any() else lf["L"]
        src = np.flatnonzero(blocked & (lv > lv_min))
        a2, b2 = self.adjacent(lf, src)
        m = mf[b2]
        fre = np.concatenate([fre, b2[m]])
        blk = np.concatenate([blk, a2[m]])
        inside = comp[fre] == enc
        rim_e = np.unique(lf["blocker"][blk[inside]])
        rim_o = np.unique(lf["blocker"][blk[~inside]])
        rim_e, rim_o = rim_e[rim_e >= 0], rim_o[rim_o >= 0]
        pairs, widths = self.contacts()
        obstacles = rim_e
        if pairs is not None:
            # Islands (obstacles inside the region, touching nothing beyond it) close nothing:
            # keep the rim obstacles whose cluster of touching obstacles reaches the far side.
            m_obs = len(self.scn.obstacles)
            lab = self.components(m_obs, pairs[:, 0], pairs[:, 1])
            closing = rim_e[np.isin(lab[rim_e], lab[rim_o])]
            if len(closing):
                obstacles = closing
        obstacles = tuple(int(i) for i in obstacles)
        walls = []
        ein = np.flatnonzero(comp == enc)
        for k in range(d):
            if np.any(idx[ein, k] == 0):
                walls.append(f"{_AXES[k]}-")
            if np.any(idx[ein, k] == (self.n0[k] << lv[ein]) - 1):
                walls.append(f"{_AXES[k]}+")
        walls = tuple(walls)
        gaps = self.gaps(obstacles, walls, pairs, widths)
        resolution = float(np.max(self.h(lf["L"])))
        return InfeasibilityCertificate(
            radius=self.r,
            resolution=resolution,
            obstacles=obstacles,
            walls=walls,
            side=side,
            message=self.message(side, obstacles, walls, gaps, resolution),
            gaps=gaps,
            cells=int(self.cells),
        )

    def contacts(self, max_pairs=20000):
        """Obstacle pairs closer than ``2 r`` (grown obstacles overlap) and their distances;
        ``(None, None)`` when the candidate pairs exceed ``max_pairs`` (reporting only)."""
        obs = self.scn.obstacles
        two_r = 2.0 * self.r
        empty = np.zeros((0, 2), np.int64), np.zeros(0)
        if len(obs) < 2:
            return empty
        rad = np.array([o.bounding_radius for o in obs])
        cen = self.S.center
        pairs = cKDTree(cen).query_pairs(2 * float(rad.max()) + two_r, output_type="ndarray")
        if len(pairs) == 0:
            return empty
        i, j = pairs[:, 0], pairs[:, 1]
        ok = np.linalg.norm(cen[i] - cen[j], axis=1) <= rad[i] + rad[j] + two_r
        ok &= np.all(self.blo[i] - two_r <= self.bhi[j], axis=1)
        ok &= np.all(self.blo[j] - two_r <= self.bhi[i], axis=1)
        pairs = pairs[ok]
        if len(pairs) > max_pairs:
            return None, None
        if len(pairs) == 0:
            return empty
        pairs, res = pairwise_distances(self.S, pairs)
        close = res.distance < two_r
        return pairs[close], res.distance[close]

    def gaps(self, obstacles, walls, pairs, widths):
        """Gaps narrower than ``2 r`` between the bounding obstacles and walls, widest first."""
        out = []
        two_r = 2.0 * self.r
        ids = np.asarray(obstacles, dtype=np.int64)
        if pairs is not None and len(pairs):
            both = np.isin(pairs[:, 0], ids) & np.isin(pairs[:, 1], ids)
            for (i, j), w in zip(pairs[both], widths[both], strict=True):
                out.append((f"obstacle {i}", f"obstacle {j}", float(w)))
        lower, upper = self.scn.lower, self.scn.upper
        for w in walls:
            k = _AXES.index(w[0])
            for i in ids:
                width = self.blo[i, k] - lower[k] if w[1] == "-" else upper[k] - self.bhi[i, k]
                if width < two_r:
                    out.append((f"obstacle {i}", f"wall {w}", float(max(width, 0.0))))
        out.sort(key=lambda g: -g[2])
        return tuple(out)

    def message(self, side, obstacles, walls, gaps, resolution):
        def f(v):
            return _fmt_len(v, self.big)

        body = "disk" if self.d == 2 else "ball"
        axes = " x ".join(f(float(a)) for a in self.scn.robot.axes)
        parts = []
        if obstacles:
            s = "s" if len(obstacles) > 1 else ""
            parts.append(f"obstacle{s} " + ", ".join(map(str, obstacles)))
        if walls:
            s = "s" if len(walls) > 1 else ""
            parts.append(f"wall{s} " + ", ".join(walls))
        widest = ""
        if gaps:
            a, b, w = gaps[0]
            widest = f"; widest closing gap {f(w)} ({a} - {b})"
        return (
            f"passage too narrow: the {side} region, enclosed by {' and '.join(parts)}, has no "
            f"exit for the {f(2 * self.r)} {body} (radius {f(self.r)}) that the robot "
            f"(semi-axes {axes}) contains in every orientation{widest}; certified on a "
            f"{f(resolution)} grid"
        )


def infeasibility_certificate(scenario, *, max_cells=None, time_limit=None):
    """Prove that no collision-free motion joins the start and goal positions, or give up.

    Sound, not complete: a returned certificate is a proof (see the module docstring: the
    robot's inscribed ball cannot get from the start to the goal); ``None`` means only that no
    proof was found (the scene may be feasible, or too tight to separate within the budget).
    ``None`` is also returned when the start or goal is itself in collision with its inscribed
    ball, when there are no obstacles, and when the robot is wider than the workspace.

    Parameters
    ----------
    scenario : retrieval.scenario.Scenario
        2D or 3D; the robot's exponents may be in ``(0, 2]``.
    max_cells : int, optional
        Most cells evaluated over all levels (default ``DEFAULT_MAX_CELLS[dim]``: 2 000 000 in
        2D, 250 000 in 3D). Certificates of typical scenes take a few 10 000 cells;
        passages within about 1 % of the ball's diameter can use the whole budget, so pass a
        ``time_limit`` when the answer is needed quickly.
    time_limit : float, optional
        Seconds; checked after each round of refinement (the round under way finishes).

    Returns
    -------
    InfeasibilityCertificate or None
    """
    dim = getattr(scenario, "dim", None)
    needed = ("lower", "upper", "robot", "obstacles", "start_position", "goal_position")
    if dim not in (2, 3) or not all(hasattr(scenario, k) for k in needed):
        raise ValidationError("scenario", type(scenario).__name__, "expected a Scenario")
    if max_cells is None:
        max_cells = DEFAULT_MAX_CELLS[dim]
    if isinstance(max_cells, bool) or not isinstance(max_cells, (int, np.integer)) or max_cells < 1:
        raise ValidationError("max_cells", max_cells, "expected a positive integer")
    if time_limit is not None:
        try:
            ok = math.isfinite(float(time_limit)) and float(time_limit) > 0
        except (TypeError, ValueError):
            ok = False
        if not ok or isinstance(time_limit, bool):
            raise ValidationError("time_limit", time_limit, "expected None or seconds > 0")
        time_limit = float(time_limit)
    r = inscribed_radius(scenario.robot)
    if not scenario.obstacles:
        return None  # the shrunk box is convex, hence connected
    lo, hi = scenario.lower + r, scenario.upper - r
    if np.any(hi <= lo):
        return None
    start = np.asarray(scenario.start_position, float)
    goal = np.asarray(scenario.goal_position, float)
    for p in (start, goal):
        if np.any(p < lo) or np.any(p > hi):
            return None  # the robot's inscribed ball already leaves the workspace there
    return _Search(scenario, r, int(max_cells), time_limit).run(start, goal)
