"""Shortcut pass and DMP smoothing (pipeline step 9).

Shortcut (beyond the paper): greedy, from each waypoint the farthest later waypoint reachable by
a straight segment whose point clearance stays at or above ``min(floor, clearance of the
sub-path it replaces)``, so the pass never lowers the clearance below the user's floor nor below
what the roadmap path already had there.

DMP (``Smooth Interpolation Using DMP``): the pose sequence ``[p, theta]`` (3D: ``[p, log R]``,
rotation vectors unwrapped to be continuous) is resampled uniformly in a time proportional to
travelled length (rotation weighted by the longest semi-axis), a discrete DMP learns its forcing
term by locally weighted regression, and the open-loop rollout is the smoothed path, pinned to
the exact start and goal. The DMP is movement_primitives' (the same constants, target forces,
regression and RK4 rollout) written out here: the library integrates step by step in Python
(4-5 ms per path), while the rollout of these linear dynamics is one matrix product.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.spatial.transform import Rotation

from retrieval.planning._graph import segment_clearance

__all__ = ["shortcut", "dmp_smooth", "splice", "path_time", "load_dmp"]

# Offsets of the waypoints a shortcut may jump to: 2, 3, 4, 6, 8, 12, ... (about two per octave).
_OFFSETS = np.unique(np.round(2.0 ** np.arange(1.0, 12.0, 0.5)).astype(int))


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
        # Candidate ends at geometric offsets (and the last waypoint), farthest first: every
        # later waypoint at once costs O(k^2) segment samples on long routes (a maze's route
        # has hundreds of waypoints).
        js = np.unique(np.minimum(i + _OFFSETS, k))[::-1]
        js = js[js > i + 1]
        chosen = i + 1
        c_chosen = float(seg_clear[i])
        if js.size:
            c, _, _ = segment_clearance(field, np.repeat(W[i][None], len(js), 0), W[js], step)
            # min(floor, clearance of segments i .. j - 1) for every j (a running minimum).
            need = np.minimum(floor, np.minimum.accumulate(seg_clear[i:k])[js - i - 1])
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


# The discrete DMP of movement_primitives (Ijspeert et al. 2013, the paper's formulation) with
# its default constants: transformation system tau^2 ydd = alpha_y (beta_y (g - y) - tau yd) + f,
# canonical phase z = exp(-alpha_z t / tau) reaching 0.01 at the end, forcing term
# f(z) = z * sum_i w_i psi_i(z) / sum_i psi_i(z) with Gaussian bases whose neighbours overlap at
# 0.8, learned by ridge regression (LWR) and rolled out open loop with its RK4 scheme.
_ALPHA_Y = 25.0
_BETA_Y = 6.25
_ALPHA_Z = float(-np.log(0.01))
_OVERLAP = 0.8


def _bases(n_weights, alpha_z=_ALPHA_Z, overlap=_OVERLAP):
    """Centres and widths of the forcing-term bases over the phase (``ForcingTerm``'s rule:
    centres at equal times, widths so that each basis is ``overlap`` at the next centre)."""
    t = np.arange(n_weights) * (1.0 / (n_weights - 1))
    centers = np.exp(-alpha_z * t)
    widths = np.empty(n_weights)
    widths[:-1] = float(-np.log(overlap)) / np.diff(centers) ** 2
    widths[-1] = widths[-2]
    return centers, widths


def _activations(z, centers, widths):
    act = np.exp(-widths[:, None] * (z[None, :] - centers[:, None]) ** 2)
    return act / act.sum(axis=0)


def _dmp_fit(T, Y, n_weights, reg, alpha_y=_ALPHA_Y, beta_y=_BETA_Y, alpha_z=_ALPHA_Z):
    """Forcing-term weights (n_dims, n_weights) imitating ``Y`` at times ``T`` (LWR).

    The target forces and the regression are movement_primitives' ``dmp_imitate`` (velocities
    and accelerations by central differences, zero at the end), with the ridge normal
    equations solved by Cholesky instead of ``pinv``: the library's SVD of 40-80 weights took
    30-50 ms on a busy 2-core machine, the Cholesky solve 0.2 ms.
    """
    tau = T[-1] - T[0]
    DT = np.gradient(T)[:, None]
    Yd = np.gradient(Y, axis=0) / DT
    Yd[-1] = 0.0
    Ydd = np.gradient(Yd, axis=0) / DT
    Ydd[-1] = 0.0
    F = tau**2 * Ydd - alpha_y * (beta_y * (Y[-1] - Y) - Yd * tau)
    centers, widths = _bases(n_weights, alpha_z)
    Z = np.exp(-alpha_z * (T - T[0]) / tau)
    X = Z[None, :] * _activations(Z, centers, widths)
    A = X @ X.T + reg * np.eye(n_weights)
    return cho_solve(cho_factor(A), X @ F).T


def _rk4_step(e, v, f0, f1, f2, dt, a, c):
    """One RK4 step of ``ydd = -a (y - g) - c yd + f`` in the error ``e = y - g``, exactly
    movement_primitives' ``dmp_step_rk4`` (forcing at the step's end time, its midpoint
    beyond and one step beyond: the library's own time convention)."""
    h = 0.5 * dt

    def acc(e_, v_, f):
        return -a * e_ - c * v_ + f

    k0 = acc(e, v, f0)
    c1 = v + h * k0
    k1 = acc(e + h * v, c1, f1)
    c2 = v + h * k1
    k2 = acc(e + h * c1, c2, f1)
    c3 = v + dt * k2
    k3 = acc(e + dt * c2, c3, f2)
    return e + dt * (v + dt / 6.0 * (k0 + k1 + k2)), v + dt / 6.0 * (k0 + 2 * k1 + 2 * k2 + k3)


@lru_cache(maxsize=8)
def _rollout_operator(n_steps, alpha_y=_ALPHA_Y, beta_y=_BETA_Y):
    """The open-loop rollout as one linear map (the dynamics are linear with constant
    coefficients): positions ``y_n - g = c0[n] (y_0 - g) + K[n] @ f`` with ``f`` the forcing
    values at the three RK4 times of every step, stacked ``(3 * steps, n_dims)``.

    Returns the step times ``T`` (the library's ``arange``), ``c0`` and ``K``.
    """
    dt = 1.0 / (n_steps - 1)
    T = np.arange(0.0, 1.0 + dt, dt)
    a, c = alpha_y * beta_y, alpha_y
    # Step map x -> M x + B (f0, f1, f2) of the state x = (e, v), from unit inputs.
    M = np.column_stack(
        [_rk4_step(1.0, 0.0, 0, 0, 0, dt, a, c), _rk4_step(0.0, 1.0, 0, 0, 0, dt, a, c)]
    )
    B = np.column_stack([_rk4_step(0.0, 0.0, *np.eye(3)[j], dt, a, c) for j in range(3)])
    N = len(T) - 1
    P = np.empty((N + 1, 2, 2))
    P[0] = np.eye(2)
    for i in range(1, N + 1):
        P[i] = M @ P[i - 1]
    G = P[:, 0, :] @ B  # (N + 1, 3): first row of M^m B
    n = np.arange(N + 1)[:, None]
    k = np.arange(1, N + 1)[None, :]
    lag = np.where(k <= n, n - k, -1)
    K = np.where((lag >= 0)[:, :, None], G[np.maximum(lag, 0)], 0.0).reshape(N + 1, 3 * N)
    c0 = P[:, 0, 0].copy()
    for arr in (T, c0, K):
        arr.flags.writeable = False
    return T, c0, K


def _dmp_rollout(W, start, goal, n_steps, alpha_z=_ALPHA_Z):
    """Open-loop DMP positions (n_steps, n_dims) from ``start`` to ``goal`` (zero velocities)."""
    T, c0, K = _rollout_operator(n_steps)
    dt = np.diff(T)
    t = np.stack([T[1:], T[1:] + 0.5 * dt, T[1:] + dt], axis=1).ravel()  # (3 * steps,)
    z = np.exp(-alpha_z * t)
    centers, widths = _bases(W.shape[1], alpha_z)
    f = (z[None, :] * (W @ _activations(z, centers, widths))).T  # (3 * steps, n_dims)
    Y = goal + c0[:, None] * (start - goal) + K @ f
    return Y[:n_steps]


def _imitate(dmp, T, Y, reg):
    """``dmp.imitate(T, Y, regularization_coefficient=reg)`` for a movement_primitives DMP,
    with the weights of :func:`_dmp_fit` (the same forces and regression, a Cholesky solve)."""
    ft = dmp.forcing_term
    W = _dmp_fit(T, Y, dmp.n_weights_per_dim, reg, dmp.alpha_y, dmp.beta_y, ft.alpha_z)
    ft.weights_[:, :] = W
    dmp.configure(start_y=Y[0], goal_y=Y[-1])


def dmp_smooth(rows, dim, r_rot, n_weights, n_steps=60):
    """DMP-smoothed pose rows (first and last equal the input's), shape (n_steps, 3 | 7)."""
    Y = to_coords(rows, dim)
    t = path_time(Y, dim, r_rot)
    tu = np.linspace(0.0, 1.0, n_steps)
    Yu = np.column_stack([np.interp(tu, t, Y[:, c]) for c in range(Y.shape[1])])
    W = _dmp_fit(tu, Yu, n_weights, 1e-8)
    Ys = _dmp_rollout(W, Yu[0], Yu[-1], n_steps)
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
