"""Compiled robust Levenberg-Marquardt for the superellipse outline fit (Numba).

The same iteration as :func:`perception._lm.batched_lm` on the residuals of
:func:`perception._fit._terms`, problem by problem in one compiled loop: IRLS weights from the
robust loss, Marquardt damping ``lambda diag(J^T W J)``, the bound active set with clipped
steps, and the ``ftol`` / ``xtol`` / stall tests. The NumPy version evaluates all problems
together but pays a fixed cost per array operation (about 60 per iteration) and iterates
until the slowest problem has converged; here each problem stops on its own and an
iteration costs a few microseconds. ``batched_lm`` stays the reference the tests compare with.

Numba compiles the kernel on first use and caches it next to this file, so only the first
process after a change pays the compilation (a few seconds).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["superellipse_lm", "LOSS_CODES"]

LOSS_CODES = {"linear": 0, "soft_l1": 1, "cauchy": 2, "huber": 3, "arctan": 4}
_TINY = 1e-300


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
def _se_terms(x, pts, sw, r, J, eps_lo, eps_hi):
    """Weighted residuals and Jacobian of one problem (``_terms``), into ``r``, ``J``."""
    c, s = np.cos(x[2]), np.sin(x[2])
    a, b = np.exp(x[3]), np.exp(x[4])
    zc = min(max(x[5], -60.0), 60.0)
    sig = 1.0 / (1.0 + np.exp(-zc))
    p = 2.0 / (eps_lo + (eps_hi - eps_lo) * sig)
    dz = (-0.5 * (eps_hi - eps_lo)) * p * p * sig * (1.0 - sig)
    for i in range(pts.shape[0]):
        dx = pts[i, 0] - x[0]
        dy = pts[i, 1] - x[1]
        u = (c * dx + s * dy) / a
        v = (c * dy - s * dx) / b
        au, av = abs(u), abs(v)
        big = au >= av
        m = max(au if big else av, _TINY)
        q = max((av if big else au) / m, _TINY)
        lq = np.log(q)
        tq = np.exp(p * lq)
        ssum = 1.0 + tq
        lss = np.log1p(tq)
        root = np.exp(lss / p)
        n = m * root
        k = root / ssum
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
def _cost_weights(r, w, loss, f_scale):
    """Robust cost ``0.5 f^2 sum rho`` and the IRLS weights ``rho'`` into ``w``."""
    total = 0.0
    inv = 1.0 / (f_scale * f_scale)
    for i in range(r.shape[0]):
        rho, d = _rho_drho(r[i] * r[i] * inv, loss)
        total += rho
        w[i] = d
    return 0.5 * f_scale * f_scale * total


@numba.njit(cache=True)
def _normal_equations(J, r, w, A, g):
    n_par, m = J.shape
    for j in range(n_par):
        g[j] = 0.0
        for k in range(n_par):
            A[j, k] = 0.0
    for i in range(m):
        wi = w[i]
        for j in range(n_par):
            jw = J[j, i] * wi
            g[j] += jw * r[i]
            for k in range(j + 1):
                A[j, k] += jw * J[k, i]
    for j in range(n_par):
        for k in range(j):
            A[k, j] = A[j, k]


@numba.njit(cache=True)
def _lm_kernel(x0, pts, sw, loss, f_scale, max_iter, ftol, xtol, lam0, lo, hi, k_stall, s_tol):
    n_prob, n_par = x0.shape
    m = pts.shape[1]
    eps_lo, eps_hi = 0.05, 1.95
    x_out = x0.copy()
    cost_out = np.full(n_prob, np.inf)
    conv = np.zeros(n_prob, np.bool_)
    n_iter = np.zeros(n_prob, np.int64)
    r = np.empty(m)
    J = np.empty((n_par, m))
    w = np.empty(m)
    r_t = np.empty(m)
    J_t = np.empty((n_par, m))
    w_t = np.empty(m)
    A = np.empty((n_par, n_par))
    g = np.empty(n_par)
    M = np.empty((n_par, n_par))
    x_try = np.empty(n_par)
    held = np.zeros(n_par, np.bool_)
    hist = np.empty(max(k_stall, 1))
    for p in range(n_prob):
        x = x_out[p]
        _se_terms(x, pts[p], sw[p], r, J, eps_lo, eps_hi)
        cost = _cost_weights(r, w, loss, f_scale)
        if not np.isfinite(cost):
            continue
        cost_out[p] = cost
        lam = lam0
        n_acc = 0
        for _ in range(max_iter):
            _normal_equations(J, r, w, A, g)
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
                if held[j]:
                    g[j] = 0.0
            dx = -np.linalg.solve(M, g)
            step2 = 0.0
            x2 = 0.0
            for j in range(n_par):
                x_try[j] = min(max(x[j] + dx[j], lo[j]), hi[j])
                dj = x_try[j] - x[j]
                step2 += dj * dj
                x2 += x[j] * x[j]
            _se_terms(x_try, pts[p], sw[p], r_t, J_t, eps_lo, eps_hi)
            c_try = _cost_weights(r_t, w_t, loss, f_scale)
            good = np.isfinite(c_try) and c_try < cost
            n_iter[p] += 1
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
                J, J_t = J_t, J
                w, w_t = w_t, w
                lam = max(lam * 0.3, 1e-9)
            else:
                lam = lam * 10.0
            if lam > 1e12:
                done = True
            if done:
                conv[p] = True
                break
        cost_out[p] = cost
    return x_out, cost_out, conv, n_iter


def superellipse_lm(
    x0,
    pts,
    sw,
    *,
    loss="soft_l1",
    f_scale=1.0,
    max_iter=50,
    ftol=1e-6,
    xtol=1e-6,
    lam0=1e-3,
    bounds=None,
    stall=None,
):
    """Robust LM of the superellipse outline fit, compiled; the arguments of ``batched_lm``.

    Parameters
    ----------
    x0 : ndarray, shape (P, 6)
    pts : ndarray, shape (P, m, 2)
    sw : ndarray, shape (P, m)
        Square-root weights (0 for padding).

    Returns
    -------
    x, cost, converged, n_iter
        As :func:`perception._lm.batched_lm`.
    """
    if loss not in LOSS_CODES:
        raise ValueError(f"unknown loss {loss!r}")
    n_par = 6
    lo = np.full(n_par, -np.inf) if bounds is None else np.asarray(bounds[0], float)
    hi = np.full(n_par, np.inf) if bounds is None else np.asarray(bounds[1], float)
    k_stall, s_tol = (0, 0.0) if stall is None else (int(stall[0]), float(stall[1]))
    return _lm_kernel(
        np.ascontiguousarray(x0, dtype=float),
        np.ascontiguousarray(pts, dtype=float),
        np.ascontiguousarray(sw, dtype=float),
        LOSS_CODES[loss],
        float(f_scale),
        int(max_iter),
        float(ftol),
        float(xtol),
        float(lam0),
        lo,
        hi,
        k_stall,
        s_tol,
    )
