"""Orientation along the path (pipeline step 8) and pose sequences with turn transitions.

2D (``eq:ori_2D``): the body's longest axis follows ``atan2`` of each segment; because the body
is point-symmetric, ``theta`` and ``theta + pi`` occupy the same set and the one nearest the
previous heading is taken (no needless half-turns); headings are kept unwrapped.

3D (``eq:ori_3D``): ``r1`` along the segment, ``r3`` the normal of the hyperplane the edge lies
on, ``r2 = r3 x r1``. An edge of a 3D cell lies on two or more bisectors: the one with the
smallest gap between its two grown obstacles is chosen (the tightest passage decides where the
shortest axis must point). Edges on no bisector (joins, start/goal links, shortcuts) use the
normal of the nearest obstacle boundary instead. Of the four body-symmetric frames the one
closest to the previous orientation is kept, so the orientation is continuous between edges.

At each vertex the robot turns in place (``blend = 0``) or, where that collides, rotates while
moving over a fraction ``blend`` of the two adjacent segments.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from retrieval.poses import pose_rotations
from retrieval.poses import quat_mul as _quat_mul
from retrieval.poses import relative_quats as _relative_quats

__all__ = ["segment_rotations", "build_poses", "densify_blocks", "symmetric_nearest"]

_FLIPS = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)


def _perp(r1):
    a = np.eye(3)[np.argmin(np.abs(r1))]
    v = np.cross(r1, a)
    return v / np.linalg.norm(v)


def segment_rotations(robot, W, normals, start_rot):
    """Body orientation per segment.

    Parameters
    ----------
    W : ndarray, shape (k + 1, d)
        Waypoints.
    normals : ndarray, shape (k, d)
        3D: preferred direction of the shortest axis per segment (ignored in 2D).
    start_rot : float (2D angle) or ndarray (3, 3)

    Returns
    -------
    list of float (2D, unwrapped angles) or list of ndarray (3, 3)
    """
    D = np.diff(W, axis=0)
    out = []
    prev = start_rot
    if robot.dim == 2:
        for dv in D:
            th = float(robot.heading_to_theta(np.arctan2(dv[1], dv[0])))
            th += np.pi * np.round((prev - th) / np.pi)
            out.append(th)
            prev = th
        return out
    prev_r3 = None
    for dv, n in zip(D, normals, strict=True):
        L = np.linalg.norm(dv)
        if L < 1e-15:
            out.append(prev)
            continue
        r1 = dv / L
        r3 = None
        for cand in (n, prev_r3, prev[:, robot.order[0]]):
            if cand is None:
                continue
            v = cand - (cand @ r1) * r1
            if np.linalg.norm(v) > 0.1 * max(np.linalg.norm(cand), 1e-300):
                r3 = v / np.linalg.norm(v)
                break
        if r3 is None:
            r3 = _perp(r1)
        r2 = np.cross(r3, r1)
        R = robot.frame_to_rotation(r1, r2, r3)
        variants = R[None] * _FLIPS[:, None, :]
        ang = np.arccos(np.clip((np.einsum("kij,ij->k", variants, prev) - 1) / 2, -1, 1))
        R = variants[int(np.argmin(ang))]
        out.append(R)
        prev, prev_r3 = R, R[:, robot.order[0]]
    return out


def symmetric_nearest(R, ref):
    """Of the body-symmetric equivalents of rotation ``R`` (half turns about its own axes),
    the one nearest ``ref``; both shape (3, 3)."""
    variants = np.asarray(R, float)[None] * _FLIPS[:, None, :]
    ang = np.arccos(np.clip((np.einsum("kij,ij->k", variants, ref) - 1) / 2, -1, 1))
    return variants[int(np.argmin(ang))]


def _mid(dim, a, b, t=0.5):
    if dim == 2:
        return a + t * (b - a)
    s = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([a, b])))
    return s([t]).as_matrix()[0]


def build_poses(dim, W, seg_rot, start_rot, goal_rot, blend=None):
    """Pose rows for waypoints with per-segment orientation and turns at the vertices.

    Parameters
    ----------
    W : ndarray, shape (k + 1, d)
    seg_rot : list of k orientations (see :func:`segment_rotations`)
    start_rot, goal_rot : orientation at start / goal (``goal_rot`` None: free)
    blend : dict, optional
        Vertex index -> fraction of the adjacent segments over which the turn is spread.

    Returns
    -------
    rows : ndarray, shape (n, 3) or (n, 7)
    blocks : ndarray, shape (n,) int
        The vertex each pose belongs to.
    """
    blend = blend or {}
    k = len(W) - 1
    pos, rot, blk = [], [], []
    for i in range(k + 1):
        r_in = start_rot if i == 0 else seg_rot[i - 1]
        if i < k:
            r_out = seg_rot[i]
        else:
            r_out = r_in if goal_rot is None else goal_rot
        a = float(blend.get(i, 0.0))
        if a <= 0 or k == 0:
            pos += [W[i], W[i]]
            rot += [r_in, r_out]
        elif i == 0:
            pos += [W[0], W[0] + a * (W[1] - W[0])]
            rot += [r_in, r_out]
        elif i == k:
            pos += [W[k] - a * (W[k] - W[k - 1]), W[k]]
            rot += [r_in, r_out]
        else:
            pos += [W[i] - a * (W[i] - W[i - 1]), W[i], W[i] + a * (W[i + 1] - W[i])]
            rot += [r_in, _mid(dim, r_in, r_out), r_out]
        blk += [i] * (len(pos) - len(blk))
    pos = np.array(pos)
    blk = np.array(blk)
    if dim == 2:
        rows = np.column_stack([pos, np.array(rot, float)])
    else:
        rows = np.column_stack([pos, Rotation.from_matrix(np.stack(rot)).as_quat()])
    # Drop exact repeats (in-place turns of zero angle) but keep the first and last pose.
    keep = np.r_[True, np.any(np.abs(np.diff(rows, axis=0)) > 1e-15, axis=1)]
    keep[-1] = True
    return rows[keep], blk[keep]


def densify_blocks(rows, dim, step, max_angle, segments=None):
    """Densify pose rows (as ``retrieval.validation.densify``) and return the source pair index.

    Every pose pair's samples include both its end poses.

    Parameters
    ----------
    segments : array-like of int, optional
        Only these pose pairs ``(p, p + 1)`` (default all); the samples of a pair do not
        depend on which others are densified with it.

    Returns
    -------
    positions : ndarray, shape (m, d)
    rotations : ndarray, shape (m, d, d)
    pair : ndarray, shape (m,) int
        Index ``p`` of the pose pair ``(p, p + 1)`` each sample lies on.
    """
    P = np.asarray(rows, float)
    if len(P) == 1:
        return P[:, :dim], pose_rotations(P, dim), np.zeros(1, int)
    segs = np.arange(len(P) - 1) if segments is None else np.asarray(segments, int)
    L = np.linalg.norm(P[segs + 1, :dim] - P[segs, :dim], axis=1)
    if dim == 2:
        ang = np.abs(P[segs + 1, 2] - P[segs, 2])
    else:
        # Quaternion slerp written out (as retrieval.validation.densify): scipy's Rotation
        # products cost more than the rest of the densification on thousands of samples.

        Q, r = _relative_quats(P)
        r = np.where(r[:, 3:] < 0, -r, r)[segs]
        sn = np.linalg.norm(r[:, :3], axis=1)
        ang = 2.0 * np.arctan2(sn, r[:, 3])
        axis = r[:, :3] / np.where(sn > 0, sn, 1.0)[:, None]
    n = np.maximum(1, np.ceil(np.maximum(L / step, ang / max_angle)).astype(int)) + 1
    seg = np.repeat(segs, n)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n - 1, n)
    pos = P[seg, :dim] + t[:, None] * (P[seg + 1, :dim] - P[seg, :dim])
    if dim == 2:
        th = P[seg, 2] + t * (P[seg + 1, 2] - P[seg, 2])
        c, s = np.cos(th), np.sin(th)
        rots = np.empty((len(th), 2, 2))
        rots[:, 0, 0], rots[:, 0, 1], rots[:, 1, 0], rots[:, 1, 1] = c, -s, s, c
    else:
        k = np.repeat(np.arange(len(segs)), n)
        half = 0.5 * t * ang[k]
        dq = np.column_stack([axis[k] * np.sin(half)[:, None], np.cos(half)])
        rots = Rotation.from_quat(_quat_mul(Q[seg], dq)).as_matrix()
    return pos, rots, seg
