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
from retrieval.geometry import SQArray, distances, point_pair_distances, rot2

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
    return P


def _segment_angles(P, dim):
    if dim == 2:
        return np.abs(np.diff(P[:, 2]))
    R = Rotation.from_quat(P[:, 3:])
    return (R[:-1].inv() * R[1:]).magnitude()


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
        R = Rotation.from_quat(P[:, 3:])
        rel = (R[:-1].inv() * R[1:]).as_rotvec()
        q = (R[seg] * Rotation.from_rotvec(rel[seg] * t[:, None])).as_quat()
        out = np.column_stack([pos, q])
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
    vals = np.full(n, np.nan)
    idx = np.unique(np.r_[np.arange(0, n, stride), n - 1])
    while idx.size:
        vals[idx] = exact(idx)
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
    return vals, lower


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
    # Workspace: the body's support along each box axis must stay inside (closed form, cheap).
    body = SQArray.at_poses(robot, D[:, :dim], pose_rotations(D, dim))
    inside = np.ones(n, bool)
    for k in range(dim):
        e = np.zeros((n, dim))
        e[:, k] = 1.0
        inside &= (body.support(e)[:, k] <= scenario.upper[k]) & (
            body.support(-e)[:, k] >= scenario.lower[k]
        )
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

        def exact_body(idx):
            return _body_clearances(
                robot, scenario.obstacles, D[idx], dim, tol=gjk_tol, lower=True
            ).min(axis=1)

        vals, lower = _certified_minimum(n, s_body, exact_body, 0.9 * tol, stride)
        min_body = float(np.nanmin(vals))
        s_pt = _motion_bound(D, dim, 0.0)
        obstacles = scenario.obstacles

        def exact_point(idx):
            return _point_clearance(obstacles, D[idx, :dim], tol=gjk_tol)

        pvals, _ = _certified_minimum(n, s_pt, exact_point, 0.9 * tol, stride)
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
