"""Pose paths: validated pose rows, quaternion products, and :func:`densify`.

Pose rows are ``[x, y, theta]`` (2D) or ``[x, y, z, qx, qy, qz, qw]`` (3D, scalar-last). This
module sits just above the geometry (numpy, scipy) because the path check
(:mod:`retrieval.validation`), the planner and the simulators (:mod:`robots`) all interpolate
paths the same way, and the simulators must not import the path check.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.errors import ValidationError
from retrieval.geometry import rot2
from retrieval.tolerances import TOL

__all__ = [
    "DEFAULT_MAX_STEP",
    "DEFAULT_MAX_ANGLE",
    "as_poses",
    "quat_mul",
    "relative_quats",
    "segment_angles",
    "densify",
    "pose_rotations",
]

DEFAULT_MAX_STEP = 1e-3
DEFAULT_MAX_ANGLE = np.deg2rad(0.5)


def as_poses(poses, dim):
    """Pose rows as a float array, shape (n, 3) or (n, 7); raise on a bad shape or value.

    Raises
    ------
    ValidationError
        ``poses``: not (n >= 1, 3 or 7), non-finite, or a zero quaternion.
    """
    P = np.asarray(poses, dtype=float)
    n = 3 if dim == 2 else 7
    if P.ndim != 2 or P.shape[1] != n or len(P) < 1:
        raise ValidationError("poses", f"shape {P.shape}", f"expected (n >= 1, {n})")
    if not np.all(np.isfinite(P)):
        raise ValidationError("poses", "non-finite", "poses must be finite")
    if dim == 3 and np.any(np.linalg.norm(P[:, 3:], axis=1) < TOL.zero):
        raise ValidationError("poses", "zero quaternion", "quaternions must be non-zero")
    return P


def quat_mul(a, b):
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


def relative_quats(P):
    """Unit quaternions of the poses and of the rotations between consecutive ones,
    ``q_i^-1 q_(i+1)`` (what scipy's ``R[:-1].inv() * R[1:]`` gives, without its overhead on
    thousands of densified poses)."""
    Q = P[:, 3:] / np.linalg.norm(P[:, 3:], axis=1, keepdims=True)
    return Q, quat_mul(Q[:-1] * np.array([-1.0, -1.0, -1.0, 1.0]), Q[1:])


def segment_angles(P, dim):
    """Rotation angle between consecutive pose rows, shape (n - 1,): ``|dtheta|`` as given in
    2D, the angle of the relative rotation (at most pi) in 3D."""
    if dim == 2:
        return np.abs(np.diff(P[:, 2]))
    _, r = relative_quats(P)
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
    P = as_poses(poses, dim)
    if len(P) == 1:
        return P.copy()
    step = np.linalg.norm(np.diff(P[:, :dim], axis=0), axis=1)
    ang = segment_angles(P, dim)
    k = np.maximum(1, np.ceil(np.maximum(step / max_step, ang / max_angle)).astype(int))
    seg = np.repeat(np.arange(len(k)), k)
    t = (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)) / np.repeat(k, k)
    pos = P[seg, :dim] + t[:, None] * (P[seg + 1, :dim] - P[seg, :dim])
    if dim == 2:
        th = P[seg, 2] + t * (P[seg + 1, 2] - P[seg, 2])
        out = np.column_stack([pos, th])
    else:
        # Slerp from each pose along the shortest rotation to the next.
        Q, r = relative_quats(P)
        r = np.where(r[:, 3:] < 0, -r, r)
        s = np.linalg.norm(r[:, :3], axis=1)
        angle = 2.0 * np.arctan2(s, r[:, 3])
        axis = r[:, :3] / np.where(s > 0, s, 1.0)[:, None]
        half = 0.5 * t * angle[seg]
        dq = np.column_stack([axis[seg] * np.sin(half)[:, None], np.cos(half)])
        out = np.column_stack([pos, quat_mul(Q[seg], dq)])
    return np.vstack([out, P[-1:]])


def pose_rotations(poses, dim):
    """Rotation matrices of pose rows, shape (n, d, d)."""
    P = np.asarray(poses, float)
    return rot2(P[:, 2]) if dim == 2 else Rotation.from_quat(P[:, 3:]).as_matrix()
