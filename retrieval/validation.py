"""The one independent check every planner's output must pass.

A path is densified (at most ``max_step`` metres and ``max_angle`` radians between checked poses)
and the exact robot shape is tested at every pose against every original obstacle with the
certified distance code, plus the workspace box. No planner's own success flag is trusted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.errors import ValidationError
from retrieval.geometry import SQArray, distances, gauge_local, point_pair_distances, rot2

__all__ = [
    "densify",
    "pose_rotations",
    "body_clearances",
    "PathCheck",
    "check_path",
    "path_metrics",
]

DEFAULT_MAX_STEP = 1e-3
DEFAULT_MAX_ANGLE = np.deg2rad(0.5)


def _as_poses(poses, dim):
    P = np.asarray(poses, dtype=float)
    n = 3 if dim == 2 else 7
    if P.ndim != 2 or P.shape[1] != n or len(P) < 1:
        raise ValidationError("poses", f"shape {P.shape}", f"expected (n >= 1, {n})")
    if not np.all(np.isfinite(P)):
        raise ValidationError("poses", "non-finite", "poses must be finite")
    if dim == 3 and np.any(np.linalg.norm(P[:, 3:], axis=1) < 1e-12):
        raise ValidationError("poses", "zero quaternion", "quaternions must be non-zero")
    return P


def _quat_mul(a, b):
    """Hamilton products of scalar-last quaternions, shapes (n, 4)."""
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.stack(
        [
            aw * bx + bw * ax + ay * bz - az * by,
            aw * by + bw * ay + az * bx - ax * bz,
            aw * bz + bw * az + ax * by - ay * bx,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=1,
    )


def _relative_quats(P):
    """Unit quaternions of the poses and of the rotations between consecutive ones,
    ``q_i^-1 q_(i+1)`` (what scipy's ``R[:-1].inv() * R[1:]`` gives, without its overhead on
    thousands of densified poses)."""
    Q = P[:, 3:] / np.linalg.norm(P[:, 3:], axis=1, keepdims=True)
    return Q, _quat_mul(Q[:-1] * np.array([-1.0, -1.0, -1.0, 1.0]), Q[1:])


def _segment_angles(P, dim):
    if dim == 2:
        return np.abs(np.diff(P[:, 2]))
    _, r = _relative_quats(P)
    return 2.0 * np.arctan2(np.linalg.norm(r[:, :3], axis=1), np.abs(r[:, 3]))


def densify(poses, dim, max_step=DEFAULT_MAX_STEP, max_angle=DEFAULT_MAX_ANGLE):
    """Insert poses so that consecutive ones differ by <= max_step and <= max_angle.

    2D headings are interpolated linearly as given (the path's own unwrapping decides the turning
    direction); 3D orientations by slerp.

    Parameters
    ----------
    poses : array-like, shape (n, 3) or (n, 7)

    Returns
    -------
    ndarray, shape (m, 3) or (m, 7), starting and ending with the given poses.
    """
    P = _as_poses(poses, dim)
    if len(P) == 1:
        return P.copy()
    step = np.linalg.norm(np.diff(P[:, :dim], axis=0), axis=1)
    ang = _segment_angles(P, dim)
    k = np.maximum(1, np.ceil(np.maximum(step / max_step, ang / max_angle)).astype(int))
    seg = np.repeat(np.arange(len(k)), k)
    t = (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)) / np.repeat(k, k)
    pos = P[seg, :dim] + t[:, None] * (P[seg + 1, :dim] - P[seg, :dim])
    if dim == 2:
        th = P[seg, 2] + t * (P[seg + 1, 2] - P[seg, 2])
        out = np.column_stack([pos, th])
    else:
        # Slerp from each pose along the shortest rotation to the next.
        Q, r = _relative_quats(P)
        r = np.where(r[:, 3:] < 0, -r, r)
        s = np.linalg.norm(r[:, :3], axis=1)
        angle = 2.0 * np.arctan2(s, r[:, 3])
        axis = r[:, :3] / np.where(s > 0, s, 1.0)[:, None]
        half = 0.5 * t * angle[seg]
        dq = np.column_stack([axis[seg] * np.sin(half)[:, None], np.cos(half)])
        out = np.column_stack([pos, _quat_mul(Q[seg], dq)])
    return np.vstack([out, P[-1:]])


def pose_rotations(poses, dim):
    """Rotation matrices of pose rows, shape (n, d, d)."""
    P = np.asarray(poses, float)
    return rot2(P[:, 2]) if dim == 2 else Rotation.from_quat(P[:, 3:]).as_matrix()


def body_clearances(robot, obstacles, poses, dim):
    """Exact distance from the robot body at each pose to each obstacle, shape (n, m).

    Overlapping pairs give 0. Pairs far apart (bounding-sphere gap above the nearest candidate)
    are filled with that lower bound instead of an exact query: the minimum per pose is exact.
    """
    return _body_clearances(robot, obstacles, poses, dim)


def _body_clearances(robot, obstacles, poses, dim, tol=1e-8, lower=False):
    """:func:`body_clearances` with GJK accuracy ``tol`` (relative to each pair's size);
    ``lower``: return GJK's certified lower bounds instead of its upper bounds."""
    P = np.asarray(poses, float)
    n, m = len(P), len(obstacles)
    if m == 0:
        return np.full((n, 0), np.inf)
    obs = SQArray.from_shapes(obstacles)
    pos = P[:, :dim]
    centre_gap = np.linalg.norm(pos[:, None] - obs.center[None], axis=-1)
    r_obs = np.array([o.bounding_radius for o in obstacles])
    lb = centre_gap - robot.bounding_radius - r_obs[None]
    ub = centre_gap[:, :] + 0.0  # any pair's centre distance bounds its distance from above
    need = lb <= np.min(ub, axis=1, keepdims=True)
    out = np.maximum(lb, 0.0)
    ip, io = np.nonzero(need)
    if ip.size:
        R = pose_rotations(P[ip], dim)
        body = SQArray.at_poses(robot, pos[ip], R)
        res = distances(body, obs.take(io), tol=tol)
        out[ip, io] = np.maximum(res.distance - res.gap, 0.0) if lower else res.distance
    return out


@dataclass(frozen=True)
class PathCheck:
    """Outcome of :func:`check_path`. ``reason`` is None when ``ok``.

    ``min_body_clearance`` and ``min_point_clearance`` are the minima over the densified poses,
    exact to ``certified_tol`` (each is the smallest exactly evaluated value, computed by GJK to
    a tenth of ``certified_tol`` (body: its certified lower bound), and every pose not evaluated
    exactly is certified to be no closer than that minus the remaining nine tenths).
    ``n_exact`` counts the poses whose body clearance was computed exactly.
    """

    ok: bool
    reason: str | None
    min_body_clearance: float
    min_point_clearance: float
    first_collision: int | None
    n_checked: int
    n_exact: int = 0
    certified_tol: float = 0.0

    def to_dict(self):
        return {
            "ok": self.ok,
            "reason": self.reason,
            "min_body_clearance": self.min_body_clearance,
            "min_point_clearance": self.min_point_clearance,
            "first_collision": self.first_collision,
            "n_checked": self.n_checked,
            "n_exact": self.n_exact,
            "certified_tol": self.certified_tol,
        }


def _motion_bound(D, dim, rho):
    """Cumulative bound on how far any body point moves along the densified path, shape (n,).

    A point at distance <= ``rho`` from the robot's centre moves by at most
    ``|dp| + rho * |dtheta|`` between consecutive poses, so ``|s[j] - s[i]|`` bounds the
    displacement of every body point between poses ``i`` and ``j``.
    """
    step = np.linalg.norm(np.diff(D[:, :dim], axis=0), axis=1) + rho * _segment_angles(D, dim)
    return np.concatenate([[0.0], np.cumsum(step)])


def _certified_minimum(n, s, exact, tol, stride):
    """Per-pose values ``f`` evaluated exactly only where a Lipschitz bound cannot certify them.

    ``f`` changes by at most ``|s[j] - s[i]|`` between poses ``i`` and ``j`` (1-Lipschitz in the
    motion bound ``s``). Anchors start every ``stride`` poses; a pose whose lower bound from its
    neighbouring anchors is below the current minimum minus ``tol`` (or below zero) becomes an
    anchor, until none is left.

    Returns
    -------
    values : ndarray, shape (n,)
        Exact where evaluated, NaN elsewhere.
    lower : ndarray, shape (n,)
        Certified lower bounds (equal to ``values`` where exact).
    """
    ((vals, lower),) = _certified_minima(n, [s], lambda idx: [exact(idx[0])], tol, stride)
    return vals, lower


def _certified_minima(n, bounds, exact, tol, stride):
    """:func:`_certified_minimum` for several quantities in lockstep.

    Each round, ``exact(list of index arrays)`` evaluates every quantity at its own poses of
    that round (one batched distance query for all of them); each quantity's sequence of
    rounds is exactly the one :func:`_certified_minimum` would run for it alone.

    Returns
    -------
    list of (values, lower), one per motion bound in ``bounds``.
    """
    k = len(bounds)
    vals = [np.full(n, np.nan) for _ in range(k)]
    lower = [None] * k
    first = np.unique(np.r_[np.arange(0, n, stride), n - 1])
    idx = [first] * k
    while any(i.size for i in idx):
        res = exact(idx)
        for q in range(k):
            if idx[q].size:
                vals[q][idx[q]] = res[q]
                lower[q], idx[q] = _uncertified(vals[q], bounds[q], tol)
    return list(zip(vals, lower, strict=True))


def _uncertified(vals, s, tol):
    """Lower bounds from the exact values so far and the poses they leave uncertified."""
    n = len(vals)
    known = np.flatnonzero(~np.isnan(vals))
    # Lower bound of every pose from the nearest exact pose on each side.
    pos = np.searchsorted(known, np.arange(n))
    left = known[np.clip(pos - 1, 0, len(known) - 1)]
    right = known[np.clip(pos, 0, len(known) - 1)]
    lower = np.maximum(vals[left] - np.abs(s - s[left]), vals[right] - np.abs(s - s[right]))
    lower[known] = vals[known]
    m = np.nanmin(vals)
    idx = np.flatnonzero(np.isnan(vals) & ((lower < m - tol) | (lower <= 0.0)))
    if idx.size and m <= 0.0:
        # A collision is known: only poses before the first one still matter.
        first = np.flatnonzero(vals <= 0.0)[0]
        idx = idx[idx < first]
    return lower, idx


class _ExactClearances:
    """Exact body and point clearances at densified poses, both in one batched GJK per call.

    Per pose only the obstacles that can be nearest are queried (bounding-sphere gap against
    the smallest centre distance), as in :func:`body_clearances` and :func:`_point_clearance`.
    Body values are GJK's certified lower bounds, point values its upper bounds (as before).
    Every solved pair's normal is kept: a later pose starts its GJK from the normal of the
    nearest solved pose with the same obstacle (a warm start; the result is certified either
    way), which saves most iterations between anchors.
    """

    def __init__(self, robot, obstacles, D, dim, tol):
        self.robot, self.D, self.dim, self.tol = robot, D, dim, tol
        self.obs = SQArray.from_shapes(obstacles)
        self.r_obs = np.array([o.bounding_radius for o in obstacles])
        self.m = len(obstacles)
        # Solved pairs per quantity: sorted keys pose * m + obstacle and their normals.
        self.keys = [np.zeros(0, np.int64), np.zeros(0, np.int64)]
        self.nrms = [np.zeros((0, dim)), np.zeros((0, dim))]

    def _pairs(self, idx, rot=None):
        """Candidate (pose, obstacle) pairs: those whose lower bound (centre gap minus the
        bounding radii) does not exceed the pose's smallest upper bound. A pair's distance is
        at most the gap between the two boundary points on the line through the centres
        (radial distances from the closed-form gauges); ``rot``: the body's rotations, for
        body pairs (points otherwise)."""
        obs = self.obs
        diff = obs.center[None] - self.D[idx, None, : self.dim]  # (n, m, d)
        gap = np.linalg.norm(diff, axis=-1)
        u = diff / np.where(gap > 0, gap, 1.0)[..., None]
        loc = np.einsum("mji,nmj->nmi", obs.rotation, u) / obs.axes[None]
        # Radial distance 1 / gauge; a zero gauge (coincident centres, u = 0) gives none.
        g = gauge_local(loc, np.broadcast_to(obs.eps, loc.shape[:2] + (2,)))
        ub = gap - 1.0 / np.where(g > 0, g, np.inf)
        reach = 0.0
        if rot is not None:
            rb = self.robot
            loc = np.einsum("nji,nmj->nmi", rot, u) / rb.axes
            g = gauge_local(loc, np.broadcast_to(rb.eps_array, loc.shape[:2] + (2,)))
            ub -= 1.0 / np.where(g > 0, g, np.inf)
            reach = rb.bounding_radius
        # Padded for round-off: only ever prunes pairs provably farther than another.
        ub = np.maximum(ub, 0.0) + 1e-9 * (gap + self.r_obs[None])
        lb = gap - reach - self.r_obs[None]
        ip, io = np.nonzero(lb <= np.min(ub, axis=1, keepdims=True))
        return lb, ip, io

    def _init(self, q, poses, io, default):
        """Warm-start directions: the normal of the nearest solved pose with that obstacle."""
        keys, nrms = self.keys[q], self.nrms[q]
        out = default
        if keys.size == 0 or poses.size == 0:
            return out
        solved_pose = np.unique(keys // self.m)
        pos = np.searchsorted(solved_pose, poses)
        left = solved_pose[np.clip(pos - 1, 0, len(solved_pose) - 1)]
        right = solved_pose[np.clip(pos, 0, len(solved_pose) - 1)]
        near = np.where(np.abs(poses - left) <= np.abs(right - poses), left, right)
        want = near * self.m + io
        j = np.clip(np.searchsorted(keys, want), 0, len(keys) - 1)
        hit = keys[j] == want
        out = default.copy()
        out[hit] = -nrms[j[hit]]
        return out

    def _store(self, q, poses, io, nrm):
        keys = np.r_[self.keys[q], poses * self.m + io]
        nrms = np.vstack([self.nrms[q], nrm])
        order = np.argsort(keys, kind="stable")
        self.keys[q], self.nrms[q] = keys[order], nrms[order]

    def __call__(self, idx):
        ib, it = idx
        dim, robot, obs = self.dim, self.robot, self.obs
        rot = pose_rotations(self.D[ib], dim)
        lb_b, bp, bo = self._pairs(ib, rot)
        lb_p, pp, po = self._pairs(it)
        body_pose, pt_pose = ib[bp], it[pp]
        body = SQArray.at_poses(robot, self.D[body_pose, :dim], rot[bp])
        pts = self.D[pt_pose, :dim]
        nb = len(bp)
        # Body poses against obstacles, then obstacles against path points, in one batch.
        A = SQArray.concat(body, obs.take(po))
        B = SQArray.concat(obs.take(bo), SQArray.points(pts))
        init = np.concatenate(
            [
                self._init(0, body_pose, bo, body.center - obs.center[bo]),
                self._init(1, pt_pose, po, obs.center[po] - pts),
            ]
        )
        # Only each pose's nearest obstacle matters: pairs provably farther stop early.
        groups = np.concatenate([bp, len(ib) + pp])
        res = distances(A, B, tol=self.tol, init=init, groups=groups)
        self._store(0, body_pose, bo, res.normal[:nb])
        self._store(1, pt_pose, po, res.normal[nb:])
        out_b = np.maximum(lb_b, 0.0)
        out_b[bp, bo] = np.maximum(res.distance[:nb] - res.gap[:nb], 0.0)
        out_p = np.full(lb_p.shape, np.inf)
        out_p[pp, po] = res.distance[nb:]
        return [out_b.min(axis=1), out_p.min(axis=1)]


def _orientation_error(scenario, pose, target, symmetric):
    """Angle between a pose's orientation and a target (2D heading or 3D quaternion).

    With ``symmetric`` the body's own symmetries count as equal: a superquadric is centrally
    symmetric (2D: theta ~ theta + pi; 3D: half-turns about its axes).
    """
    if scenario.dim == 2:
        period = np.pi if symmetric else 2.0 * np.pi
        d = (pose[2] - target + 0.5 * period) % period - 0.5 * period
        return abs(d)
    R = Rotation.from_quat(pose[3:7])
    T = Rotation.from_quat(np.asarray(target, float))
    flips = [np.eye(3)] + (
        [np.diag(v) for v in ((1, -1, -1), (-1, 1, -1), (-1, -1, 1))] if symmetric else []
    )
    return min((T.inv() * R * Rotation.from_matrix(F)).magnitude() for F in flips)


def check_path(
    scenario,
    poses,
    max_step=DEFAULT_MAX_STEP,
    max_angle=DEFAULT_MAX_ANGLE,
    endpoint_tol=1e-6,
    certified_tol=None,
):
    """Validate a path for ``scenario`` with the exact robot body.

    Checks, in order: the path starts at the start pose (position and orientation) and ends at
    the goal (position, and orientation up to the body's symmetry when the goal fixes one)
    within ``endpoint_tol``; every densified pose keeps the robot body inside the workspace box
    and off every obstacle (distance > 0).

    Exact distances are computed at a subset of the densified poses; every other pose is
    certified by the motion bound (no body point moves farther than the clearance at an exactly
    evaluated neighbour), which also covers the motion *between* densified poses.

    Parameters
    ----------
    certified_tol : float, optional
        Accuracy of the reported minimum clearances; default 1e-3 of the robot's shortest
        semi-axis.

    Returns
    -------
    PathCheck
    """
    dim = scenario.dim
    P = _as_poses(poses, dim)
    fail = []
    if np.linalg.norm(P[0, :dim] - scenario.start_position) > endpoint_tol:
        fail.append("does not start at the start pose")
    elif (
        _orientation_error(
            scenario, P[0], scenario.start[dim:] if dim == 3 else scenario.start[2], False
        )
        > 1e-6
    ):
        fail.append("does not start at the start orientation")
    if np.linalg.norm(P[-1, :dim] - scenario.goal_position) > endpoint_tol:
        fail.append("does not end at the goal")
    elif scenario.goal_orientation is not None and (
        _orientation_error(scenario, P[-1], scenario.goal_orientation, True) > 1e-6
    ):
        fail.append("does not end at the goal orientation")
    D = densify(P, dim, max_step, max_angle)
    n = len(D)
    robot = scenario.robot
    tol = 1e-3 * float(np.min(robot.axes)) if certified_tol is None else float(certified_tol)
    # Workspace: the body's extent along each box axis must stay inside (closed-form support
    # function; the body is centrally symmetric, so its extent is centre -/+ the same value).
    body = SQArray.at_poses(robot, np.zeros((n, dim)), pose_rotations(D, dim))
    inside = np.ones(n, bool)
    for k in range(dim):
        e = np.zeros((n, dim))
        e[:, k] = 1.0
        h = body.support_values(e)
        inside &= (D[:, k] + h <= scenario.upper[k]) & (D[:, k] - h >= scenario.lower[k])
    stride = max(1, int(np.ceil(np.min(robot.axes) / max(max_step, 1e-12))))
    if scenario.obstacles:
        s_body = _motion_bound(D, dim, robot.bounding_radius)
        # GJK needs to be accurate only to a tenth of the reported accuracy (the rest is the
        # certification slack); the body values are GJK's certified lower bounds, so a pose is
        # only ever judged free on a proven positive distance. Never tighter than 1e-8 relative.
        size = max(
            float(np.max(robot.axes)), max(float(np.max(o.axes)) for o in scenario.obstacles)
        )
        gjk_tol = max(1e-8, 0.1 * tol / size)

        exact = _ExactClearances(robot, scenario.obstacles, D, dim, gjk_tol)
        (vals, _), (pvals, _) = _certified_minima(
            n, [s_body, _motion_bound(D, dim, 0.0)], exact, 0.9 * tol, stride
        )
        min_body = float(np.nanmin(vals))
        min_point = float(np.nanmin(pvals))
        n_exact = int(np.sum(~np.isnan(vals)))
        collide = vals <= 0.0
    else:
        min_body = min_point = np.inf
        n_exact = 0
        collide = np.zeros(n, bool)
    hit = collide | ~inside
    first = int(np.argmax(hit)) if hit.any() else None
    if first is not None:
        fail.append("collides with an obstacle" if collide[first] else "leaves the workspace")
    return PathCheck(
        ok=not fail,
        reason="; ".join(fail) or None,
        min_body_clearance=min_body,
        min_point_clearance=min_point,
        first_collision=first,
        n_checked=n,
        n_exact=n_exact,
        certified_tol=tol,
    )


def _point_clearance(obstacles, pts, tol=1e-8):
    """Distance from each point to the nearest obstacle, pruned by bounding spheres, shape (n,)."""
    S = SQArray.from_shapes(obstacles)
    radii = np.array([o.bounding_radius for o in obstacles])
    gap = np.linalg.norm(pts[:, None] - S.center[None], axis=-1)
    # The centre distance bounds each pair from above, centre gap minus radius from below.
    need = gap - radii[None] <= np.min(gap, axis=1, keepdims=True)
    out = np.full(gap.shape, np.inf)
    ip, io = np.nonzero(need)
    out[ip, io] = point_pair_distances(S.take(io), pts[ip], tol=tol)
    return out.min(axis=1)


def path_metrics(poses, dim):
    """Arc length (m), total turning (rad) and pose count of a path."""
    P = np.asarray(poses, float)
    arc = float(np.linalg.norm(np.diff(P[:, :dim], axis=0), axis=1).sum()) if len(P) > 1 else 0.0
    turn = float(_segment_angles(P, dim).sum()) if len(P) > 1 else 0.0
    return {"arc_length": arc, "total_turning": turn, "n_poses": int(len(P))}
