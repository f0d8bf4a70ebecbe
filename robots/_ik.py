"""Inverse kinematics of the arm's tool centre point, solved on a private kinematic copy.

The solver owns a second PyBullet client holding only the arm (no collisions, never rendered),
so iterating on joint states never disturbs the simulated world. One solve:

1. ``calculateInverseKinematics`` with null-space limits (joint limits, ranges, rest pose) from
   the previous solution: picks the branch near the rest pose and inside the limits;
2. refinement: plain damped-least-squares calls seeded with the current joint state, repeated
   until the forward kinematics of the copy is within ``pos_tol`` and ``ang_tol`` of the target
   (the null-space variant alone stops about 1 mm short, pulled toward the rest pose);
3. checks: joint limits and, for path following, the jump from the previous solution.

Paths (:meth:`IKSolver.solve_path`) are solved in one call before the physics runs, each
waypoint by Newton steps from the previous solution on a numpy copy of the kinematic chain
(:class:`ArmKinematics`, read from PyBullet's own joint table): 2-3 iterations of ~40 us instead
of 3-4 calls of ~1.5 ms to ``calculateInverseKinematics`` (whose damped steps converge only
linearly and run all 200 iterations). A waypoint where Newton does not converge within the
limits falls back to :meth:`IKSolver.solve`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from robots._urdf import JOINT_LOWER, JOINT_UPPER, URDF_PATH

__all__ = [
    "IKSolver",
    "IKResult",
    "ArmKinematics",
    "TCP_LINK",
    "CAMERA_LINK",
    "tool_down_quat",
    "tool_down_matrices",
    "REST_POSE",
]

TCP_LINK = 9  # "tool_center"
CAMERA_LINK = 10  # "camera_link"
N_ARM = 7
# Shoulder pitched forward, elbow straight, wrist pitched down: the arm reaching flat into the
# shelf. Used as the null-space rest pose.
REST_POSE = (0.0, 1.57, 0.0, 0.0, 0.0, 1.57, 0.0)


def tool_down_quat(theta):
    """Quaternion (x, y, z, w) of the tool pointing down (tool z = -world z), yawed by theta."""
    return (Rotation.from_euler("z", theta) * Rotation.from_euler("x", np.pi)).as_quat()


def tool_down_matrices(theta):
    """Rotation matrices (n, 3, 3) of :func:`tool_down_quat` for an array of yaws (n,)."""
    th = np.atleast_1d(np.asarray(theta, float))
    c, s = np.cos(th), np.sin(th)
    R = np.zeros((len(th), 3, 3))
    # Rz(theta) @ Rx(pi) = [[c, s, 0], [s, -c, 0], [0, 0, -1]].
    R[:, 0, 0], R[:, 0, 1] = c, s
    R[:, 1, 0], R[:, 1, 1] = s, -c
    R[:, 2, 2] = -1.0
    return R


def quat_to_matrix(q):
    """Rotation matrix (3, 3) of a scalar-last quaternion."""
    x, y, z, w = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_error(R_target, R):
    """Rotation vector (3,) taking ``R`` to ``R_target`` (world frame), and its angle."""
    E = R_target @ R.T
    v = np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    # atan2 of sin and cos: accurate at small angles, where arccos of the trace is not
    # (its resolution is about 2e-8 rad, the size of the convergence test).
    s = 0.5 * float(np.sqrt(v @ v))
    ang = float(np.arctan2(s, 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)))
    if ang < 1e-6:
        return 0.5 * v, ang  # first order: sin(ang) ~ ang
    if ang > np.pi - 1e-6:
        # Half turn: the axis from the symmetric part (never reached from a nearby seed).
        w, V = np.linalg.eigh(E + E.T)
        return ang * V[:, -1], ang
    return v * (ang / (2.0 * np.sin(ang))), ang


class ArmKinematics:
    """Forward kinematics and Jacobian of the serial arm in numpy.

    The chain is read from PyBullet's joint table of a loaded body (``getJointInfo``), so it is
    the one the simulator uses: joint ``j`` sits at ``parentFramePos`` with the *inverse* of
    ``parentFrameOrn`` (PyBullet reports the child-to-parent rotation) in its parent's frame and
    turns about its local z. Agrees with ``getLinkState`` to about 1e-7 m.

    Parameters
    ----------
    p : module
        ``pybullet``.
    cid, body : int
        Client and body holding the arm.
    base_position, base_orientation : sequence
        World pose of the base.
    """

    def __init__(self, p, cid, body, base_position, base_orientation):
        n = p.getNumJoints(body, physicsClientId=cid)
        self.parent, self.offset_p, self.offset_R, self.revolute = [], [], [], []
        for j in range(n):
            info = p.getJointInfo(body, j, physicsClientId=cid)
            self.parent.append(int(info[16]))
            self.offset_p.append(np.array(info[14], float))
            self.offset_R.append(quat_to_matrix(info[15]).T)
            self.revolute.append(info[2] == p.JOINT_REVOLUTE)
        self.n_links = n
        self._tails = {}
        self._offsets = [
            (tuple(self.offset_p[j].tolist()), tuple(map(tuple, self.offset_R[j].tolist())))
            for j in range(N_ARM)
        ]
        self.set_base(base_position, base_orientation)
        serial = self.parent[:N_ARM] == list(range(-1, N_ARM - 1))
        if not serial or self.revolute[:N_ARM] != [True] * N_ARM or any(self.revolute[N_ARM:]):
            raise ValueError("expected a serial chain of seven revolute joints, then fixed ones")

    def set_base(self, base_position, base_orientation):
        """Move the chain's base (world pose)."""
        self.base_R = quat_to_matrix(base_orientation)
        self.base_p = np.array(base_position, float)
        self._base_R_rows = tuple(map(tuple, self.base_R.tolist()))
        self._base_p_t = tuple(self.base_p.tolist())

    def _tail(self, link):
        """Constant rotation and offset from the last joint's link to a fixed ``link``."""
        if link not in self._tails:
            R, pos = np.eye(3), np.zeros(3)
            j = link
            while j >= N_ARM:
                # Compose parent-to-child offsets from the link down to the last joint.
                R, pos = self.offset_R[j] @ R, self.offset_p[j] + self.offset_R[j] @ pos
                j = self.parent[j]
            if j != N_ARM - 1:
                raise ValueError(f"link {link} does not hang off the last joint")
            self._tails[link] = (R, pos)
        return self._tails[link]

    def _chain(self, q, link):
        """Joint axes (7, 3), joint origins (7, 3), and the pose of ``link`` (world).

        Plain float arithmetic on 3x3 blocks: for one pose it is several times faster than
        numpy's small-array calls (about 25 us per chain instead of 150).
        """
        cos, sin = math.cos, math.sin
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._base_R_rows
        px, py, pz = self._base_p_t
        Z, O = [], []
        for j in range(N_ARM):
            (ox, oy, oz), ((a00, a01, a02), (a10, a11, a12), (a20, a21, a22)) = self._offsets[j]
            px, py, pz = (
                px + r00 * ox + r01 * oy + r02 * oz,
                py + r10 * ox + r11 * oy + r12 * oz,
                pz + r20 * ox + r21 * oy + r22 * oz,
            )
            # A = R @ offset_R; then R = A @ Rz(q): the third column (the joint axis) stays.
            b00 = r00 * a00 + r01 * a10 + r02 * a20
            b01 = r00 * a01 + r01 * a11 + r02 * a21
            b02 = r00 * a02 + r01 * a12 + r02 * a22
            b10 = r10 * a00 + r11 * a10 + r12 * a20
            b11 = r10 * a01 + r11 * a11 + r12 * a21
            b12 = r10 * a02 + r11 * a12 + r12 * a22
            b20 = r20 * a00 + r21 * a10 + r22 * a20
            b21 = r20 * a01 + r21 * a11 + r22 * a21
            b22 = r20 * a02 + r21 * a12 + r22 * a22
            c, s = cos(q[j]), sin(q[j])
            r00, r01, r02 = c * b00 + s * b01, c * b01 - s * b00, b02
            r10, r11, r12 = c * b10 + s * b11, c * b11 - s * b10, b12
            r20, r21, r22 = c * b20 + s * b21, c * b21 - s * b20, b22
            Z.append((b02, b12, b22))
            O.append((px, py, pz))
        R = np.array([[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]])
        pos = np.array([px, py, pz])
        if link >= N_ARM:
            tR, tp = self._tail(link)
            pos = pos + R @ tp
            R = R @ tR
        elif link != N_ARM - 1:
            raise ValueError("expected the last joint's link or a fixed link after it")
        return np.array(Z), np.array(O), pos, R

    def fk(self, q, link=TCP_LINK):
        """World position (3,) and rotation matrix (3, 3) of ``link``."""
        _, _, pos, R = self._chain(q, link)
        return pos, R

    def frames(self, Q):
        """World frames of the seven joint links for many joint vectors at once.

        Parameters
        ----------
        Q : array-like, shape (n, 7)

        Returns
        -------
        origins : ndarray, shape (n, 7, 3)
            Origin of link ``j`` (the URDF link frame, ``getLinkState(...)[4]``).
        rotations : ndarray, shape (n, 7, 3, 3)
        """
        Q = np.asarray(Q, float).reshape(-1, N_ARM)
        n = len(Q)
        R = np.broadcast_to(self.base_R, (n, 3, 3))
        pos = np.broadcast_to(self.base_p, (n, 3))
        origins = np.empty((n, N_ARM, 3))
        rotations = np.empty((n, N_ARM, 3, 3))
        c, s = np.cos(Q), np.sin(Q)
        for j in range(N_ARM):
            pos = pos + R @ self.offset_p[j]
            B = R @ self.offset_R[j]
            R = np.empty_like(B)
            # B @ Rz(q_j), by columns.
            R[:, :, 0] = c[:, j, None] * B[:, :, 0] + s[:, j, None] * B[:, :, 1]
            R[:, :, 1] = c[:, j, None] * B[:, :, 1] - s[:, j, None] * B[:, :, 0]
            R[:, :, 2] = B[:, :, 2]
            origins[:, j] = pos
            rotations[:, j] = R
        return origins, rotations

    def fk_jacobian(self, q, link=TCP_LINK):
        """Position (3,), rotation (3, 3) and geometric Jacobian (6, 7) of ``link``.

        Rows 0-2: linear velocity of the link origin, rows 3-5: angular velocity (world).
        """
        Z, O, pos, R = self._chain(q, link)
        return pos, R, self.jacobian(Z, O, pos)

    @staticmethod
    def jacobian(Z, O, pos):
        """Geometric Jacobian (6, 7) from joint axes, joint origins and the link origin."""
        D = pos - O
        J = np.empty((6, N_ARM))
        # z x d by components (np.cross costs more than the whole chain for 7 rows).
        J[0] = Z[:, 1] * D[:, 2] - Z[:, 2] * D[:, 1]
        J[1] = Z[:, 2] * D[:, 0] - Z[:, 0] * D[:, 2]
        J[2] = Z[:, 0] * D[:, 1] - Z[:, 1] * D[:, 0]
        J[3:] = Z.T
        return J


@dataclass(frozen=True)
class IKResult:
    """One IK solution.

    Attributes
    ----------
    q : ndarray, shape (7,)
    pos_error : float
        Metres, TCP position of the solution vs target.
    ang_error : float
        Radians, geodesic orientation error.
    ok : bool
        Within tolerances and joint limits.
    iterations : int
    """

    q: np.ndarray
    pos_error: float
    ang_error: float
    ok: bool
    iterations: int


class IKSolver:
    """IK/FK on a private kinematic copy of the arm at a given base pose.

    Parameters
    ----------
    base_position, base_orientation : sequence
        World pose of the arm base (quaternion x, y, z, w).
    pos_tol, ang_tol : float
        Convergence tolerances (m, rad).
    """

    def __init__(self, base_position, base_orientation, pos_tol=1e-4, ang_tol=8.7e-4):
        import pybullet as p  # heavy optional dependency (sim extra)

        self._p = p
        self.cid = p.connect(p.DIRECT)
        self.body = p.loadURDF(
            str(URDF_PATH),
            base_position,
            base_orientation,
            useFixedBase=True,
            physicsClientId=self.cid,
        )
        self.pos_tol = float(pos_tol)
        self.ang_tol = float(ang_tol)
        self.lower = np.array(JOINT_LOWER)
        self.upper = np.array(JOINT_UPPER)
        self.rest = np.array(REST_POSE)
        self.base_position = tuple(float(v) for v in base_position)
        self.base_orientation = tuple(float(v) for v in base_orientation)
        self.kin = ArmKinematics(p, self.cid, self.body, base_position, base_orientation)
        self.n_fallbacks = 0  # path waypoints Newton left to calculateInverseKinematics

    def move_base(self, base_position, base_orientation):
        """Put the kinematic copy's base at a new world pose (a reused solver, another shelf)."""
        self._p.resetBasePositionAndOrientation(
            self.body, base_position, base_orientation, physicsClientId=self.cid
        )
        self.base_position = tuple(float(v) for v in base_position)
        self.base_orientation = tuple(float(v) for v in base_orientation)
        self.kin.set_base(base_position, base_orientation)

    def close(self):
        if self.cid is not None:
            self._p.disconnect(physicsClientId=self.cid)
            self.cid = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def set_q(self, q):
        for j in range(N_ARM):
            self._p.resetJointState(self.body, j, float(q[j]), physicsClientId=self.cid)

    def fk(self, q, link=TCP_LINK):
        """World position (3,) and quaternion (4,) of ``link`` at joint angles ``q``."""
        self.set_q(q)
        ls = self._p.getLinkState(
            self.body, link, computeForwardKinematics=True, physicsClientId=self.cid
        )
        return np.array(ls[4]), np.array(ls[5])

    def _errors(self, q, pos, quat, link=TCP_LINK):
        x, r = self.fk(q, link)
        ep = float(np.linalg.norm(x - pos))
        ea = float((Rotation.from_quat(r) * Rotation.from_quat(quat).inv()).magnitude())
        return ep, ea

    def solve(self, pos, quat, seed=None, max_iter=30, link=TCP_LINK):
        """Joint angles putting the TCP at ``pos`` with orientation ``quat``.

        Parameters
        ----------
        pos : array-like, shape (3,)
        quat : array-like, shape (4,)
        seed : array-like, shape (7,), optional
            Previous solution (continuity); default the rest pose.
        link : int
            Link to place (default the tool centre point).
        """
        p = self._p
        pos = np.asarray(pos, float)
        quat = np.asarray(quat, float)
        seed = self.rest if seed is None else np.asarray(seed, float)
        self.set_q(seed)
        rest = seed if seed is not None else self.rest
        q = np.array(
            p.calculateInverseKinematics(
                self.body,
                link,
                pos.tolist(),
                quat.tolist(),
                lowerLimits=self.lower.tolist(),
                upperLimits=self.upper.tolist(),
                jointRanges=(self.upper - self.lower).tolist(),
                restPoses=list(rest),
                maxNumIterations=200,
                residualThreshold=1e-7,
                physicsClientId=self.cid,
            )[:N_ARM]
        )
        ep, ea = self._errors(q, pos, quat, link)
        it = 0
        while (ep > self.pos_tol or ea > self.ang_tol) and it < max_iter:
            it += 1
            q = np.array(
                p.calculateInverseKinematics(
                    self.body,
                    link,
                    pos.tolist(),
                    quat.tolist(),
                    maxNumIterations=200,
                    residualThreshold=1e-9,
                    physicsClientId=self.cid,
                )[:N_ARM]
            )
            ep, ea = self._errors(q, pos, quat, link)
        in_limits = bool(np.all(q >= self.lower - 1e-9) and np.all(q <= self.upper + 1e-9))
        ok = (
            ep <= max(self.pos_tol, 1e-3) and ea <= max(self.ang_tol, np.deg2rad(0.5)) and in_limits
        )
        return IKResult(q, ep, ea, ok, it)

    def _ok(self, q, ep, ea):
        in_limits = bool(np.all(q >= self.lower - 1e-9) and np.all(q <= self.upper + 1e-9))
        return (
            ep <= max(self.pos_tol, 1e-3) and ea <= max(self.ang_tol, np.deg2rad(0.5)) and in_limits
        )

    def newton(self, pos, R_target, seed, link=TCP_LINK, max_iter=8, damping=1e-6):
        """Newton steps on the numpy chain from ``seed`` toward a pose; None if not converged.

        Each step is the minimum-norm joint change of the linearized 6-D pose error
        (damped by ``damping`` against near-singular Jacobians), so the solution stays on the
        self-motion branch of the seed: the continuity a path needs. Converged means within
        1e-9 m and 1e-8 rad (a thousand times inside the solver tolerances, so a waypoint's
        solution does not depend on where the iteration stopped) and inside the joint limits.

        Returns
        -------
        IKResult or None
        """
        q = np.array(seed, float)
        pos = np.asarray(pos, float)
        lam2 = damping * damping * np.eye(6)
        kin = self.kin
        for it in range(max_iter + 1):
            Z, O, x, R = kin._chain(q, link)
            ep_v = pos - x
            ew, ea = rotation_error(R_target, R)
            ep = float(np.sqrt(ep_v @ ep_v))
            if ep <= 1e-9 and ea <= 1e-8:
                ok = self._ok(q, ep, ea)
                return IKResult(q, ep, ea, ok, it) if ok else None
            if it == max_iter:
                return None
            J = kin.jacobian(Z, O, x)
            q = q + J.T @ np.linalg.solve(J @ J.T + lam2, np.concatenate([ep_v, ew]))
        return None

    def solve_path(
        self, positions, rotations, seed, *, link=TCP_LINK, jump_bound=np.inf, stop_on_failure=True
    ):
        """IK of consecutive waypoints, each seeded by the last accepted solution.

        A waypoint is accepted when its solution is ``ok`` and no joint moved more than
        ``jump_bound`` from the last accepted one (what path following needs); a rejected
        waypoint leaves the seed unchanged, and ends the path when ``stop_on_failure``.
        Newton (:meth:`newton`) first; where it does not converge,
        :meth:`solve` (``calculateInverseKinematics``) with the same seed.

        Parameters
        ----------
        positions : array-like, shape (n, 3)
        rotations : array-like, shape (n, 3, 3)
            World rotation matrices of ``link`` (see :func:`tool_down_matrices`).
        seed : array-like, shape (7,)

        Returns
        -------
        results : list of IKResult
            One per waypoint solved (shorter than ``n`` after a stop).
        jumps : ndarray
            Largest joint change against the seed of each result.
        """
        P = np.asarray(positions, float).reshape(-1, 3)
        Rt = np.asarray(rotations, float).reshape(-1, 3, 3)
        q_prev = np.array(seed, float)
        results, jumps = [], []
        for k in range(len(P)):
            r = self.newton(P[k], Rt[k], q_prev, link)
            if r is None:
                self.n_fallbacks += 1
                quat = Rotation.from_matrix(Rt[k]).as_quat()
                r = self.solve(P[k], quat, seed=q_prev, link=link)
            jump = float(np.max(np.abs(r.q - q_prev)))
            results.append(r)
            jumps.append(jump)
            if r.ok and jump <= jump_bound:
                q_prev = r.q
            elif stop_on_failure:
                break
        return results, np.array(jumps)
