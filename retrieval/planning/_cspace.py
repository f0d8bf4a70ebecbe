"""C-space geometry of the lattice stage: certified clearance bounds, orientation layers, and
each layer's free cells (the Minkowski-sum half-spaces filled by exact scan lines).

For orientation ``R`` the C-obstacle of obstacle ``O`` is ``O (+) (-R B)``, with support
``h_O(u) + h_B(-R^T u)`` (closed form for SQs). For any unit ``u`` and position ``p``,
``u . p - h_C(u)`` is a lower bound on ``dist(p, C)``, the distance between the body at
``(p, R)`` and ``O``. The maximum over a set of directions (uniform ones, the world axes, the
face normals of the obstacle and of the rotated body) is a certified lower bound ``g(p, R)`` on
the body clearance, which :func:`lower_bound_clearance` tightens per pair by a pattern search
on the sphere (every direction it tries is a valid bound). The walls give an exact bound from
the body's support along the box normals. :func:`_layer_free` marks, per layer, the cells whose
bound exceeds a threshold: ``{g <= t}`` of one convex C-obstacle is a convex polytope, filled
row by row from its half-spaces by a compiled kernel.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.geometry import SQArray, support_local
from retrieval.validation import body_clearances, pose_rotations

__all__ = ["lower_bound_clearance", "warm_up"]

_N_DIRS = {2: 64, 3: 96}  # uniform directions of the pointwise bound, refined by pattern search
# Fewer for the layer masks, where every scan line pays for each direction: the bound's error
# from the direction step is second order for curved boundaries and face normals are always
# added for flat ones, so a coarser set only costs clearance well below the grid spacing.
_N_DIRS_MASK = {2: 48, 3: 64}
_REFINE_STEPS = 5  # pattern-search steps that tighten the pointwise clearance bound
_AXIS_TOL = 1e-9  # headings closer than this (radians) are one layer
_MAX_SPECIAL = 34  # start, goal and obstacle-axis headings added to the uniform ones (2D)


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


def warm_up():
    """Compile (or load from the cache) the scan-line kernel on a tiny problem, so that the
    first escalation of a process does not pay for it (run by the set-up script)."""
    free = np.ones((4, 4, 1), bool)
    dirs = np.array([[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]])
    h = np.full((1, 4), 1.0)
    lo = np.zeros((1, 2), np.int64)
    hi = np.array([[3, 0]], np.int64)
    _compiled_scanline_fill()(free, dirs, h, np.zeros(3), 1.0, lo, hi)
