"""Compiled robust Levenberg-Marquardt of the superellipse outline fit (Numba), with its starts
and start selection: the fit of :func:`perception._fit.fit_superellipses` after its OpenCV
calls, in one call (:func:`fit_batch`) instead of some 80 small NumPy operations per object.

The residual of an outline point is its first-order geometric distance to the curve,
``(N - 1) / |grad N|`` (see :mod:`perception._fit`). An evaluation (:func:`_evaluate`) runs
the per-point chain of the residuals phase by phase (:func:`_gauge_parts`), then the analytic
Gauss-Newton Jacobian, then the robust cost and the normal equations in scalar accumulators.
The iteration (:func:`_lm_one`): IRLS weights from the robust loss (the Gauss-Newton matrix
weighted by ``rho'(z)``, ``z = (r / f_scale)^2``: the exact gradient of
``0.5 f_scale^2 sum rho(z)``, the ``rho''`` term dropped), Marquardt damping
``lambda diag(J^T W J)`` (steps invariant to parameter scaling), the bound active set with
clipped steps, and the ``ftol`` / ``xtol`` / stall tests; each problem stops on its own.

Compiled on first use and cached next to this file (``python -m perception._warmup``). The
kernels call only functions of this module (a cached kernel is not recompiled when a callee in
another module changes).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["fit_batch", "clean_points", "LOSS_CODES"]

LOSS_CODES = {"linear": 0, "soft_l1": 1, "cauchy": 2, "huber": 3, "arctan": 4}
_TINY = 1e-300
_EPS_LO, _EPS_HI = 0.05, 1.95


@numba.njit(cache=True, inline="always")
def _rho_drho(z, loss):
    if loss == 0:
        return z, 1.0
    if loss == 1:
        t = np.sqrt(1.0 + z)
        return 2.0 * (t - 1.0), 1.0 / t
    if loss == 2:
        return np.log1p(z), 1.0 / (1.0 + z)
    if loss == 3:
        if z > 1.0:
            sz = np.sqrt(z)
            return 2.0 * sz - 1.0, 1.0 / sz
        return z, 1.0
    return np.arctan(z), 1.0 / (1.0 + z * z)


@numba.njit(cache=True)
def _gauge_parts(x, pts, n_pts, W):
    """The per-point chain of the gauge up to its transcendental functions, phase by phase
    into the rows of ``W`` (8, m): ``u, v, m, q, log q, q^p, log1p(q^p), (1 + q^p)^(1/p)``.

    One short loop per function instead of one loop through all of them: each point's chain
    is some ten dependent divisions and calls, and a loop over whole chains runs at their
    latency; short loops of independent iterations overlap them (the same operations, so
    the same numbers: the residuals and Jacobian in half the time, 9 us instead of 17 at 160
    points).

    Returns
    -------
    a, b, p : float
        Semi-axes and ``2 / eps`` of ``x``.
    """
    c, s = np.cos(x[2]), np.sin(x[2])
    a, b = np.exp(x[3]), np.exp(x[4])
    zc = min(max(x[5], -60.0), 60.0)
    sig = 1.0 / (1.0 + np.exp(-zc))
    p = 2.0 / (_EPS_LO + (_EPS_HI - _EPS_LO) * sig)
    U, V, Mm, Q, LQ, TQ, LSS, ROOT = W[0], W[1], W[2], W[3], W[4], W[5], W[6], W[7]
    for i in range(n_pts):
        dx = pts[i, 0] - x[0]
        dy = pts[i, 1] - x[1]
        u = (c * dx + s * dy) / a
        v = (c * dy - s * dx) / b
        au, av = abs(u), abs(v)
        big = au >= av
        # Max-scaled: N = m (1 + q^p)^(1/p), q = min / max <= 1, so the power never
        # overflows and only the smaller coordinate needs one.
        m = max(au if big else av, _TINY)
        U[i], V[i], Mm[i] = u, v, m
        Q[i] = max((av if big else au) / m, _TINY)
    for i in range(n_pts):
        LQ[i] = np.log(Q[i])
    for i in range(n_pts):
        TQ[i] = np.exp(p * LQ[i])
    for i in range(n_pts):
        LSS[i] = np.log1p(TQ[i])
    for i in range(n_pts):
        ROOT[i] = np.exp(LSS[i] / p)
    return a, b, p


@numba.njit(cache=True)
def _se_terms(x, pts, sw, n_pts, r, J, W):
    """Weighted residuals and Jacobian (``_terms``) of the first ``n_pts`` points, into
    ``r``, ``J`` (``W``: work array, see :func:`_gauge_parts`)."""
    a, b, p = _gauge_parts(x, pts, n_pts, W)
    c, s = np.cos(x[2]), np.sin(x[2])
    zc = min(max(x[5], -60.0), 60.0)
    sig = 1.0 / (1.0 + np.exp(-zc))
    dz = (-0.5 * (_EPS_HI - _EPS_LO)) * p * p * sig * (1.0 - sig)
    for i in range(n_pts):
        u, v, m, q = W[0, i], W[1, i], W[2, i], W[3, i]
        lq, tq, lss, root = W[4, i], W[5, i], W[6, i], W[7, i]
        big = abs(u) >= abs(v)
        ssum = 1.0 + tq
        n = m * root
        k = root / ssum
        # dN/du = sign(u) (|u| / N)^(p - 1): k for the larger coordinate, (tq / q) k for
        # the smaller one.
        ks = (tq / q) * k
        su = 1.0 if u > 0 else (-1.0 if u < 0 else 0.0)
        sv = 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
        nu = su * (k if big else ks)
        nv = sv * (ks if big else k)
        gu, gv = nu / a, nv / b
        h = 1.0 / max(np.sqrt(gu * gu + gv * gv), 1e-12)
        swh = sw[i] * h
        r[i] = swh * (n - 1.0)
        dn_dp = n * ((tq * lq) / (p * ssum) - lss / (p * p))
        J[0, i] = -(gu * c - gv * s) * swh
        J[1, i] = -(gu * s + gv * c) * swh
        J[2, i] = (nu * v * (b / a) - nv * u * (a / b)) * swh
        J[3, i] = -nu * u * swh
        J[4, i] = -nv * v * swh
        J[5, i] = dn_dp * dz * swh


@numba.njit(cache=True)
def _cost_normal_equations(r, J, n_pts, loss, f_scale, A, g, w):
    """Robust cost ``0.5 f^2 sum rho`` of the residuals, and the IRLS normal equations
    ``J^T W J``, ``J^T W r`` (``W = rho'``, into ``w``) into ``A``, ``g``.

    Every entry is summed point by point (``A[j, k] += (J[j] w) J[k]``), in scalar
    accumulators rather than in ``A``, a third of the rows per loop (all 27 sums in one loop
    do not fit the registers): a third of the cost of accumulating into ``A``.
    """
    inv = 1.0 / (f_scale * f_scale)
    total = 0.0
    for i in range(n_pts):
        ri = r[i]
        rho, wi = _rho_drho(ri * ri * inv, loss)
        total += rho
        w[i] = wi
    g0 = g1 = g2 = g3 = g4 = g5 = 0.0
    a00 = a10 = a11 = a20 = a21 = a22 = 0.0
    for i in range(n_pts):
        ri, wi = r[i], w[i]
        j0, j1, j2 = J[0, i], J[1, i], J[2, i]
        w0, w1, w2 = j0 * wi, j1 * wi, j2 * wi
        g0 += w0 * ri
        g1 += w1 * ri
        g2 += w2 * ri
        a00 += w0 * j0
        a10 += w1 * j0
        a11 += w1 * j1
        a20 += w2 * j0
        a21 += w2 * j1
        a22 += w2 * j2
    a30 = a31 = a32 = a33 = a40 = a41 = a42 = a43 = a44 = 0.0
    for i in range(n_pts):
        ri, wi = r[i], w[i]
        j0, j1, j2, j3, j4 = J[0, i], J[1, i], J[2, i], J[3, i], J[4, i]
        w3, w4 = j3 * wi, j4 * wi
        g3 += w3 * ri
        g4 += w4 * ri
        a30 += w3 * j0
        a31 += w3 * j1
        a32 += w3 * j2
        a33 += w3 * j3
        a40 += w4 * j0
        a41 += w4 * j1
        a42 += w4 * j2
        a43 += w4 * j3
        a44 += w4 * j4
    a50 = a51 = a52 = a53 = a54 = a55 = 0.0
    for i in range(n_pts):
        ri, wi = r[i], w[i]
        j0, j1, j2, j3, j4, j5 = J[0, i], J[1, i], J[2, i], J[3, i], J[4, i], J[5, i]
        w5 = j5 * wi
        g5 += w5 * ri
        a50 += w5 * j0
        a51 += w5 * j1
        a52 += w5 * j2
        a53 += w5 * j3
        a54 += w5 * j4
        a55 += w5 * j5
    g[0], g[1], g[2], g[3], g[4], g[5] = g0, g1, g2, g3, g4, g5
    A[0, 0], A[1, 1], A[2, 2], A[3, 3], A[4, 4], A[5, 5] = a00, a11, a22, a33, a44, a55
    A[1, 0] = A[0, 1] = a10
    A[2, 0] = A[0, 2] = a20
    A[2, 1] = A[1, 2] = a21
    A[3, 0] = A[0, 3] = a30
    A[3, 1] = A[1, 3] = a31
    A[3, 2] = A[2, 3] = a32
    A[4, 0] = A[0, 4] = a40
    A[4, 1] = A[1, 4] = a41
    A[4, 2] = A[2, 4] = a42
    A[4, 3] = A[3, 4] = a43
    A[5, 0] = A[0, 5] = a50
    A[5, 1] = A[1, 5] = a51
    A[5, 2] = A[2, 5] = a52
    A[5, 3] = A[3, 5] = a53
    A[5, 4] = A[4, 5] = a54
    return 0.5 * f_scale * f_scale * total


@numba.njit(cache=True)
def _evaluate(x, pts, sw, n_pts, loss, f_scale, r, J, W, A, g):
    """Robust cost at ``x`` of the first ``n_pts`` points; the weighted residuals into
    ``r`` and the normal equations into ``A``, ``g`` (``J``, ``W``: work arrays)."""
    _se_terms(x, pts, sw, n_pts, r, J, W)
    return _cost_normal_equations(r, J, n_pts, loss, f_scale, A, g, W[0])


@numba.njit(cache=True)
def _residuals(x, pts, sw, n_pts, weighted, r, W):
    """The residuals of ``_terms`` (weighted by ``sw``, or not) of the first ``n_pts``
    points into ``r``, without the Jacobian (``W``: work array)."""
    a, b, p = _gauge_parts(x, pts, n_pts, W)
    for i in range(n_pts):
        u, v, m, q, tq, root = W[0, i], W[1, i], W[2, i], W[3, i], W[5, i], W[7, i]
        big = abs(u) >= abs(v)
        k = root / (1.0 + tq)
        ks = (tq / q) * k
        su = 1.0 if u > 0 else (-1.0 if u < 0 else 0.0)
        sv = 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
        nu = su * (k if big else ks)
        nv = sv * (ks if big else k)
        gu, gv = nu / a, nv / b
        h = 1.0 / max(np.sqrt(gu * gu + gv * gv), 1e-12)
        r[i] = (sw[i] * h if weighted else h) * (m * root - 1.0)


@numba.njit(cache=True)
def _robust_cost(r, n_pts, loss, f_scale):
    inv = 1.0 / (f_scale * f_scale)
    total = 0.0
    for i in range(n_pts):
        total += _rho_drho(r[i] * r[i] * inv, loss)[0]
    return 0.5 * f_scale * f_scale * total


@numba.njit(cache=True)
def _lm_one(
    x, pts, sw, n_pts, loss, f_scale, max_iter, ftol, xtol, lam0, lo, hi, k_stall, s_tol, r_out
):
    """LM of one problem from ``x`` (updated in place); the weighted residuals at the
    returned ``x`` into ``r_out``. Returns ``(cost, converged, n_iter)``."""
    n_par = 6
    r = np.empty(n_pts)
    r_t = np.empty(n_pts)
    J = np.empty((n_par, n_pts))
    W = np.empty((8, n_pts))
    A = np.empty((n_par, n_par))
    g = np.empty(n_par)
    A_t = np.empty((n_par, n_par))
    g_t = np.empty(n_par)
    gh = np.empty(n_par)
    M = np.empty((n_par, n_par))
    x_try = np.empty(n_par)
    held = np.zeros(n_par, np.bool_)
    hist = np.empty(max(k_stall, 1))
    conv = False
    n_iter = 0
    cost = _evaluate(x, pts, sw, n_pts, loss, f_scale, r, J, W, A, g)
    if not np.isfinite(cost):
        r_out[:n_pts] = r
        return np.inf, conv, n_iter
    lam = lam0
    n_acc = 0
    for _ in range(max_iter):
        finite = True
        for j in range(n_par):
            if not np.isfinite(g[j]):
                finite = False
            for k in range(n_par):
                if not np.isfinite(A[j, k]):
                    finite = False
        if not finite:
            break
        d_max = 0.0
        for j in range(n_par):
            d_max = max(d_max, A[j, j])
        floor = 1e-12 * max(d_max, 1e-300)
        # Active set: a parameter on its bound that the gradient pushes outwards is
        # held fixed (its row and column out of the system).
        for j in range(n_par):
            held[j] = (x[j] <= lo[j] and g[j] > 0) or (x[j] >= hi[j] and g[j] < 0)
        for j in range(n_par):
            for k in range(n_par):
                M[j, k] = 0.0 if (held[j] or held[k]) else A[j, k]
            M[j, j] += lam * max(A[j, j], floor)
            gh[j] = 0.0 if held[j] else g[j]
        dx = -np.linalg.solve(M, gh)
        step2 = 0.0
        x2 = 0.0
        for j in range(n_par):
            x_try[j] = min(max(x[j] + dx[j], lo[j]), hi[j])
            dj = x_try[j] - x[j]
            step2 += dj * dj
            x2 += x[j] * x[j]
        c_try = _evaluate(x_try, pts, sw, n_pts, loss, f_scale, r_t, J, W, A_t, g_t)
        good = np.isfinite(c_try) and c_try < cost
        n_iter += 1
        done = np.sqrt(step2) <= xtol * (xtol + np.sqrt(x2))
        if good:
            done = done or (cost - c_try <= ftol * cost)
            if k_stall > 0:
                slot = n_acc % k_stall
                oldest = hist[slot] if n_acc >= k_stall else np.inf
                hist[slot] = cost
                n_acc += 1
                if oldest - c_try < s_tol * c_try:
                    done = True
            x[:] = x_try
            cost = c_try
            r, r_t = r_t, r
            A, A_t = A_t, A
            g, g_t = g_t, g
            lam = max(lam * 0.3, 1e-9)
        else:
            lam = lam * 10.0
        if lam > 1e12:
            done = True
        if done:
            conv = True
            break
    r_out[:n_pts] = r
    return cost, conv, n_iter


@numba.njit(cache=True)
def _rms_full_weight(r, sw, n_pts):
    """RMS of the residuals whose weight is full (all if none is)."""
    k = 0
    total = 0.0
    for i in range(n_pts):
        if sw[i] >= 1.0:
            total += r[i] * r[i]
            k += 1
    if k == 0:
        for i in range(n_pts):
            total += r[i] * r[i]
        k = n_pts
    return np.sqrt(total / k)


@numba.njit(cache=True)
def _z_of(eps):
    f = min(max((eps - _EPS_LO) / (_EPS_HI - _EPS_LO), 1e-6), 1 - 1e-6)
    return math.log(f / (1.0 - f))


@numba.njit(cache=True)
def _eps_of(z):
    zc = min(max(z, -60.0), 60.0)
    return _EPS_LO + (_EPS_HI - _EPS_LO) * (1.0 / (1.0 + np.exp(-zc)))


@numba.njit(cache=True)
def _object_starts(pts, th_rect, area, eps_grid, neg_ratio_grid, tol_angle, out):
    """The starts of one outline (see :mod:`perception._fit`) given its ``minAreaRect``
    angle (radians) and hull area: the start vectors into the rows of ``out`` (4, 6);
    returns ``(n, isotropic)``."""
    n = pts.shape[0]
    cx = 0.0
    cy = 0.0
    for i in range(n):
        cx += pts[i, 0]
        cy += pts[i, 1]
    cx /= n
    cy /= n
    sxx = syy = sxy = 0.0
    for i in range(n):
        dx, dy = pts[i, 0] - cx, pts[i, 1] - cy
        sxx += dx * dx
        syy += dy * dy
        sxy += dx * dy
    half_tr, det_root = 0.5 * (sxx + syy), math.hypot(0.5 * (sxx - syy), sxy)
    w_small, w_big = half_tr - det_root, half_tr + det_root
    th_pca = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    diff = abs(((th_pca - th_rect) + np.pi / 4) % (np.pi / 2) - np.pi / 4)
    ns = 1 if diff < tol_angle else 2
    for j in range(ns):
        th = th_pca if j == 0 else th_rect
        ct, st = math.cos(th), math.sin(th)
        lo0 = lo1 = np.inf
        hi0 = hi1 = -np.inf
        for i in range(n):
            dx, dy = pts[i, 0] - cx, pts[i, 1] - cy
            p0 = dx * ct + dy * st
            p1 = dx * -st + dy * ct
            lo0, hi0 = min(lo0, p0), max(hi0, p0)
            lo1, hi1 = min(lo1, p1), max(hi1, p1)
        m0, m1 = 0.5 * (lo0 + hi0), 0.5 * (lo1 + hi1)
        a = max(0.5 * (hi0 - lo0), 1e-4)
        b = max(0.5 * (hi1 - lo1), 1e-4)
        e0 = np.interp(-(area / (4 * a * b)), neg_ratio_grid, eps_grid)
        e0 = min(max(e0, _EPS_LO + 0.02), _EPS_HI - 0.02)
        out[j, 0] = cx + ct * m0 - st * m1
        out[j, 1] = cy + st * m0 + ct * m1
        out[j, 2] = th
        out[j, 3] = math.log(a)
        out[j, 4] = math.log(b)
        out[j, 5] = _z_of(e0)
    isotropic = w_small > 0.7 * w_big
    if isotropic:
        for j in range(ns):
            out[ns + j, :] = out[j]
            out[ns + j, 2] += np.pi / 4
            out[ns + j, 5] = _z_of(2.0 - _eps_of(out[j, 5]))
        ns *= 2
    return ns, isotropic


@numba.njit(cache=True)
def clean_points(raw, w, raw_off):
    """The finite points of every outline and the square roots of their weights clipped to
    [0, 1], packed, with the new offsets."""
    n_obj = raw_off.shape[0] - 1
    pts = np.empty_like(raw)
    sw = np.empty(raw.shape[0])
    off = np.zeros(n_obj + 1, np.int64)
    k = 0
    for o in range(n_obj):
        for i in range(raw_off[o], raw_off[o + 1]):
            if np.isfinite(raw[i, 0]) and np.isfinite(raw[i, 1]) and np.isfinite(w[i]):
                pts[k, 0], pts[k, 1] = raw[i, 0], raw[i, 1]
                sw[k] = np.sqrt(min(max(w[i], 0.0), 1.0))
                k += 1
        off[o + 1] = k
    return pts[:k], sw[:k], off


@numba.njit(cache=True)
def fit_batch(
    pts,
    sw,
    off,
    th_rect,
    area,
    eps_grid,
    neg_ratio_grid,
    tol_angle,
    loss,
    f_scale,
    max_iter,
    ftol,
    xtol,
    lam0,
    lo,
    hi,
    k_stall,
    s_tol,
    accept_rms,
):
    """The fit of :func:`perception._fit.fit_superellipses` after the OpenCV calls.

    Parameters
    ----------
    pts : ndarray, shape (N, 2)
        Clean outline points of all objects, object ``o`` in ``off[o]:off[o + 1]``.
    sw : ndarray, shape (N,)
        Their square-root weights.
    off : ndarray, shape (n_obj + 1,)
    th_rect, area : ndarray, shape (n_obj,)
        ``cv2.minAreaRect`` angle (radians) and convex hull area of each outline.

    Returns
    -------
    best_x : ndarray, shape (n_obj, 6)
    best_cost : ndarray, shape (n_obj,)
        ``inf`` where no start had a finite cost.
    best_ok : ndarray, shape (n_obj,), bool
    residuals : ndarray, shape (N,)
        Unweighted residuals at ``best_x``.
    shape : ndarray, shape (n_obj, 6)
        Canonical ``(a, b, eps, cx, cy, theta)`` of ``best_x``.
    """
    n_obj = off.shape[0] - 1
    X0 = np.empty((4 * n_obj, 6))
    n_start = np.zeros(n_obj, np.int64)
    iso = np.zeros(n_obj, np.bool_)
    cost0 = np.full(4 * n_obj, np.inf)
    width = 1
    for o in range(n_obj):
        width = max(width, off[o + 1] - off[o])
    r = np.empty(width)
    W = np.empty((8, width))
    for o in range(n_obj):
        o0, o1 = off[o], off[o + 1]
        n_start[o], iso[o] = _object_starts(
            pts[o0:o1],
            th_rect[o],
            area[o],
            eps_grid,
            neg_ratio_grid,
            tol_angle,
            X0[4 * o : 4 * o + 4],
        )
        for j in range(n_start[o]):
            _residuals(X0[4 * o + j], pts[o0:o1], sw[o0:o1], o1 - o0, True, r, W)
            c = _robust_cost(r, o1 - o0, loss, f_scale)
            if np.isfinite(c):
                cost0[4 * o + j] = c
    # Start order: the best of each reading (isotropic, both in the
    # first round), else by cost (stable), the first in the first round.
    round1 = np.empty(4 * n_obj, np.int64)
    later = np.empty(4 * n_obj, np.int64)
    n1 = n2 = 0
    for o in range(n_obj):
        f, ns = 4 * o, n_start[o]
        if iso[o]:
            half = ns // 2
            for h0 in (0, half):
                best = f + h0
                for j in range(f + h0 + 1, f + h0 + half):
                    if cost0[j] < cost0[best]:
                        best = j
                round1[n1] = best
                n1 += 1
        elif ns == 2 and cost0[f + 1] < cost0[f]:
            round1[n1] = f + 1
            later[n2] = f
            n1 += 1
            n2 += 1
        else:
            round1[n1] = f
            n1 += 1
            if ns == 2:
                later[n2] = f + 1
                n2 += 1
    best_x = np.empty((n_obj, 6))
    for o in range(n_obj):
        best_x[o] = X0[4 * o]
    best_cost = np.full(n_obj, np.inf)
    best_ok = np.zeros(n_obj, np.bool_)
    best_rms = np.full(n_obj, np.inf)
    x = np.empty(6)
    for rnd in range(2):
        for t in range(n1 if rnd == 0 else n2):
            j = round1[t] if rnd == 0 else later[t]
            o = j // 4
            if rnd == 1 and best_rms[o] <= accept_rms:
                continue
            o0, o1 = off[o], off[o + 1]
            x[:] = X0[j]
            cost, conv, _ = _lm_one(
                x,
                pts[o0:o1],
                sw[o0:o1],
                o1 - o0,
                loss,
                f_scale,
                max_iter,
                ftol,
                xtol,
                lam0,
                lo,
                hi,
                k_stall,
                s_tol,
                r,
            )
            if cost < best_cost[o]:
                best_cost[o], best_ok[o] = cost, conv
                best_x[o] = x
                best_rms[o] = _rms_full_weight(r, sw[o0:o1], o1 - o0)
    res = np.empty(pts.shape[0])
    shape = np.empty((n_obj, 6))
    for o in range(n_obj):
        o0, o1 = off[o], off[o + 1]
        xo = best_x[o]
        _residuals(xo, pts[o0:o1], sw[o0:o1], o1 - o0, False, res[o0:o1], W)
        a, b, th = math.exp(xo[3]), math.exp(xo[4]), xo[2]
        if b > a:
            a, b, th = b, a, th + 0.5 * np.pi
        shape[o, 0], shape[o, 1], shape[o, 2] = a, b, _eps_of(xo[5])
        shape[o, 3], shape[o, 4] = xo[0], xo[1]
        shape[o, 5] = (th + 0.5 * np.pi) % np.pi - 0.5 * np.pi
    return best_x, best_cost, best_ok, res, shape
