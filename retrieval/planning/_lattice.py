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

Cells. A grid of spacing ``s`` anchored at the start position (so the start is a lattice node).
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

from retrieval.geometry import SQArray, pairwise_distances, support_local
from retrieval.validation import body_clearances, densify, pose_rotations

__all__ = ["LatticeResult", "lattice_search", "lower_bound_clearance", "shortcut_path"]

_N_DIRS = {2: 64, 3: 96}  # uniform directions of the pointwise bound, refined by pattern search
# Fewer for the layer masks, where every scan line pays for each direction: the bound's error
# from the direction step is second order for curved boundaries and face normals are always
# added for flat ones, so a coarser set only costs clearance well below the grid spacing.
_N_DIRS_MASK = {2: 48, 3: 64}
_MAX_CELLS = {2: 40_000_000, 3: 60_000_000}
_REFINE_STEPS = 5  # pattern-search steps that tighten the pointwise clearance bound
# Shortcuts are screened with a coarse bound (few uniform directions, plus the face normals
# and axes, exact for box-like shapes); one that misses its certificate by more than
# _REFINE_WORTH times the shortest semi-axis is rejected without the refined bound (which gains
# less than that on the scenes measured), a nearer miss is decided by the refined bound.
_COARSE_DIRS = 16
_REFINE_WORTH = 0.25
_N_ANCHORS = {2: 2, 3: 1}  # tight gaps whose middles anchor extra grids at each level
_SIGHT_STEP = 0.125  # cells between the samples of a string-pulled move
_AXIS_TOL = 1e-9  # headings closer than this (radians) are one layer
_MAX_SPECIAL = 34  # start, goal and obstacle-axis headings added to the uniform ones (2D)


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


# -- directions and supports -------------------------------------------------------------------
def _uniform_dirs(dim, n):
    if dim == 2:
        a = np.arange(n) * (2.0 * np.pi / n)
        return np.column_stack([np.cos(a), np.sin(a)])
    # Fibonacci sphere: near-uniform, deterministic.
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _dir_spacing(dim, n):
    """Typical angle between neighbouring uniform directions (radians)."""
    return 2.0 * np.pi / n if dim == 2 else float(np.sqrt(4.0 * np.pi / n))


def _around(u, step):
    """Directions at angle ``step`` around each unit row of ``u`` (shape (p, d)); (p, c, d)."""
    p, d = u.shape
    if d == 2:
        t = np.column_stack([-u[:, 1], u[:, 0]])
        offs = np.stack([t, -t], axis=1)
    else:
        ref = np.where(np.abs(u[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
        t1 = np.cross(u, ref)
        t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
        t2 = np.cross(u, t1)
        r = np.sqrt(0.5)
        offs = np.stack(
            [t1, -t1, t2, -t2, r * (t1 + t2), r * (t1 - t2), -r * (t1 + t2), r * (t2 - t1)], 1
        )
    return np.cos(step) * u[:, None] + np.sin(step) * offs


def _support(S, idx, U, points=False):
    """Support values (and, with ``points``, support points) of shapes ``S[idx]`` in world
    directions ``U``.

    Parameters
    ----------
    S : SQArray
    idx : ndarray of int, shape (...)
    U : ndarray, shape (..., n, d)

    Returns
    -------
    h : ndarray, shape (..., n)
    x : ndarray, shape (..., n, d), only with ``points``
    """
    R = S.rotation[idx]
    a = S.axes[idx][..., None, :]
    w = (U @ R) * a
    eps = np.broadcast_to(S.eps[idx][..., None, :], w.shape[:-1] + (2,))
    h, y = support_local(w, eps)
    c = S.center[idx][..., None, :]
    h = h + np.sum(U * c, axis=-1)
    if not points:
        return h
    return h, (y * a) @ np.swapaxes(R, -1, -2) + c


def _body_support(robot, R, U, points=False):
    """Support of the robot body rotated by ``R`` (shape (..., d, d)) in directions ``U``
    (shape (..., n, d)), centred at the origin; shape (..., n) (and the points, (..., n, d),
    with ``points``)."""
    a = np.asarray(robot.axes, float)
    w = (U @ R) * a
    eps = np.broadcast_to(robot.eps_array, w.shape[:-1] + (2,))
    h, y = support_local(w, eps)
    if not points:
        return h
    return h, (y * a) @ np.swapaxes(R, -1, -2)


def _pair_dirs(U, obs_R, body_R):
    """Directions per (obstacle, orientation) pair: the uniform ones, the world axes (exact row
    bounds for the scan lines) and both shapes' face normals.

    Parameters
    ----------
    U : ndarray, shape (n, d)
    obs_R, body_R : ndarray, shapes (..., d, d), broadcast against each other

    Returns
    -------
    ndarray, shape (..., n + 6 d, d)
    """
    d = U.shape[1]
    lead = np.broadcast_shapes(obs_R.shape[:-2], body_R.shape[:-2])
    E = np.eye(d)
    fo = np.swapaxes(obs_R, -1, -2)  # rows: the obstacle's axes in the world
    fb = np.swapaxes(body_R, -1, -2)
    parts = [
        np.broadcast_to(U, lead + U.shape),
        np.broadcast_to(np.concatenate([E, -E]), lead + (2 * d, d)),
        np.broadcast_to(np.concatenate([fo, -fo], axis=-2), lead + (2 * d, d)),
        np.broadcast_to(np.concatenate([fb, -fb], axis=-2), lead + (2 * d, d)),
    ]
    return np.concatenate(parts, axis=-2)


def lower_bound_clearance(scenario, poses, n_dirs=None, walls=True, refine=True):
    """Certified lower bound on the robot body's clearance at each pose (obstacles and walls).

    Parameters
    ----------
    scenario : Scenario
    poses : array-like, shape (n, 3) or (n, 7)
    n_dirs : int, optional
        Uniform directions (default 64 in 2D, 96 in 3D; face normals and the world axes are
        always added, and a pattern search refines the best one per pair).
    walls : bool
        Include the workspace walls (exact) in the minimum.
    refine : bool
        Tighten each pair's bound by a pattern search around its best sampled direction.

    Returns
    -------
    ndarray, shape (n,)
        Never above the exact clearance (distance to the nearest obstacle or wall, negative
        bounds mean the bound is not informative).
    """
    P = np.asarray(poses, float)
    dim = scenario.dim
    R = pose_rotations(P, dim)
    walls = _wall_clearance(scenario, P[:, :dim], R) if walls else np.full(len(P), np.inf)
    if not scenario.obstacles:
        return walls
    S = SQArray.from_shapes(scenario.obstacles)
    U = _uniform_dirs(dim, n_dirs or _N_DIRS[dim])
    pos = P[:, :dim]
    # Only obstacles whose bounding ball comes closer than the best bound so far can hold the
    # minimum: bound those (two rounds: the first round's minimum admits the rest).
    r_obs = np.linalg.norm(S.axes, axis=1)
    gap = np.linalg.norm(pos[:, None] - S.center[None], axis=-1) - r_obs[None]
    gap -= scenario.robot.bounding_radius
    vals = gap.copy()
    done = np.zeros(gap.shape, bool)
    best = np.minimum(walls, gap.min(axis=1))
    for _ in range(2):
        ip, io = np.nonzero(~done & (gap <= np.maximum(best, 0.0)[:, None] + 1e-12))
        if not len(ip):
            break
        dirs = _pair_dirs(U, S.rotation[io], R[ip])  # (p, n, d)
        hC = _support(S, io, dirs) + _body_support(scenario.robot, R[ip], -dirs)
        lb_all = np.sum(dirs * pos[ip][:, None], axis=-1) - hC
        best_j = lb_all.argmax(axis=1)
        lb = lb_all[np.arange(len(ip)), best_j]
        u = dirs[np.arange(len(ip)), best_j]
        # Pattern search on the sphere around the best sampled direction, the step halving
        # from the sampling spacing: every direction gives a valid bound, the search only
        # moves towards the separating one (it matters in 3D, where sampling is sparse).
        step = _dir_spacing(dim, len(U))
        for _ in range(_REFINE_STEPS if refine else 0):
            cand = _around(u, step)  # (p, c, d)
            hc = _support(S, io, cand) + _body_support(scenario.robot, R[ip], -cand)
            lc = np.sum(cand * pos[ip][:, None], axis=-1) - hc
            k = lc.argmax(axis=1)
            lk = lc[np.arange(len(ip)), k]
            better = lk > lb
            lb = np.where(better, lk, lb)
            u = np.where(better[:, None], cand[np.arange(len(ip)), k], u)
            step /= 2.0
        vals[ip, io] = lb
        done[ip, io] = True
        best = np.minimum(walls, np.where(done, vals, np.inf).min(axis=1))
    return np.minimum(best, np.where(done, np.inf, gap).min(axis=1))


def _wall_clearance(scenario, pos, R):
    """Exact distance from the rotated body at ``pos`` to the workspace walls; shape (n,)."""
    dim = scenario.dim
    E = np.eye(dim)
    ext_hi = _body_support(scenario.robot, R, np.broadcast_to(E, (len(R), dim, dim)))
    ext_lo = _body_support(scenario.robot, R, np.broadcast_to(-E, (len(R), dim, dim)))
    lo = pos - ext_lo - scenario.lower
    hi = scenario.upper - pos - ext_hi
    return np.minimum(lo.min(axis=1), hi.min(axis=1))


# -- orientation layers ------------------------------------------------------------------------
def _headings_2d(scenario, n_uniform):
    """Layer headings in [0, pi), sorted, and the index of the start heading."""
    rob = scenario.robot
    long_y = rob.axes[1] > rob.axes[0]
    special = [scenario.start[2]]
    if scenario.goal_orientation is not None:
        special.append(float(scenario.goal_orientation))
    # Corridors run along elongated obstacles: headings that put the long axis along their axes
    # (the most elongated first, a bounded number of layers).
    obs = sorted(scenario.obstacles, key=lambda o: -max(o.a, o.b) / min(o.a, o.b))
    for o in obs:
        if len(special) >= _MAX_SPECIAL:
            break
        for phi in (o.theta, o.theta + np.pi / 2):
            special.append(phi - (np.pi / 2 if long_y else 0.0))
    th = np.concatenate([np.arange(n_uniform) * (np.pi / n_uniform), np.mod(special, np.pi)])
    th = np.sort(np.mod(th, np.pi))
    keep = np.r_[True, np.diff(th) > _AXIS_TOL]
    th = th[keep]
    if np.pi - th[-1] + th[0] <= _AXIS_TOL:
        th = th[:-1]
    return th


def _layers(scenario, n_uniform):
    """Orientation layers: rotations (K, d, d), their pose encodings (K, 1|4), and the rotation
    links (pairs of layer indices, the angle between them, the heading offset of the link)."""
    if scenario.dim == 2:
        th = _headings_2d(scenario, n_uniform)
        K = len(th)
        a = np.arange(K)
        b = (a + 1) % K
        ang = np.where(b > a, th[b] - th[a], th[b] + np.pi - th[a])
        offset = np.where(b > a, 0.0, np.pi)  # heading added when going a -> b
        c, s = np.cos(th), np.sin(th)
        R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
        return R, th[:, None], np.column_stack([a, b]), ang, offset
    quats = _attitudes_3d(scenario, n_uniform)
    rots = Rotation.from_quat(quats)
    K = len(quats)
    ii, jj = np.triu_indices(K, 1)
    rel = (rots[ii].inv() * rots[jj]).magnitude()
    # Symmetric bodies: the nearest of the equivalent rotations (pi about a body axis).
    flips = [Rotation.from_rotvec(np.pi * e) for e in np.eye(3)]
    for f in flips:
        rel = np.minimum(rel, (rots[ii].inv() * rots[jj] * f).magnitude())
    max_link = np.deg2rad(50.0)
    sel = rel <= max_link
    links = np.column_stack([ii[sel], jj[sel]])
    return rots.as_matrix(), quats, links, rel[sel], np.zeros(sel.sum())


def _attitudes_3d(scenario, level_n):
    """3D attitude set: start, goal, and body frames with the long axis along world axes and
    diagonals, rolled about it; grows with the level."""
    out = [np.asarray(scenario.start[3:], float)]
    if scenario.goal_orientation is not None:
        out.append(np.asarray(scenario.goal_orientation, float))
    n_yaw = max(4, level_n // 4)
    n_roll = 4 if level_n < 32 else 6
    eul = []
    for pitch in (0.0, np.pi / 4, -np.pi / 4, np.pi / 2):
        yaws = [0.0] if abs(pitch) == np.pi / 2 else np.arange(n_yaw) * (np.pi / n_yaw)
        for yaw in yaws:
            for roll in np.arange(n_roll) * (np.pi / n_roll):
                eul.append((yaw, pitch, roll))
    # Map the body's longest/middle/shortest axes onto world x/y/z, then apply the Euler sets.
    ax = np.argsort(scenario.robot.axes)
    M = np.zeros((3, 3))
    M[:, ax[2]], M[:, ax[1]], M[:, ax[0]] = np.eye(3)
    if np.linalg.det(M) < 0:
        M[:, ax[0]] *= -1.0
    B = Rotation.from_matrix(M)
    R = Rotation.from_euler("ZYX", np.array(eul)) * B
    out = np.vstack([np.array(out), R.as_quat()])
    # Drop near-duplicates (the body is symmetric under pi-rotations about its axes).
    rots = Rotation.from_quat(out)
    keep = [0]
    for i in range(1, len(out)):
        d = (rots[keep].inv() * rots[i]).magnitude()
        if d.min() > 1e-6:
            keep.append(i)
    return out[keep]


# -- one layer's free cells --------------------------------------------------------------------
class _Grid:
    """An axis-aligned grid of spacing ``s`` through ``origin``, inside the workspace box."""

    def __init__(self, lower, upper, origin, s):
        self.s = float(s)
        i0 = np.ceil((lower - origin) / s - 1e-9).astype(int)
        i1 = np.floor((upper - origin) / s + 1e-9).astype(int)
        self.first = origin + i0 * s
        self.shape = tuple(int(v) for v in np.maximum(i1 - i0 + 1, 1))

    def index(self, p):
        return tuple(int(v) for v in np.rint((np.asarray(p) - self.first) / self.s))

    def point(self, idx):
        return self.first + np.asarray(idx, float) * self.s

    def inside(self, idx):
        return all(0 <= i < n for i, n in zip(idx, self.shape, strict=True))

    @property
    def size(self):
        return int(np.prod(self.shape))


def _layer_free(scenario, grid, S, U, R, thresholds):
    """Cells of one orientation layer whose certified clearance exceeds each threshold.

    Parameters
    ----------
    S : SQArray or None
        The obstacles.
    R : ndarray, shape (d, d)
    thresholds : sequence of float

    Returns
    -------
    list of ndarray of bool, each of grid.shape
    """
    dim = scenario.dim
    E = np.eye(dim)
    ext_hi = _body_support(scenario.robot, R, E)
    ext_lo = _body_support(scenario.robot, R, -E)
    out = []
    if S is not None:
        m = len(S.center)
        dirs = _pair_dirs(U, S.rotation, R[None])  # (m, n, d)
        hC = _support(S, np.arange(m), dirs) + _body_support(scenario.robot, R, -dirs)
    for t in thresholds:
        free = np.ones(grid.shape, bool)
        for ax in range(dim):
            x = grid.first[ax] + np.arange(grid.shape[ax]) * grid.s
            lo_gap = x - ext_lo[ax] - scenario.lower[ax]
            ok = np.minimum(lo_gap, scenario.upper[ax] - x - ext_hi[ax])
            view = [1] * dim
            view[ax] = grid.shape[ax]
            free &= (ok > t).reshape(view)
        if S is not None:
            _clear_polytopes(free, grid, dirs, hC + t)
        out.append(free)
    return out


def _clear_polytopes(free, grid, dirs, h):
    """Clear the cells of ``free`` inside any polytope ``{p : dirs_i . p <= h_i}``.

    Parameters
    ----------
    free : ndarray of bool, grid.shape (modified)
    dirs : ndarray, shape (m, n, d); includes the world axes +-e (exact row bounds)
    h : ndarray, shape (m, n)
    """
    m, n, d = dirs.shape
    s, first, shape = grid.s, grid.first, grid.shape
    # Row ranges (grid axes 1..d-1) of each polytope from its support along +-e (exact: the
    # directions include the world axes).
    lo = np.zeros((m, 2), np.int64)
    hi = np.zeros((m, 2), np.int64)
    for ax in range(1, d):
        up = np.where(np.abs(dirs[:, :, ax] - 1.0) < 1e-12, h, np.inf).min(axis=1)
        dn = np.where(np.abs(dirs[:, :, ax] + 1.0) < 1e-12, h, np.inf).min(axis=1)
        lo[:, ax - 1] = np.clip(np.ceil((-dn - first[ax]) / s - 1e-12), 0, shape[ax])
        hi[:, ax - 1] = np.clip(np.floor((up - first[ax]) / s + 1e-12), -1, shape[ax] - 1)
    if d == 2:
        D3 = np.concatenate([dirs, np.zeros((m, n, 1))], axis=2)
        f3 = np.r_[first, 0.0]
        view = free[:, :, None]
    else:
        D3, f3, view = dirs, np.asarray(first, float), free
    kernel = _compiled_scanline_fill()
    kernel(view, np.ascontiguousarray(D3), np.ascontiguousarray(h), f3, float(s), lo, hi)


_KERNELS = {}


def _compiled_scanline_fill():
    if "fill" not in _KERNELS:
        # Deferred: importing numba costs about 0.4 s of every planning process's start, and
        # only this stage (run when the roadmap fails) needs it.
        from numba import njit

        _KERNELS["fill"] = njit(cache=True, nogil=True)(_scanline_fill)
    return _KERNELS["fill"]


def _scanline_fill(free, dirs, h, first, s, lo, hi):
    """For every polytope and every grid line along axis 0 that crosses its row range, the
    exact interval of the line inside ``{p : dirs . p <= h}``, cleared in ``free``
    (shape (n0, n1, n2); a 2D grid has n2 = 1 and zero third direction components)."""
    m, n, _ = dirs.shape
    n0 = free.shape[0]
    for i in range(m):
        for j in range(lo[i, 0], hi[i, 0] + 1):
            y = first[1] + j * s
            for k in range(lo[i, 1], hi[i, 1] + 1):
                z = first[2] + k * s
                x_lo, x_hi = -np.inf, np.inf
                empty = False
                for q in range(n):
                    ux = dirs[i, q, 0]
                    rhs = h[i, q] - dirs[i, q, 1] * y - dirs[i, q, 2] * z
                    if ux > 1e-12:
                        x_hi = min(x_hi, rhs / ux)
                    elif ux < -1e-12:
                        x_lo = max(x_lo, rhs / ux)
                    elif rhs < 0.0:
                        empty = True
                        break
                if empty or x_lo > x_hi:
                    continue
                a = max(int(np.ceil((x_lo - first[0]) / s - 1e-12)), 0)
                b = min(int(np.floor((x_hi - first[0]) / s + 1e-12)), n0 - 1)
                for c in range(a, b + 1):
                    free[c, j, k] = False


# -- the search --------------------------------------------------------------------------------
def _exact_clearance(scenario, poses, walls=True):
    """Exact body clearance (obstacles, and walls unless ``walls`` is False) at pose rows,
    shape (n,)."""
    P = np.asarray(poses, float)
    R = pose_rotations(P, scenario.dim)
    if walls:
        walls = _wall_clearance(scenario, P[:, : scenario.dim], R)
    else:
        walls = np.full(len(P), np.inf)
    if not scenario.obstacles:
        return walls
    body = body_clearances(scenario.robot, scenario.obstacles, P, scenario.dim).min(axis=1)
    return np.minimum(walls, body)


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
    pairs, res = pairwise_distances(scn.obstacles)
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


def shortcut_path(scenario, rows, spacing, deadline=None, margin=0.0):
    """Greedy shortcuts of a lattice path, each certified like a lattice move.

    A candidate segment is densified (translation steps <= ``spacing / 2``, rotation steps
    moving no body point more than ``spacing / 2``) and accepted when every pair of neighbouring
    poses has lower-bound clearances summing above the body displacement between them (plus
    twice ``margin``). From each kept row, the candidate ends are tested in batches (one bound
    evaluation per batch): far ends first, then the ends between the farthest success and the
    first failure beyond it.

    Parameters
    ----------
    rows : ndarray, shape (n, 3) or (n, 7)
        A lattice path (consecutive rows are certified moves).

    Returns
    -------
    ndarray, shape (k, 3) or (k, 7), a subsequence of ``rows``.
    """
    dim = scenario.dim
    rb = scenario.robot.bounding_radius
    r_min = float(np.min(scenario.robot.axes))
    step = spacing / 2.0
    angle = step / rb

    def ok_many(i, js):
        """Which of the segments ``rows[i] -> rows[j]`` are certified."""
        Ds = [densify(rows[[i, j]], dim, step, angle) for j in js]
        D = np.concatenate(Ds)
        seg = np.repeat(np.arange(len(js)), [len(d) for d in Ds])
        same = seg[1:] == seg[:-1]
        move = np.linalg.norm(np.diff(D[:, :dim], axis=0), axis=1)
        if dim == 2:
            turn = np.abs(np.diff(D[:, 2]))
        else:
            Q = D[:, 3:] / np.linalg.norm(D[:, 3:], axis=1, keepdims=True)
            turn = 2.0 * np.arccos(np.clip(np.abs(np.sum(Q[1:] * Q[:-1], axis=1)), 0.0, 1.0))
        need = move + rb * turn + 2.0 * margin
        g = lower_bound_clearance(scenario, D, n_dirs=_COARSE_DIRS, refine=False)
        worst = _segment_min(g[1:] + g[:-1] - need, seg[1:], same, len(js))
        # Near misses get the refined (tighter) bound; clear failures are not worth it.
        redo = (worst <= 0) & (worst >= -_REFINE_WORTH * r_min)
        if redo.any():
            sel = redo[seg]
            g2 = np.full(len(D), -np.inf)
            g2[sel] = lower_bound_clearance(scenario, D[sel])
            worst2 = _segment_min(g2[1:] + g2[:-1] - need, seg[1:], same, len(js))
            worst = np.where(redo, worst2, worst)
        return worst > 0

    # Straight runs of lattice moves are certified as a whole (every node on them is): keep
    # only the rows where the move changes, and treat each run as one certified segment.
    step_dir = np.diff(rows, axis=0)
    step_dir /= np.maximum(np.abs(step_dir).max(axis=1, keepdims=True), 1e-300)
    turn_at = np.flatnonzero(np.any(np.abs(np.diff(step_dir, axis=0)) > 1e-9, axis=1)) + 1
    rows = rows[np.r_[0, turn_at, len(rows) - 1]]
    n = len(rows)
    out, i = [0], 0
    while i < n - 1:
        if deadline is not None and time.perf_counter() > deadline:
            out.extend(range(i + 1, n))
            break
        good, bad, k = i + 1, n, 1
        while good < n - 1:  # far ends in growing batches, up to the first failure
            far = np.unique(np.minimum(i + 2 ** np.arange(k, k + 3), n - 1))
            far = far[far > good]
            res = ok_many(i, far)
            if not res.all():
                first_fail = int(np.argmin(res))
                good = int(far[:first_fail].max()) if first_fail else good
                bad = int(far[first_fail])
                break
            good = int(far.max())
            k += 3
        for _ in range(2):  # then between the last success and the first failure
            if bad - good <= 1:
                break
            mid = np.unique(np.linspace(good, bad, 7)[1:-1].astype(int))
            mid = mid[(mid > good) & (mid < bad)]
            res = ok_many(i, mid)
            if res.any():
                good = int(mid[res].max())
            fails = mid[~res & (mid > good)]
            bad = int(fails.min()) if len(fails) else bad
        out.append(good)
        i = good
    return rows[np.array(out)]


def _segment_min(vals, seg, same, n):
    """Minimum of ``vals`` per segment id (entries where ``same`` is False straddle two
    segments and are ignored); +inf for a segment without entries."""
    out = np.full(n, np.inf)
    np.minimum.at(out, seg[same], vals[same])
    return out


def warm_up():
    """Compile (or load from the cache) the scan-line kernel on a tiny problem, so that the
    first escalation of a process does not pay for it (run by the set-up script)."""
    free = np.ones((4, 4, 1), bool)
    dirs = np.array([[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]])
    h = np.full((1, 4), 1.0)
    lo = np.zeros((1, 2), np.int64)
    hi = np.array([[3, 0]], np.int64)
    _compiled_scanline_fill()(free, dirs, h, np.zeros(3), 1.0, lo, hi)
