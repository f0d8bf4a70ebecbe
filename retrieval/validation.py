"""The one independent check every planner's output must pass.

The path is the one :func:`densify` interpolates (positions and 2D headings linearly, 3D
orientations by slerp along the shortest arc between consecutive rows). It is checked with the
exact robot shape against every original obstacle (certified GJK distances) and the workspace
box. No planner's own success flag is trusted; only poses and shapes enter.

Certified intervals (why a few exact distances cover the whole continuous motion)
------------------------------------------------------------------------------------
Let a row segment go from pose ``(p0, R0)`` to ``(p1, R1)`` with translation ``T = |p1 - p0|``
and rotation angle ``phi`` (2D: ``|theta1 - theta0|``; 3D: the angle of ``R0^T R1``, at most
pi). At parameter ``t`` in [0, 1] the body point with body coordinates ``b`` is
``x(t) = p(t) + R(t) b`` with ``p`` linear and ``R(t2) = R(t1) E``, ``E`` a rotation about a
fixed axis by ``phi |t2 - t1|`` (slerp rotates at constant rate about one axis). With
``|b| <= rho``, the robot's bounding radius (3D: its circumradius),

    |x(t2) - x(t1)| <= |p(t2) - p(t1)| + |(E - I) b| <= (T + rho phi) |t2 - t1|,

since a rotation by ``alpha`` moves a point at radius ``r`` along a chord ``2 r sin(alpha/2)
<= r alpha``. Summing over segments, the arc parameter ``s`` with ``ds = T + rho phi`` per unit
``t`` (:func:`_motion_bound`) bounds the displacement of every body point between two path
parameters by ``|s2 - s1|``. Every point of the body at ``s2`` is then within ``|s2 - s1|`` of a
point of the body at ``s1``, which is at least ``f(s1)`` from every obstacle: the clearance
``f(s)`` (body to nearest obstacle, 0 on overlap) is 1-Lipschitz in ``s``,
``f(s) >= f(s1) - |s - s1|``; any certified lower bound of ``f(s1)`` may stand for it.

Between two evaluated parameters ``a < b`` (values ``fa``, ``fb``) this gives for every ``s``
in [a, b] ``f(s) >= max(fa - (s - a), fb - (b - s)) >= (fa + fb - (b - a)) / 2``. A stretch
is certified free when that bound is > 0; otherwise the exact clearance is evaluated inside
(at densified poses while there are some, then by bisection in ``s``, all stretches of a round
in one batched query) until every stretch is certified, an evaluated pose collides, or a
stretch shorter than ``res`` (a tenth of ``certified_tol``) is still uncertified: then the
clearance there is below ``res`` and the path is rejected. So a path that touches or crosses
an obstacle anywhere, also between densified poses, is never accepted. The centre point's
clearance is 1-Lipschitz in the translation alone (``rho = 0``). The workspace box is checked
at the densified poses (closed-form support function).

The reported minima are exact to ``certified_tol`` over the densified poses: a densified pose
is evaluated unless its Lipschitz bound is within ``certified_tol`` of the smallest exact value.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import chain

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from retrieval.geometry import SQArray, distances, gauge_local, point_pair_distances
from retrieval.poses import DEFAULT_MAX_ANGLE, DEFAULT_MAX_STEP, densify, pose_rotations
from retrieval.poses import as_poses as _as_poses
from retrieval.poses import quat_mul as _quat_mul
from retrieval.poses import relative_quats as _relative_quats
from retrieval.poses import segment_angles as _segment_angles
from retrieval.tolerances import TOL

__all__ = [
    "densify",
    "pose_rotations",
    "body_clearances",
    "PathCheck",
    "check_path",
    "path_metrics",
]


def body_clearances(robot, obstacles, poses, dim):
    """Exact distance from the robot body at each pose to each obstacle, shape (n, m).

    Overlapping pairs give 0. Pairs far apart (bounding-sphere gap above the nearest candidate)
    are filled with that lower bound instead of an exact query: the minimum per pose is exact.
    """
    return _body_clearances(robot, obstacles, poses, dim)


def _body_clearances(robot, obstacles, poses, dim, tol=TOL.gjk, lower=False):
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
    ``n_exact`` counts the poses whose body clearance was computed exactly (densified poses and
    the poses bisection added between them). ``first_collision`` indexes the densified poses:
    the first colliding one, or the one before a collision found between two of them.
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


def _certified_minima(n, bounds, exact, tol, stride, continuous=None):
    """:func:`_certified_minimum` for several quantities in lockstep.

    Each round, ``exact(list of index arrays)`` evaluates every quantity at its own poses of
    that round (one batched distance query for all of them); each quantity's sequence of
    rounds is exactly the one :func:`_certified_minimum` would run for it alone.
    ``continuous`` (one flag per quantity): see :func:`_uncertified`.

    Returns
    -------
    list of (values, lower), one per motion bound in ``bounds``.
    """
    k = len(bounds)
    cont = [False] * k if continuous is None else list(continuous)
    vals = [np.full(n, np.nan) for _ in range(k)]
    lower = [None] * k
    first = np.unique(np.r_[np.arange(0, n, stride), n - 1])
    idx = [first] * k
    while any(i.size for i in idx):
        res = exact(idx)
        for q in range(k):
            if idx[q].size:
                vals[q][idx[q]] = res[q]
                lower[q], idx[q] = _uncertified(vals[q], bounds[q], tol, cont[q])
    return list(zip(vals, lower, strict=True))


def _between(D, a, t, dim):
    """Poses at fraction ``t`` (k,) of the way from ``D[a]`` to ``D[a + 1]`` as :func:`densify`
    interpolates them (linear positions and 2D headings, 3D slerp), shape (k, 3) or (k, 7)."""
    A, B = D[a], D[a + 1]
    pos = A[:, :dim] + t[:, None] * (B[:, :dim] - A[:, :dim])
    if dim == 2:
        return np.column_stack([pos, A[:, 2] + t * (B[:, 2] - A[:, 2])])
    Q, r = _relative_quats(np.stack([A, B], axis=1).reshape(-1, 7))
    Q, r = Q[0::2], r[0::2]
    r = np.where(r[:, 3:] < 0, -r, r)
    sn = np.linalg.norm(r[:, :3], axis=1)
    half = t * np.arctan2(sn, r[:, 3])
    axis = r[:, :3] / np.where(sn > 0, sn, 1.0)[:, None]
    dq = np.column_stack([axis * np.sin(half)[:, None], np.cos(half)])
    return np.column_stack([pos, _quat_mul(Q, dq)])


def _bisect_stretches(D, dim, s, a, fa, fb, exact, res):
    """Certify the motion from ``D[a]`` to ``D[a + 1]`` (adjacent densified poses whose interval
    bound is not positive) by bisection in ``s``, all stretches of a round in one call of
    ``exact(poses) -> certified lower clearances``.

    Returns
    -------
    bad : ndarray of bool, shape (k,)
        True where a collision was found or a stretch shorter than ``res`` stayed uncertified.
    n_eval : int
        Exact evaluations spent.
    """
    bad = np.zeros(len(a), bool)
    owner = np.arange(len(a))
    lo, hi = np.zeros(len(a)), np.ones(len(a))
    ds = s[a + 1] - s[a]
    n_eval = 0
    while owner.size:
        mid = 0.5 * (lo + hi)
        f = exact(_between(D, a[owner], mid, dim))
        n_eval += len(f)
        bad[owner[f <= 0.0]] = True
        half = 0.5 * ds[owner] * (hi - lo)
        # Children [lo, mid] and [mid, hi]; each needs its interval bound > 0.
        o2 = np.r_[owner, owner]
        lo2, hi2 = np.r_[lo, mid], np.r_[mid, hi]
        f_lo, f_hi = np.r_[fa, f], np.r_[f, fb]
        keep = (f_lo + f_hi <= np.r_[half, half]) & (f_lo > 0.0) & (f_hi > 0.0) & ~bad[o2]
        short = keep & (np.r_[half, half] <= res)
        bad[o2[short]] = True
        keep &= ~bad[o2]
        owner, lo, hi, fa, fb = o2[keep], lo2[keep], hi2[keep], f_lo[keep], f_hi[keep]
    return bad, n_eval


def _uncertified(vals, s, tol, continuous=False):
    """Lower bounds from the exact values so far and the poses they leave uncertified.

    ``continuous``: also the stretches between consecutive exact poses whose interval bound
    ``(fa + fb - (sb - sa)) / 2`` is not positive (see the module docstring) leave their
    interior pose nearest the bound's lowest point uncertified.
    """
    n = len(vals)
    known = np.flatnonzero(~np.isnan(vals))
    # Lower bound of every pose from the nearest exact pose on each side.
    pos = np.searchsorted(known, np.arange(n))
    left = known[np.clip(pos - 1, 0, len(known) - 1)]
    right = known[np.clip(pos, 0, len(known) - 1)]
    lower = np.maximum(vals[left] - np.abs(s - s[left]), vals[right] - np.abs(s - s[right]))
    lower[known] = vals[known]
    m = np.nanmin(vals)
    need = np.isnan(vals) & ((lower < m - tol) | (lower <= 0.0))
    if continuous and known.size > 1:
        a, b = known[:-1], known[1:]
        fa, fb = vals[a], vals[b]
        gap = (fa + fb <= s[b] - s[a]) & (b - a > 1) & (fa > 0.0) & (fb > 0.0)
        # Where the two cones of the bound meet: fa - (x - sa) = fb - (sb - x).
        x = 0.5 * (s[a] + s[b] + fa - fb)[gap]
        need[np.clip(np.searchsorted(s, x), a[gap] + 1, b[gap] - 1)] = True
    idx = np.flatnonzero(need)
    if idx.size and m <= 0.0:
        # A collision is known: only poses before the first one still matter.
        first = np.flatnonzero(vals <= 0.0)[0]
        idx = idx[idx < first]
    return lower, idx


# _ExactClearances._pairs: dense bounds up to this many pose-obstacle combinations per round,
# else the nearest centres and a KD-tree; the upper bound of a pose from its nearest centres.
_DENSE_PAIRS = 1 << 18
_K_NEAR = 8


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
        self._tree = None  # on the obstacle centres, for large scenes (see _pairs)
        # Solved pairs per quantity: sorted keys pose * m + obstacle and their normals.
        self.keys = [np.zeros(0, np.int64), np.zeros(0, np.int64)]
        self.nrms = [np.zeros((0, dim)), np.zeros((0, dim))]

    def _bounds(self, P, io, rot):
        """Upper and lower bounds on the distance of pairs: poses ``P`` (k, d) (the body at
        rotations ``rot`` (k, d, d), or points for None) against obstacles ``io`` (k,). The
        upper bound is the gap between the two boundary points on the line through the
        centres (radial distances from the closed-form gauges), the lower one the centre gap
        minus the bounding radii."""
        obs = self.obs
        diff = obs.center[io] - P
        gap = np.linalg.norm(diff, axis=-1)
        u = diff / np.where(gap > 0, gap, 1.0)[:, None]
        loc = np.einsum("kji,kj->ki", obs.rotation[io], u) / obs.axes[io]
        # Radial distance 1 / gauge; a zero gauge (coincident centres, u = 0) gives none.
        g = gauge_local(loc, obs.eps[io])
        ub = gap - 1.0 / np.where(g > 0, g, np.inf)
        reach = 0.0
        if rot is not None:
            rb = self.robot
            loc = np.einsum("kji,kj->ki", rot, u) / rb.axes
            g = gauge_local(loc, np.broadcast_to(rb.eps_array, (len(loc), 2)))
            ub -= 1.0 / np.where(g > 0, g, np.inf)
            reach = rb.bounding_radius
        # Padded for round-off: only ever prunes pairs provably farther than another.
        ub = np.maximum(ub, 0.0) + TOL.rel * (gap + self.r_obs[io])
        return ub, gap - reach - self.r_obs[io]

    def _pairs(self, idx, rot=None):
        """Candidate (pose, obstacle) pairs, sorted by pose: those whose lower bound does not
        exceed the pose's smallest upper bound (:meth:`_bounds`); ``rot``: the body's
        rotations, for body pairs (points otherwise). Every pose keeps at least the pair of
        its smallest upper bound. Above ``_DENSE_PAIRS`` pose-obstacle combinations the
        smallest upper bound is taken over the ``_K_NEAR`` nearest centres (still an upper
        bound) and the candidates come from a KD-tree on the centres: memory grows with the
        pairs, not with poses x obstacles."""
        n, m = len(idx), self.m
        P = self.D[idx, : self.dim]
        if n * m <= _DENSE_PAIRS:
            ip, io = np.repeat(np.arange(n), m), np.tile(np.arange(m), n)
            ub, lb = self._bounds(P[ip], io, None if rot is None else rot[ip])
            keep = lb <= ub.reshape(n, m).min(axis=1)[ip]
            return ip[keep], io[keep]
        if self._tree is None:
            self._tree = cKDTree(self.obs.center)
        k = min(m, _K_NEAR)
        _, near = self._tree.query(P, k=k)
        ip, io = np.repeat(np.arange(n), k), np.asarray(near).reshape(-1)
        ub, _ = self._bounds(P[ip], io, None if rot is None else rot[ip])
        min_ub = ub.reshape(n, k).min(axis=1)
        reach = 0.0 if rot is None else self.robot.bounding_radius
        radius = (min_ub + reach + self.r_obs.max()) * (1.0 + TOL.rel)
        hits = self._tree.query_ball_point(P, radius, return_sorted=False)
        cnt = np.fromiter((len(h) for h in hits), int, n)
        ip = np.repeat(np.arange(n), cnt)
        io = np.fromiter(chain.from_iterable(hits), int, int(cnt.sum()))
        _, lb = self._bounds(P[ip], io, None if rot is None else rot[ip])
        keep = lb <= min_ub[ip]
        return ip[keep], io[keep]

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
        bp, bo = self._pairs(ib, rot)
        pp, po = self._pairs(it)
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
        # Each pose's minimum over its candidates is its minimum over all obstacles: every
        # other pair's lower bound exceeds an upper bound of the nearest distance.
        out_b = np.maximum(res.distance[:nb] - res.gap[:nb], 0.0)
        return [_pose_minima(out_b, bp, len(ib)), _pose_minima(res.distance[nb:], pp, len(it))]


def _pose_minima(values, ip, n):
    """Per pose, the minimum of ``values`` over its pairs (``ip`` sorted, every pose present)."""
    if n == 0:
        return np.zeros(0)
    return np.minimum.reduceat(values, np.searchsorted(ip, np.arange(n)))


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
    endpoint_tol=TOL.pose,
    certified_tol=None,
):
    """Validate a path for ``scenario`` with the exact robot body.

    Checks, in order: the path starts at the start pose (position and orientation) and ends at
    the goal (position, and orientation up to the body's symmetry when the goal fixes one)
    within ``endpoint_tol``; every densified pose keeps the robot body inside the workspace box;
    the whole continuous motion keeps it off every obstacle (certified distance > 0).

    Exact distances are computed at a subset of the densified poses; every other pose, and the
    motion between them, is certified by the motion bound (no body point moves farther than the
    clearance at an exactly evaluated neighbour; derivation in the module docstring). Where
    that does not certify the motion between two adjacent densified poses, it is bisected.

    Parameters
    ----------
    max_step, max_angle : float
        The densified poses: the reported minima are over them, ``first_collision`` and
        ``n_checked`` index and count them.
    certified_tol : float, optional
        Accuracy of the reported minimum clearances; default 1e-3 of the robot's shortest
        semi-axis. A motion whose clearance cannot be certified above a tenth of it is rejected.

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
        > TOL.pose
    ):
        fail.append("does not start at the start orientation")
    if np.linalg.norm(P[-1, :dim] - scenario.goal_position) > endpoint_tol:
        fail.append("does not end at the goal")
    elif scenario.goal_orientation is not None and (
        _orientation_error(scenario, P[-1], scenario.goal_orientation, True) > TOL.pose
    ):
        fail.append("does not end at the goal orientation")
    D = densify(P, dim, max_step, max_angle)
    n = len(D)
    robot = scenario.robot
    tol = (
        TOL.clearance * float(np.min(robot.axes)) if certified_tol is None else float(certified_tol)
    )
    # Workspace: the body's extent along each box axis must stay inside (closed-form support
    # function; the body is centrally symmetric, so its extent is centre -/+ the same value).
    body = SQArray.at_poses(robot, np.zeros((n, dim)), pose_rotations(D, dim))
    inside = np.ones(n, bool)
    for k in range(dim):
        e = np.zeros((n, dim))
        e[:, k] = 1.0
        h = body.support_values(e)
        inside &= (D[:, k] + h <= scenario.upper[k]) & (D[:, k] - h >= scenario.lower[k])
    stride = max(1, int(np.ceil(np.min(robot.axes) / max(max_step, TOL.zero))))
    if scenario.obstacles:
        s_body = _motion_bound(D, dim, robot.bounding_radius)
        # GJK needs to be accurate only to a tenth of the reported accuracy (the rest is the
        # certification slack); the body values are GJK's certified lower bounds, so a pose is
        # only ever judged free on a proven positive distance. Never tighter than 1e-8 relative.
        size = max(
            float(np.max(robot.axes)), max(float(np.max(o.axes)) for o in scenario.obstacles)
        )
        gjk_tol = max(TOL.gjk, 0.1 * tol / size)

        exact = _ExactClearances(robot, scenario.obstacles, D, dim, gjk_tol)
        (vals, _), (pvals, _) = _certified_minima(
            n, [s_body, _motion_bound(D, dim, 0.0)], exact, 0.9 * tol, stride, (True, False)
        )
        min_body = float(np.nanmin(vals))
        min_point = float(np.nanmin(pvals))
        n_exact = int(np.sum(~np.isnan(vals)))
        collide = vals <= 0.0
        # Adjacent densified poses whose interval bound is not positive (before any collision):
        # their motion is bisected; a collision inside is reported at the earlier pose.
        known = np.flatnonzero(~np.isnan(vals))
        a, b = known[:-1], known[1:]
        gap = (b == a + 1) & (vals[a] > 0.0) & (vals[b] > 0.0)
        gap &= vals[a] + vals[b] <= s_body[b] - s_body[a]
        if collide.any():
            gap &= a < np.argmax(collide)
        if gap.any():

            def off_grid(X):
                ev = _ExactClearances(robot, scenario.obstacles, X, dim, gjk_tol)
                return ev([np.arange(len(X)), np.zeros(0, int)])[0]

            a = a[gap]
            bad, k = _bisect_stretches(D, dim, s_body, a, vals[a], vals[a + 1], off_grid, 0.1 * tol)
            n_exact += k
            collide[a[bad]] = True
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


def _point_clearance(obstacles, pts, tol=TOL.gjk):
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
