"""Escalation stage: a certified, orientation-layered C-space lattice (resolution-complete).

The SQ-Voronoi roadmap gives one orientation per Voronoi edge and grows obstacles by the minor
axis only, so it misses paths that need the robot to turn into a gap or to squeeze along a
corridor off its edges. When the roadmap cannot connect start and goal, this stage searches the
configuration space directly.

Layers. A finite set of robot orientations (2D: uniform headings over ``[0, pi)`` - a convex SQ
is centrally symmetric, so ``theta`` and ``theta + pi`` are the same body - plus the start and
goal headings and the headings that put the long axis along each obstacle's axes; 3D: the start
and goal attitudes and a fixed set of attitudes). For orientation ``R`` the C-obstacle of
obstacle ``O`` is the Minkowski sum ``O (+) (-R B)``, with support function
``h_O(u) + h_B(-R^T u)`` (closed form for SQs). For any unit ``u`` and any position ``p``,
``u . p - h_C(u)`` is a lower bound on ``dist(p, C)``, which is the distance between the body at
``(p, R)`` and ``O``. Taking the maximum over a set of directions (uniform ones plus the face
normals of the obstacle and of the rotated body, which flat-sided SQs need) gives a certified
lower bound ``g(p, R)`` on the body clearance; the workspace walls give an exact bound from the
body's support along the box normals.

Cells. A grid of spacing ``s`` anchored at the start position (so the start is a lattice node),
and grids through the middle of the tightest gaps between obstacles (a tight passage's free band
lies on its centre line, which a grid anchored elsewhere may straddle; in 3D, past the first
level, only the tightest gap's grid, since a 3D level costs seconds). The geometry is in
:mod:`retrieval.planning._cspace`, the final shortcuts in :mod:`retrieval.planning._shortcut`.
A node ``(cell, k)`` is *free* when ``g > s / 2``; the set ``{g <= t}`` of one convex C-obstacle
is a convex polytope, filled row by row from its half-spaces (exact scan-line intervals, no
per-cell distance). Moves: to a face-adjacent cell at the same orientation (length ``s``), and a
rotation in place to an adjacent orientation ``k'`` by angle ``a``, allowed when both nodes have
``g > max(s, r_b a) / 2`` with ``r_b`` the body's bounding radius.

Why the moves are collision-free (the certificate each edge carries). Along a straight move of
length ``s`` every intermediate body is a translate of an end body by at most ``s / 2``; along a
rotation by ``a`` about the centre every body point moves by at most ``r_b a / 2`` from its place
at the nearer end. A body whose points all lie within ``delta`` of a body with clearance
``> delta`` is collision-free. So every lattice path is collision-free for the exact robot, and
the final path is still re-checked by :func:`retrieval.validation.check_path`.

Completeness. Translation components are the connected components of each layer's free mask
(``scipy.ndimage.label``, face connectivity = the translation moves); rotations link components
of adjacent layers at a common cell; a breadth-first search on that component graph decides
reachability, and a per-component search inside the chosen components gives the cells. Levels
refine the grid (``s`` halves) and double the uniform orientations until a path is found, the
resolution bound (``s >= min_spacing``), the cell budget or the time limit is reached. At a
level with spacing ``s`` and uniform orientation step ``a``, a path is found whenever one
exists whose body clearance everywhere exceeds ``s sqrt(d) / 2 + r_b a / 2 + max(s, r_b a) / 2``
plus the direction-sampling error of ``g`` (second order in the direction step for smooth
shapes; face normals cover flat ones): the lattice node nearest each pose of such a path is then
free and consecutive nearest nodes are joined by allowed moves. A failure therefore reports the
finest resolution searched, never a cause.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order
from scipy.spatial.transform import Rotation

from retrieval.geometry import SQArray, pairwise_distances
from retrieval.planning._cspace import (
    _N_DIRS_MASK,
    _exact_clearance,
    _Grid,
    _layer_free,
    _layers,
    _uniform_dirs,
    lower_bound_clearance,
)

__all__ = ["LatticeResult", "lattice_search"]

_MAX_CELLS = {2: 40_000_000, 3: 60_000_000}
_N_ANCHORS = {2: 2, 3: 1}  # tight gaps whose middles anchor extra grids at each level
_SIGHT_STEP = 0.125  # cells between the samples of a string-pulled move


@dataclass(frozen=True)
class LatticeResult:
    """Outcome of :func:`lattice_search`.

    Attributes
    ----------
    poses : ndarray, shape (n, 3) or (n, 7), or None
        Collision-free lattice path (certified move by move), start to goal; None if none found.
    spacing : float
        Grid spacing of the finest level searched (metres).
    orientations : int
        Number of orientation layers at that level.
    levels : int
        Levels searched.
    exhausted : str
        Why the search stopped without a path: ``"resolution"``, ``"cells"``, ``"time"``, or ``""``
        on success.
    margin : float
        The clearance every lattice move keeps (the requested margin, or less near tight ends).
    """

    poses: np.ndarray | None
    spacing: float
    orientations: int
    levels: int
    exhausted: str
    margin: float = 0.0

    @property
    def bound_message(self):
        what = {
            "resolution": "the resolution bound",
            "cells": "the lattice size budget",
            "time": "the time limit",
        }.get(self.exhausted, "")
        return (
            f"C-space lattice searched to {what}: cell {self.spacing * 1e3:.3g} mm, "
            f"{self.orientations} orientations, {self.levels} level(s)"
        )


# -- the search --------------------------------------------------------------------------------
def _pose_row(dim, p, enc):
    return np.concatenate([p, enc])


class _Level:
    """One resolution level: the per-layer labels and the component graph."""

    def __init__(self, scenario, s, n_uniform, deadline, margin, origin=None):
        self.scn = scenario
        self.margin = margin
        dim = scenario.dim
        self.R, self.enc, links, ang, self.offset = _layers(scenario, n_uniform)
        self.K = len(self.R)
        origin = scenario.start_position if origin is None else origin
        self.grid = _Grid(scenario.lower, scenario.upper, origin, s)
        rb = scenario.robot.bounding_radius
        t_T = s / 2.0 + margin
        # Straight moves between any two cells of this mask are certified (string pulling):
        # a point of the move lies within s/8 of a sample whose nearest cell centre is within
        # half a cell diagonal of it.
        t_L = s * (np.sqrt(dim) / 2.0 + _SIGHT_STEP) + margin
        # Each layer's rotation threshold covers its widest incident rotation.
        t_R = np.full(self.K, t_T)
        for col in (0, 1):
            np.maximum.at(t_R, links[:, col], rb * ang / 2.0 + margin)
        self.links, self.ang = links, ang
        S = SQArray.from_shapes(scenario.obstacles) if scenario.obstacles else None
        U = _uniform_dirs(dim, _N_DIRS_MASK[dim])
        self.labels = []
        self.rot_ok = []
        self.sight = []
        self.base = np.zeros(self.K + 1, np.int64)
        for k in range(self.K):
            if deadline is not None and time.perf_counter() > deadline:
                raise TimeoutError
            free_t, free_r, free_l = _layer_free(
                scenario, self.grid, S, U, self.R[k], (t_T, t_R[k], t_L)
            )
            lab, n = ndimage.label(free_t)
            self.labels.append(lab.astype(np.int32, copy=False))
            self.rot_ok.append(free_r & free_t)
            self.sight.append(free_l & free_t)
            self.base[k + 1] = self.base[k] + n
        self.n_comp = int(self.base[-1])
        # Rotation links between components at a common cell: one edge per component pair,
        # with the link and a cell where it is made (looked up only along the found path).
        ea, eb, li_, cell_ = [], [], [], []
        for li, (a, b) in enumerate(links):
            cells = np.flatnonzero(self.rot_ok[a] & self.rot_ok[b])
            if not len(cells):
                continue
            la = self.labels[a].ravel()[cells] - 1 + self.base[a]
            lb = self.labels[b].ravel()[cells] - 1 + self.base[b]
            uk, first = np.unique(la * self.n_comp + lb, return_index=True)
            ea.append(uk // self.n_comp)
            eb.append(uk % self.n_comp)
            li_.append(np.full(len(uk), li))
            cell_.append(cells[first])
        cat = (lambda x: np.concatenate(x)) if ea else (lambda x: np.zeros(0, np.int64))
        self.ea, self.eb, self._via_link, self._via_cell = cat(ea), cat(eb), cat(li_), cat(cell_)

    def via(self, a, b):
        """``(link index, flat cell)`` of a rotation joining components ``a`` and ``b``."""
        hit = np.flatnonzero(((self.ea == a) & (self.eb == b)) | ((self.ea == b) & (self.eb == a)))
        return int(self._via_link[hit[0]]), int(self._via_cell[hit[0]])

    def comp_of(self, k, idx):
        if not self.grid.inside(idx):
            return -1
        lab = int(self.labels[k][idx])
        return lab - 1 + int(self.base[k]) if lab else -1

    def layer_of(self, comp):
        return int(np.searchsorted(self.base, comp, side="right") - 1)


def _hooks(level, pose, c_exact, ks, corners):
    """Lattice nodes a pose can reach by one certified move: ``[(comp, k, idx), ...]``.

    ``ks``: the layers the pose's own orientation may take (one, or all for a free goal
    orientation); ``c_exact``: the pose's exact clearance to the obstacles per layer in ``ks``.
    The moves are translations at a fixed orientation, along which the distance to each wall
    changes linearly: both ends inside suffices for the walls (the pose is, by the endpoint
    checks; the node is, being free), so a pose touching a wall can still move off it."""
    grid, dim = level.grid, level.scn.dim
    p = np.asarray(pose[:dim], float)
    base = np.floor((p - grid.first) / grid.s + 1e-9).astype(int)
    cand = []
    for k, c in zip(ks, c_exact, strict=True):
        for off in corners:
            idx = tuple(int(v) for v in base + off)
            comp = level.comp_of(k, idx)
            if comp >= 0:
                cand.append((comp, k, idx, float(np.linalg.norm(grid.point(idx) - p)), c))
    if not cand:
        return []
    rows = np.array([_pose_row(dim, level.grid.point(i), level.enc[k]) for _, k, i, _, _ in cand])
    g = lower_bound_clearance(level.scn, rows, walls=False)
    need = 2.0 * level.margin
    return [
        (cm, k, i) for (cm, k, i, dist, c), gv in zip(cand, g, strict=True) if c + gv > dist + need
    ]


def _component_path(level, s_hooks, g_hooks):
    n = level.n_comp
    S_, G_ = n, n + 1
    rows = [level.ea, [S_] * len(s_hooks), [h[0] for h in g_hooks]]
    cols = [level.eb, [h[0] for h in s_hooks], [G_] * len(g_hooks)]
    r = np.concatenate([np.asarray(x, np.int64) for x in rows])
    c = np.concatenate([np.asarray(x, np.int64) for x in cols])
    A = coo_matrix((np.ones(len(r)), (r, c)), shape=(n + 2, n + 2)).tocsr()
    _, pred = breadth_first_order(A, S_, directed=False, return_predecessors=True)
    if pred[G_] < 0:
        return None
    path = [G_]
    while path[-1] != S_:
        path.append(int(pred[path[-1]]))
    return path[::-1]


def _cells_path(level, comp, a, b):
    """Face-connected cells from ``a`` to ``b`` inside one component (breadth-first)."""
    k = level.layer_of(comp)
    lab = comp - int(level.base[k]) + 1
    L = level.labels[k]
    box = ndimage.find_objects(L == lab, max_label=1)[0]
    mask = L[box] == lab
    lo = np.array([sl.start for sl in box])
    ids = -np.ones(mask.shape, np.int64)
    flat = np.flatnonzero(mask)
    ids.ravel()[flat] = np.arange(len(flat))
    r, c = [], []
    for ax in range(mask.ndim):
        sl_a = [slice(None)] * mask.ndim
        sl_b = [slice(None)] * mask.ndim
        sl_a[ax], sl_b[ax] = slice(None, -1), slice(1, None)
        both = mask[tuple(sl_a)] & mask[tuple(sl_b)]
        r.append(ids[tuple(sl_a)][both])
        c.append(ids[tuple(sl_b)][both])
    r, c = np.concatenate(r), np.concatenate(c)
    A = coo_matrix((np.ones(len(r)), (r, c)), shape=(len(flat), len(flat))).tocsr()
    ia = int(ids[tuple(np.asarray(a) - lo)])
    ib = int(ids[tuple(np.asarray(b) - lo)])
    _, pred = breadth_first_order(A, ia, directed=False, return_predecessors=True)
    seq = [ib]
    while seq[-1] != ia:
        seq.append(int(pred[seq[-1]]))
    cells = np.array(np.unravel_index(flat[np.array(seq[::-1])], mask.shape)).T + lo
    return k, cells


def _reconstruct(level, cpath, s_hooks, g_hooks, start, goal_row, k_s):
    """Pose rows along a component path (certified move by move)."""
    scn, dim = level.scn, level.scn.dim
    grid = level.grid
    s_map = {h[0]: h for h in s_hooks}
    g_map = {h[0]: h for h in g_hooks}
    comps = cpath[1:-1]
    entry = s_map[comps[0]][2]
    rows = [np.asarray(start, float)]
    heading_shift = _start_shift(scn, level, k_s)
    cur_q = None if dim == 2 else rows[0][3:]
    for i, comp in enumerate(comps):
        if i + 1 < len(comps):
            nxt = comps[i + 1]
            li, cell = level.via(comp, nxt)
            exit_ = tuple(int(v) for v in np.unravel_index(cell, grid.shape))
        else:
            exit_ = g_map[comp][2]
        k, cells = _cells_path(level, comp, entry, exit_)
        for idx in _pull_strings(level.sight[k], cells):
            rows.append(_layer_row(level, k, grid.point(idx), heading_shift, cur_q))
        if dim == 3:
            cur_q = rows[-1][3:]
        if i + 1 < len(comps):
            a, b = level.links[li]
            k2 = level.layer_of(comps[i + 1])
            if dim == 2:
                heading_shift += level.offset[li] if (a, b) == (k, k2) else -level.offset[li]
            else:
                cur_q = _nearest_equivalent(level.enc[k2], cur_q)
            rows.append(_layer_row(level, k2, grid.point(exit_), heading_shift, cur_q))
            entry = exit_
    goal = np.asarray(goal_row, float).copy()
    if dim == 2:
        # The free goal heading is the last layer's; a given one is met modulo pi.
        last = rows[-1][2]
        goal[2] -= np.round((goal[2] - last) / np.pi) * np.pi
    else:
        goal[3:] = _nearest_equivalent(goal[3:], rows[-1][3:])
    rows.append(goal)
    return np.array(rows)


def _sight_ok(mask, a, b):
    """Whether the straight move between cells ``a`` and ``b`` (index rows) stays in ``mask``:
    samples every ``_SIGHT_STEP`` cells, each looked up at its nearest cell centre."""
    n = int(np.ceil(np.abs(b - a).max() / _SIGHT_STEP)) + 1
    t = np.linspace(0.0, 1.0, n)[:, None]
    idx = np.rint(a + t * (b - a)).astype(int)
    return bool(mask[tuple(idx.T)].all())


def _pull_strings(mask, cells):
    """A subsequence of a cell path whose straight moves stay in the sight mask (greedy, the
    farthest visible cell by exponential search and bisection); ends and every cell that is
    not in the mask are kept."""
    n = len(cells)
    if n <= 2:
        return cells
    keep, i = [0], 0
    while i < n - 1:
        good = i + 1
        if mask[tuple(cells[i])]:
            k = 1
            while i + 2 * k < n and _sight_ok(mask, cells[i], cells[i + 2 * k]):
                good, k = i + 2 * k, 2 * k
            if i + 2 * k >= n and good < n - 1 and _sight_ok(mask, cells[i], cells[n - 1]):
                good = n - 1
            else:
                lo, hi = good, min(i + 2 * k, n - 1)
                while hi - lo > 1:
                    mid = (lo + hi) // 2
                    if _sight_ok(mask, cells[i], cells[mid]):
                        lo = mid
                    else:
                        hi = mid
                good = lo
        keep.append(good)
        i = good
    return cells[np.array(keep)]


def _layer_row(level, k, p, heading_shift, cur_q):
    if level.scn.dim == 2:
        return np.array([p[0], p[1], level.enc[k][0] + heading_shift])
    q = level.enc[k] if cur_q is None else _nearest_equivalent(level.enc[k], cur_q)
    return np.concatenate([p, q])


_FLIPS = Rotation.from_rotvec(np.vstack([np.zeros(3), np.pi * np.eye(3)]))


def _nearest_equivalent(q, ref):
    """Of the body-equivalent attitudes ``q * flip`` (pi about a body axis: the same occupied
    set), the one nearest ``ref``, sign-aligned with it (so slerp takes the short way)."""
    if ref is None:
        return np.asarray(q, float)
    cands = Rotation.from_quat(q) * _FLIPS
    ang = (Rotation.from_quat(ref).inv() * cands).magnitude()
    out = cands[int(np.argmin(ang))].as_quat()
    return out if np.dot(out, ref) >= 0 else -out


def _start_shift(scn, level, k_s):
    return float(scn.start[2] - level.enc[k_s][0]) if scn.dim == 2 else 0.0


def _layer_index(level, enc):
    """The layer whose orientation is ``enc`` (start/goal layers are always present)."""
    if level.scn.dim == 2:
        d = np.abs(np.mod(level.enc[:, 0] - np.mod(enc[0], np.pi) + np.pi / 2, np.pi) - np.pi / 2)
        return int(np.argmin(d))
    ang = (Rotation.from_quat(level.enc).inv() * Rotation.from_quat(enc)).magnitude()
    return int(np.argmin(ang))


def lattice_search(scenario, *, deadline=None, min_spacing=None, max_cells=None, margin=0.0):
    """Search the certified C-space lattice, coarse to fine, for a start-goal path.

    Parameters
    ----------
    scenario : Scenario
        Start and goal must be collision-free (the caller's endpoint checks).
    deadline : float, optional
        ``time.perf_counter()`` value at which to stop.
    min_spacing : float, optional
        Finest grid spacing (metres); default 1/16 of the robot's shortest semi-axis.
    max_cells : int, optional
        Budget on grid cells times orientation layers per level.
    margin : float
        Clearance every move must keep (metres); lowered to 0.9 of the start's or the goal's
        own clearance where that is smaller (no path can do better there).

    Returns
    -------
    LatticeResult
    """
    scn = scenario
    dim = scn.dim
    rob = scn.robot
    r_min = float(np.min(rob.axes))
    span = scn.upper - scn.lower
    min_spacing = r_min / 16.0 if min_spacing is None else float(min_spacing)
    max_cells = _MAX_CELLS[dim] if max_cells is None else int(max_cells)
    # Start coarse enough that the first level is cheap, never coarser than the robot.
    target = 60_000 if dim == 2 else 100_000
    s = max(min(r_min / 2.0, float(np.min(span)) / 4.0), (np.prod(span) / target) ** (1.0 / dim))
    s = min(s, 2.0 * r_min)
    n_uniform = 16 if dim == 2 else 8
    start = np.asarray(scn.start, float)
    free_goal = scn.goal_orientation is None
    goal_row = np.asarray(scn.goal, float) if not free_goal else None
    eye = np.eye(dim, dtype=int)
    s_corners = [np.zeros(dim, int)] + [e for e in eye] + [-e for e in eye]
    g_corners = [np.array(c) for c in np.ndindex(*([2] * dim))]
    c_start = float(_exact_clearance(scn, start[None])[0])
    c_start_obs = float(_exact_clearance(scn, start[None], walls=False)[0])
    if free_goal:
        c_goal = 0.0 if margin <= 0 else float(_exact_clearance(scn, _goal_rows(scn, 16)).max())
    else:
        c_goal = float(_exact_clearance(scn, goal_row[None])[0])
    margin = max(0.0, min(float(margin), 0.9 * c_start, 0.9 * c_goal))
    last = LatticeResult(None, s, 0, 0, "resolution")
    level_no = 0
    own = [np.asarray(scn.start_position, float)]
    gaps = _gap_anchors(scn, _N_ANCHORS[dim])
    while True:
        # 2D levels are cheap: the start's grid, then the gaps'. A 3D level costs seconds:
        # past the first, one grid through the tightest gap (the start hooks on like the goal).
        anchors = own + gaps if (dim == 2 or level_no == 0 or not gaps) else gaps[:1]
        grid = _Grid(scn.lower, scn.upper, scn.start_position, s)
        n_layers = len(_layers(scn, n_uniform)[0])
        if grid.size * n_layers > max_cells:
            return LatticeResult(None, last.spacing, last.orientations, level_no, "cells")
        level_no += 1
        for anchor in anchors:
            try:
                level = _Level(scn, s, n_uniform, deadline, margin, origin=anchor)
            except TimeoutError:
                return LatticeResult(None, last.spacing, last.orientations, level_no, "time")
            k_s = _layer_index(level, start[dim:] if dim == 3 else start[2:])
            # On the start's own grid the start is a node; on a gap's grid it hooks on like
            # the goal.
            corners = s_corners if anchor is own[0] else g_corners
            s_hooks = _hooks(level, start, [c_start_obs], [k_s], corners)
            if free_goal:
                ks = list(range(level.K))
                g_rows = np.array([_pose_row(dim, scn.goal_position, level.enc[k]) for k in ks])
            else:
                ks = [_layer_index(level, goal_row[dim:] if dim == 3 else goal_row[2:])]
                g_rows = goal_row[None]
            c_goal_obs = _exact_clearance(scn, g_rows, walls=False)
            g_hooks = _hooks(level, g_rows[0], c_goal_obs, ks, g_corners)
            cpath = _component_path(level, s_hooks, g_hooks) if s_hooks and g_hooks else None
            if cpath is not None:
                if free_goal:
                    comp = cpath[-2]
                    k_g = next(h[1] for h in g_hooks if h[0] == comp)
                    g_row = g_rows[k_g]
                else:
                    g_row = goal_row
                rows = _reconstruct(level, cpath, s_hooks, g_hooks, start, g_row, k_s)
                return LatticeResult(_dedupe(rows, dim), s, level.K, level_no, "", margin)
            if deadline is not None and time.perf_counter() > deadline:
                return LatticeResult(None, s, level.K, level_no, "time")
        last = LatticeResult(None, s, level.K, level_no, "resolution")
        if s / 2.0 < min_spacing * (1 - 1e-9):
            return last
        s /= 2.0
        n_uniform = min(2 * n_uniform, 64 if dim == 2 else 32)


def _gap_anchors(scn, n):
    """Grid origins at the middle of the tightest gaps between obstacles the robot's minor axis
    fits through: a grid through a gap's middle has a row on its centre line, where a tight
    passage's free band lies (a grid anchored elsewhere may straddle the band)."""
    if len(scn.obstacles) < 2 or n <= 0:
        return []
    # Only pairs closer than the body's diameter count: a KD-tree finds them (memory grows
    # with the pairs found, not with the square of the obstacles).
    _, res = pairwise_distances(scn.obstacles, max_distance=2.0 * scn.robot.bounding_radius)
    r_min = float(np.min(scn.robot.axes))
    slack = res.distance - 2.0 * r_min
    ok = (~res.overlap) & (slack > 0) & (res.distance < 2.0 * scn.robot.bounding_radius)
    order = np.flatnonzero(ok)[np.argsort(slack[ok])]
    out = []
    for i in order:
        m = res.midpoint[i]
        if all(np.linalg.norm(m - a) > r_min for a in out):
            out.append(m)
        if len(out) == n:
            break
    return out


def _goal_rows(scn, n):
    """Goal poses at ``n`` sampled orientations (a free goal orientation)."""
    if scn.dim == 2:
        th = np.arange(n) * (np.pi / n)
        return np.column_stack([np.tile(scn.goal_position, (n, 1)), th])
    q = Rotation.from_euler(
        "ZYX", np.column_stack([np.arange(n) * np.pi / n, 0 * np.arange(n), 0 * np.arange(n)])
    ).as_quat()
    return np.column_stack([np.tile(scn.goal_position, (n, 1)), q])


def _dedupe(rows, dim):
    keep = np.r_[True, np.any(np.abs(np.diff(rows, axis=0)) > 1e-12, axis=1)]
    return rows[keep]
