"""Shortcut pass and DMP smoothing (pipeline step 9).

Shortcut (beyond the paper): greedy, from each waypoint the farthest later waypoint reachable by
a straight segment whose point clearance stays at or above ``min(floor, clearance of the
sub-path it replaces)``, so the pass never lowers the clearance below the user's floor nor below
what the roadmap path already had there.

DMP (``Smooth Interpolation Using DMP``): the pose sequence ``[p, theta]`` (3D: ``[p, log R]``,
rotation vectors unwrapped to be continuous) is resampled uniformly in a time proportional to
travelled length (rotation weighted by the longest semi-axis), a discrete DMP learns its forcing
term by locally weighted regression (``movement_primitives.dmp.DMP.imitate``), and the open-loop
rollout is the smoothed path, pinned to the exact start and goal.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.planning._graph import segment_clearance

__all__ = ["shortcut", "dmp_smooth", "splice", "path_time", "load_dmp"]


def shortcut(field, W, seg_clear, floor, step):
    """Greedy shortcut of waypoints.

    Parameters
    ----------
    W : ndarray, shape (k + 1, d)
    seg_clear : ndarray, shape (k,)
        Clearance of each original segment.
    floor : float

    Returns
    -------
    keep : list of int
        Indices of the waypoints kept (first and last included).
    clear : list of float
        Clearance of each new segment.
    """
    k = len(W) - 1
    keep, clear = [0], []
    i = 0
    while i < k:
        js = np.arange(k, i + 1, -1)
        chosen = i + 1
        c_chosen = float(seg_clear[i])
        if js.size:
            c, _, _ = segment_clearance(field, np.repeat(W[i][None], len(js), 0), W[js], step)
            need = np.array([min(floor, seg_clear[i:j].min()) for j in js])
            ok = (c >= need) & (c > 0)
            if ok.any():
                m = int(np.argmax(ok))
                chosen, c_chosen = int(js[m]), float(c[m])
        keep.append(chosen)
        clear.append(c_chosen)
        i = chosen
    return keep, clear


def _unwrap_rotvec(rv):
    out = rv.copy()
    for i in range(1, len(out)):
        v = out[i]
        a = np.linalg.norm(v)
        if a < 1e-12:
            continue
        ax = v / a
        # v and v - 2 pi ax (and + 2 pi ax) are the same rotation; keep the one nearest.
        cands = [v, v - 2 * np.pi * ax, v + 2 * np.pi * ax]
        out[i] = min(cands, key=lambda c: np.linalg.norm(c - out[i - 1]))
    return out


def to_coords(rows, dim):
    """Pose rows to smoothing coordinates ``[p, theta]`` (2D) or ``[p, rotvec]`` (3D)."""
    if dim == 2:
        return np.asarray(rows, float).copy()
    rv = Rotation.from_quat(rows[:, 3:]).as_rotvec()
    return np.column_stack([rows[:, :3], _unwrap_rotvec(rv)])


def from_coords(Y, dim):
    if dim == 2:
        return Y
    return np.column_stack([Y[:, :3], Rotation.from_rotvec(Y[:, 3:]).as_quat()])


def path_time(Y, dim, r_rot):
    """Normalized time in [0, 1] proportional to length, rotation weighted by ``r_rot``."""
    dp = np.linalg.norm(np.diff(Y[:, :dim], axis=0), axis=1)
    dr = np.linalg.norm(np.diff(Y[:, dim:], axis=0), axis=1) * r_rot
    s = np.r_[0.0, np.cumsum(np.hypot(dp, dr))]
    return s / s[-1] if s[-1] > 0 else np.linspace(0, 1, len(s))


def load_dmp():
    """The ``movement_primitives`` DMP class, imported on first use (a heavy-ish leaf import)."""
    from movement_primitives.dmp import DMP

    return DMP


def _imitate(dmp, T, Y, reg):
    """``dmp.imitate(T, Y, regularization_coefficient=reg)`` with a Cholesky solve.

    movement_primitives solves its ridge regression with ``pinv`` (an SVD); for 40-80 weights a
    multithreaded BLAS SVD takes 30-50 ms on a busy 2-core machine, against 0.2 ms for the
    Cholesky solve of the same positive definite normal equations. Same forces, design matrix
    and regularization as the library's ``dmp_imitate``; falls back to ``dmp.imitate`` if the
    library's internals differ or the system is not numerically positive definite.
    """
    from scipy.linalg import LinAlgError, cho_factor, cho_solve

    try:
        from movement_primitives.dmp._dmp import determine_forces
        from movement_primitives.dmp._forcing_term import ForcingTerm

        ft = dmp.forcing_term
        forcing = ForcingTerm(
            Y.shape[1], dmp.n_weights_per_dim, T[-1], T[0], ft.overlap, ft.alpha_z
        )
        F, start_y, _, _, goal_y, _, _ = determine_forces(
            T, Y, dmp.alpha_y, dmp.beta_y, ft.alpha_z, False, dmp.smooth_scaling
        )
        X = forcing.design_matrix(T)
        A = X @ X.T + reg * np.eye(X.shape[0])
        W = cho_solve(cho_factor(A), X @ F).T
        if not np.all(np.isfinite(W)):
            raise LinAlgError("non-finite weights")
    except (ImportError, AttributeError, TypeError, LinAlgError):
        dmp.imitate(T, Y, regularization_coefficient=reg)
        return
    ft.weights_[:, :] = W
    dmp.configure(start_y=start_y, goal_y=goal_y)


def dmp_smooth(rows, dim, r_rot, n_weights, n_steps=60):
    """DMP-smoothed pose rows (first and last equal the input's), shape (n_steps, 3 | 7)."""
    Y = to_coords(rows, dim)
    t = path_time(Y, dim, r_rot)
    tu = np.linspace(0.0, 1.0, n_steps)
    Yu = np.column_stack([np.interp(tu, t, Y[:, c]) for c in range(Y.shape[1])])
    DMP = load_dmp()
    dmp = DMP(Y.shape[1], execution_time=1.0, dt=1.0 / (n_steps - 1), n_weights_per_dim=n_weights)
    _imitate(dmp, tu, Yu, 1e-8)
    _, Ys = dmp.open_loop()
    Ys = Ys[:n_steps]
    Ys[0] = Y[0]
    Ys[-1] = Y[-1]
    out = from_coords(Ys, dim)
    if dim == 3:
        out[-1, 3:] = rows[-1, 3:]
    return out


def splice(smooth_rows, raw_rows, dim, r_rot, bad, pad):
    """Replace windows of the smoothed path around ``bad`` sample indices by the raw path.

    ``smooth_rows`` are uniform in the raw path's time; each window ``[a, b]`` (widened by
    ``pad`` samples) is replaced by the raw rows with time inside it, entered and left at the
    raw path's own poses at ``t_a`` and ``t_b``.
    """
    n = len(smooth_rows)
    tu = np.linspace(0.0, 1.0, n)
    Yr = to_coords(raw_rows, dim)
    tr = path_time(Yr, dim, r_rot)
    Ys = to_coords(smooth_rows, dim)
    mask = np.zeros(n, bool)
    for b in np.atleast_1d(bad):
        mask[max(0, b - pad) : min(n, b + pad + 2)] = True
    out = []
    i = 0
    while i < n:
        if not mask[i]:
            out.append(Ys[i])
            i += 1
            continue
        j = i
        while j + 1 < n and mask[j + 1]:
            j += 1
        ta, tb = tu[i], tu[j]
        inner = (tr > ta) & (tr < tb)
        ends = [
            np.array([np.interp(tt, tr, Yr[:, c]) for c in range(Yr.shape[1])]) for tt in (ta, tb)
        ]
        out.append(ends[0])
        out.extend(Yr[inner])
        out.append(ends[1])
        i = j + 1
    Y = np.array(out)
    # The rotation-vector branch of the raw and the smoothed path can differ by 2 pi.
    if dim == 3:
        Y[:, 3:] = _unwrap_rotvec(Y[:, 3:])
    rows = from_coords(Y, dim)
    rows[0], rows[-1] = raw_rows[0], raw_rows[-1]
    return rows
