"""The robot-body validity checker every baseline planner shares.

A pose is free when the exact distance from the robot body (the scenario's SQ at that pose) to
every obstacle exceeds ``margin`` and the body stays inside the workspace box. Exact GJK
(:func:`retrieval.validation.body_clearances`) costs ~4 ms for one pose in NumPy, too slow for
a sampling planner's inner loop, so a certified pre-test answers most queries:

For convex sets, ``dist(x, C) = max_{|u|=1} (u . x - h_C(u))`` and every single direction gives
a *lower bound*. With ``C = O (+) (-B_R)`` (obstacle grown by the rotated body) ``h_C(u) =
h_O(u) + h_B(R^T (-u))``, closed-form for SQs. The bound is taken over a fixed set of directions
plus the face normals of the obstacle and of the rotated body (where flat-sided SQs need the exact
normal). So:

- lower bound > margin  -> free (certified, no approximation);
- lower bound <= -deep  -> colliding (``deep`` = 5 % of the body's smallest semi-axis; the
  bound's error measured on random 2D scenes is below 0.1 mm, i.e. 1 % of the shelf object's
  10 mm semi-axis; in 3D it can be larger, which only makes the baselines more conservative);
- otherwise             -> exact GJK decides.

The checker therefore never calls a colliding pose free, and calls a free pose colliding only if
the direction-sampled bound errs by more than ``deep``. Motions are checked at the scenario's
validation resolution (:func:`resolution`), the same step the shared path check uses, by
conservative advancement (:meth:`BodyChecker.motions_valid`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.geometry import Superellipse, Superquadric
from retrieval.geometry._superquadric import support_local
from retrieval.poses import pose_rotations
from retrieval.validation import DEFAULT_MAX_ANGLE, DEFAULT_MAX_STEP, body_clearances

__all__ = ["BodyChecker", "resolution", "pose_rotations", "unwrap_headings", "sphere_robot"]

_CHUNK = 2_000_000  # elements per broadcast block (memory ~16 MB per float array)


def resolution(scenario):
    """Validation step ``(max_step, max_angle)`` for a scenario.

    The shared defaults (1 mm, 0.5 deg) unless the body is large: the step is 10 % of the body's
    smallest semi-axis but never below 1 mm (shelf object: 1 mm; drone: 2 cm), and the angle keeps
    the body's farthest point within one step (at least 0.5 deg, at most 5 deg).
    """
    a_min = float(np.min(scenario.robot.axes))
    step = max(DEFAULT_MAX_STEP, 0.1 * a_min)
    angle = min(max(DEFAULT_MAX_ANGLE, step / scenario.robot.bounding_radius), np.deg2rad(5.0))
    return step, angle


def unwrap_headings(poses):
    """2D rows with each heading step taken the short way (what SE(2) interpolation does)."""
    P = np.array(poses, float)
    if len(P) > 1:
        d = (np.diff(P[:, 2]) + np.pi) % (2 * np.pi) - np.pi
        P[1:, 2] = P[0, 2] + np.cumsum(d)
    return P


def sphere_robot(robot):
    """The circumscribed disk (2D) or ball (3D) of a robot SQ, as an SQ at the origin."""
    r = robot.bounding_radius
    if robot.dim == 2:
        return Superellipse(r, r, 1.0)
    return Superquadric((r, r, r), 1.0, 1.0)


def _directions(dim, n):
    if dim == 2:
        phi = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        return np.stack([np.cos(phi), np.sin(phi)], -1)
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (1.0 + 5**0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)


def _face_normals(R):
    """``+-`` columns of rotation matrices, shape (..., d, d) -> (..., 2d, d)."""
    cols = np.swapaxes(R, -1, -2)
    return np.concatenate([cols, -cols], axis=-2)


class BodyChecker:
    """Validity and clearance of robot poses in one scenario (see the module docstring).

    Parameters
    ----------
    scenario : retrieval.scenario.Scenario
    margin : float
        Required clearance (m); a pose is free when its clearance exceeds it.
    robot : SQ, optional
        Body to check instead of ``scenario.robot`` (e.g. :func:`sphere_robot`).
    n_directions : int, optional
        Directions of the lower bound (default 96 in 2D, 192 in 3D).
    """

    def __init__(self, scenario, margin=0.0, robot=None, n_directions=None):
        self.scenario = scenario
        self.dim = d = scenario.dim
        self.robot = robot if robot is not None else scenario.robot
        self.margin = float(margin)
        self.obstacles = list(scenario.obstacles)
        self.lower = scenario.lower
        self.upper = scenario.upper
        self.max_step, self.max_angle = resolution(scenario)
        self.r_body = float(self.robot.bounding_radius)
        self.deep = 0.05 * float(np.min(self.robot.axes))
        self.n_checks = 0
        n_dir = n_directions or (96 if d == 2 else 192)
        self.U = _directions(d, n_dir)
        self._eps_b = np.asarray(self.robot.eps_array, float)
        self._axes_b = np.asarray(self.robot.axes, float)
        m = len(self.obstacles)
        if m:
            self._oc = np.array([o.position for o in self.obstacles])
            self._orad = np.array([o.bounding_radius for o in self.obstacles])
            self._oR = np.array([o.rotation for o in self.obstacles])
            self._oax = np.array([o.axes for o in self.obstacles])
            self._oeps = np.array([o.eps_array for o in self.obstacles])
            # h_O(u) for the fixed directions and for each obstacle's own face normals.
            self._hO = np.stack([o.support(self.U)[0] for o in self.obstacles])  # (m, M)
            self._oN = _face_normals(self._oR)  # (m, 2d, d)
            self._hON = np.einsum("mkd,md->mk", self._oN, self._oc) + np.array(
                [self._oax[i][np.arange(2 * d) % d] for i in range(m)]
            )

    # -- support helpers --------------------------------------------------------------------
    def _h_body(self, R, u):
        """Support of the body rotated by R at the origin: R (..., d, d), u (..., k, d)."""
        w = np.matmul(u, R) * self._axes_b
        h, _ = support_local(w, np.broadcast_to(self._eps_b, w.shape[:-1] + (2,)))
        return h

    def _h_obst(self, idx, u):
        """Support of obstacles ``idx`` (K,) in directions u (K, k, d)."""
        w = np.matmul(u, self._oR[idx]) * self._oax[idx][:, None, :]
        h, _ = support_local(w, np.broadcast_to(self._oeps[idx][:, None, :], w.shape[:-1] + (2,)))
        return h + np.einsum("Kkd,Kd->Kk", u, self._oc[idx])

    # -- clearances -------------------------------------------------------------------------
    def wall_clearance(self, X, R):
        """Signed gap of the body to the workspace box walls, shape (n,)."""
        d = self.dim
        eye = np.broadcast_to(np.eye(d), (len(X), d, d))
        ext = self._h_body(R, eye)  # (n, d); SQs are centrally symmetric: same along -e_k
        gaps = np.concatenate([self.upper - (X + ext), (X - ext) - self.lower], axis=1)
        return gaps.min(axis=1)

    def lower_bound(self, poses, cutoff=np.inf):
        """Certified lower bound of the body-obstacle clearance, shape (n,).

        Pairs whose bounding spheres are more than ``cutoff`` apart keep that sphere gap (still a
        lower bound): the result is refined only where it matters.
        """
        P = np.asarray(poses, float)
        d = self.dim
        n = len(P)
        if not self.obstacles:
            return np.full(n, np.inf)
        X = P[:, :d]
        # Cheap bounds first: the body's bounding sphere against each obstacle's bounding box
        # (an SQ lies in its box [-a, a]), which culls long thin obstacles far better than their
        # bounding spheres do.
        gap = np.empty((n, len(self.obstacles)))
        blk = max(1, _CHUNK // (4 * len(self.obstacles) * d))
        for s in range(0, n, blk):
            Xs = X[s : s + blk]
            loc = np.einsum("mdk,nmd->nmk", self._oR, Xs[:, None, :] - self._oc[None])
            q = np.maximum(np.abs(loc) - self._oax[None], 0.0)
            gap[s : s + len(Xs)] = np.linalg.norm(q, axis=-1) - self.r_body
        out = gap.copy()
        ip, io = np.nonzero(gap < cutoff)
        if ip.size == 0:
            return out.min(axis=1)
        R = pose_rotations(P, d)
        if ip.size <= 256:
            out[ip, io] = self._lb_pairs(X, R, ip, io)
            return out.min(axis=1)
        M = len(self.U)
        k2 = 2 * d
        # Per-pose parts once: body support against the fixed directions, body face normals.
        # Poses sharing an orientation (lattice layers) share these: compute once per rotation.
        used = np.unique(ip)
        ori, inv = np.unique(P[used, d:], axis=0, return_inverse=True)
        rep = used[np.unique(inv.ravel(), return_index=True)[1]]
        hb_rep = np.zeros((len(rep), M))
        blk = max(1, _CHUNK // (M * d))
        for s in range(0, len(rep), blk):
            q = rep[s : s + blk]
            hb_rep[s : s + blk] = self._h_body(R[q], np.broadcast_to(-self.U, (len(q), M, d)))
        hb_all = np.zeros((n, M))
        hb_all[used] = hb_rep[inv.ravel()]
        hO0 = self._hO - self._oc @ self.U.T  # (m, M)
        hO0n = self._hON - np.einsum("mkd,md->mk", self._oN, self._oc)
        ab = self._axes_b[np.arange(k2) % d]
        step = max(1, _CHUNK // (M + 4 * k2))
        for s in range(0, ip.size, step):
            p, o = ip[s : s + step], io[s : s + step]
            xo = X[p] - self._oc[o]  # (K, d)
            v = (xo @ self.U.T - hO0[o] - hb_all[p]).max(axis=1)
            No = self._oN[o]
            hbo = self._h_body(R[p], -No)
            v = np.maximum(v, (np.einsum("Kkd,Kd->Kk", No, xo) - hO0n[o] - hbo).max(axis=1))
            Nb = _face_normals(R[p])
            hob = self._h_obst(o, Nb) - np.einsum("Kkd,Kd->Kk", Nb, self._oc[o])
            v = np.maximum(v, (np.einsum("Kkd,Kd->Kk", Nb, xo) - hob - ab).max(axis=1))
            out[p, o] = v
        return out.min(axis=1)

    def _lb_pairs(self, X, R, ip, io):
        """The bound for a few (pose, obstacle) pairs with one support call per body/obstacle."""
        d = self.dim
        M = len(self.U)
        K = ip.size
        Rp = R[ip]
        No = self._oN[io]  # (K, 2d, d)
        Nb = _face_normals(Rp)
        D = np.concatenate([np.broadcast_to(self.U, (K, M, d)), No, Nb], axis=1)
        xo = X[ip] - self._oc[io]
        hb = self._h_body(Rp, -D)
        hob = self._h_obst(io, Nb) - np.einsum("Kkd,Kd->Kk", Nb, self._oc[io])
        hO = np.concatenate(
            [
                self._hO[io] - self._oc[io] @ self.U.T,
                self._hON[io] - np.einsum("Kkd,Kd->Kk", No, self._oc[io]),
                hob,
            ],
            axis=1,
        )
        return (np.einsum("Kkd,Kd->Kk", D, xo) - hO - hb).max(axis=1)

    def clearance(self, poses, exact=True):
        """Body clearance of each pose (obstacles and walls), shape (n,).

        Values above ``margin`` are certified lower bounds where the pre-test sufficed, exact
        distances where it did not; ``exact=False`` skips GJK (bounds only).
        """
        P = np.atleast_2d(np.asarray(poses, float))
        d = self.dim
        self.n_checks += len(P)
        R = pose_rotations(P, d)
        walls = self.wall_clearance(P[:, :d], R)
        lb = self.lower_bound(P, cutoff=max(self.margin, 0.0) + 1e-12)
        if exact and self.obstacles:
            unsure = np.nonzero((lb <= self.margin) & (lb > -self.deep) & (walls > self.margin))[0]
            if unsure.size:
                ex = body_clearances(self.robot, self.obstacles, P[unsure], d).min(axis=1)
                lb[unsure] = ex
        return np.minimum(lb, walls)

    def valid(self, poses):
        """Mask of free poses, shape (n,)."""
        return self.clearance(poses) > self.margin

    def displacement(self, A, B):
        """Bound on how far any body point moves along the motions A[i] -> B[i], shape (n,).

        Translation plus bounding radius times rotation angle (2D: heading difference as given;
        3D: slerp angle), since positions interpolate linearly and the rotation is about a fixed
        axis at constant rate.
        """
        d = self.dim
        t = np.linalg.norm(B[:, :d] - A[:, :d], axis=1)
        if d == 2:
            ang = np.abs(B[:, 2] - A[:, 2])
        else:
            c = np.abs(np.sum(A[:, 3:] * B[:, 3:], axis=1)) / (
                np.linalg.norm(A[:, 3:], axis=1) * np.linalg.norm(B[:, 3:], axis=1)
            )
            ang = 2 * np.arccos(np.clip(c, 0.0, 1.0))
        return t + self.r_body * ang

    def _interp(self, A, B, t):
        d = self.dim
        out = A + t[:, None] * (B - A)
        if d == 3:
            Ra, Rb = Rotation.from_quat(A[:, 3:]), Rotation.from_quat(B[:, 3:])
            rel = (Ra.inv() * Rb).as_rotvec()
            out[:, 3:] = (Ra * Rotation.from_rotvec(rel * t[:, None])).as_quat()
        return out

    def motions_valid(self, P1, P2):
        """Continuous check of the straight motions P1[i] -> P2[i], mask shape (n,).

        Conservative advancement by bisection: with clearances ``c_a, c_b`` at the ends of a
        piece and displacement bound ``delta`` between them, every pose in between keeps
        clearance >= (c_a + c_b - delta) / 2, so the piece is certified when that exceeds the
        margin. Uncertified pieces are split (all in one batch per round) until certified, until
        a sample is not free (the motion is invalid), or until the piece is shorter than the
        validation step (accepted: the resolution of a discrete check, the shared path check's
        own step).
        """
        P1 = np.atleast_2d(np.asarray(P1, float))
        P2 = np.atleast_2d(np.asarray(P2, float))
        n = len(P1)
        ok = np.ones(n, bool)
        c_ends = self.clearance(np.concatenate([P1, P2]))
        ca, cb = c_ends[:n], c_ends[n:]
        ok &= (ca > self.margin) & (cb > self.margin)
        # pieces: motion id, t0, t1, c0, c1
        mid = np.nonzero(ok)[0]
        t0 = np.zeros(mid.size)
        t1 = np.ones(mid.size)
        c0, c1 = ca[mid], cb[mid]
        full = self.displacement(P1, P2)
        step = self.max_step
        while mid.size:
            delta = full[mid] * (t1 - t0)
            done = (c0 + c1 - delta > 2 * self.margin) | (delta <= step)
            keep = ~done & ok[mid]
            mid, t0, t1, c0, c1 = mid[keep], t0[keep], t1[keep], c0[keep], c1[keep]
            if not mid.size:
                break
            tm = 0.5 * (t0 + t1)
            cm = self.clearance(self._interp(P1[mid], P2[mid], tm))
            bad = cm <= self.margin
            ok[mid[bad]] = False
            good = ~bad
            mid, t0, t1, c0, c1, tm, cm = (
                mid[good],
                t0[good],
                t1[good],
                c0[good],
                c1[good],
                tm[good],
                cm[good],
            )
            mid = np.concatenate([mid, mid])
            t0, t1 = np.concatenate([t0, tm]), np.concatenate([tm, t1])
            c0, c1 = np.concatenate([c0, cm]), np.concatenate([cm, c1])
        return ok

    def motion_valid(self, p1, p2):
        """Whether the straight motion p1 -> p2 (linear position, heading as given / slerp) is
        free; see :meth:`motions_valid`."""
        return bool(self.motions_valid(np.asarray(p1, float)[None], np.asarray(p2, float)[None])[0])

    def path_valid(self, poses):
        P = np.asarray(poses, float)
        if len(P) < 2:
            return bool(np.all(self.valid(P)))
        return bool(np.all(self.motions_valid(P[:-1], P[1:])))
