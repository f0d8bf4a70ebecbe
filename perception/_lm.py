"""Batched robust Levenberg-Marquardt: many small least-squares problems solved at once.

Every problem ``p`` has the same number of parameters (a row of ``x``) and a padded set of
residuals (padding has weight 0 and contributes nothing). Each iteration evaluates residuals
and Jacobian of all still-active problems in one vectorized call, forms the ``(P, n, n)``
normal equations, and solves them batched; a step is accepted per problem when it lowers that
problem's robust cost. The robust loss is handled by iteratively reweighted least squares: the
Gauss-Newton matrix is weighted by ``rho'(z)``, ``z = (r / f_scale)^2``, which gives the exact
gradient of ``0.5 f_scale^2 sum rho(z)`` (the ``rho''`` curvature term is dropped). Damping is
Marquardt's ``lambda diag(J^T W J)``, so the steps are invariant to parameter scaling.

One call replaces a Python-level ``scipy.optimize.least_squares`` run per problem, whose fixed
per-call and per-iteration overhead dominated for problems of a few hundred residuals. The
outline fit runs its compiled twin (:func:`perception._lm_jit.superellipse_lm`); this generic
NumPy version is the reference it is tested against.
"""

from __future__ import annotations

import numpy as np

__all__ = ["robust_rho", "robust_cost", "batched_lm", "LOSSES"]

LOSSES = ("linear", "huber", "soft_l1", "cauchy", "arctan")


def robust_rho(z, loss):
    """``rho(z)`` and ``rho'(z)`` of the ``scipy.optimize.least_squares`` losses.

    Parameters
    ----------
    z : ndarray
        Squared scaled residuals ``(r / f_scale)^2``.
    loss : str
        One of :data:`LOSSES`.

    Returns
    -------
    rho, drho : ndarray, same shape as ``z``
    """
    if loss == "linear":
        return z, np.ones_like(z)
    if loss == "soft_l1":
        t = np.sqrt(1.0 + z)
        return 2.0 * (t - 1.0), 1.0 / t
    if loss == "cauchy":
        return np.log1p(z), 1.0 / (1.0 + z)
    if loss == "huber":
        big = z > 1.0
        sz = np.sqrt(np.where(big, z, 1.0))
        return np.where(big, 2.0 * sz - 1.0, z), np.where(big, 1.0 / sz, 1.0)
    if loss == "arctan":
        return np.arctan(z), 1.0 / (1.0 + z * z)
    raise ValueError(f"unknown loss {loss!r}")


def robust_cost(r, f_scale, loss):
    """``0.5 f_scale^2 sum rho((r / f_scale)^2)`` over the last axis (scipy's ``cost``)."""
    rho, _ = robust_rho((r / f_scale) ** 2, loss)
    return 0.5 * f_scale**2 * rho.sum(axis=-1)


def batched_lm(
    fun,
    x0,
    data,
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
    """Minimize the robust cost of every problem independently.

    Parameters
    ----------
    fun : callable
        ``fun(x, *data) -> (r, J)``: ``x`` shape (P, n); ``r`` shape (P, m) weighted residuals;
        ``J`` shape (P, n, m) (parameters first). Called on subsets of the problems (rows of
        ``x`` and of every array in ``data`` taken together).
    x0 : ndarray, shape (P, n)
    data : tuple of ndarray
        Per-problem arrays, first axis P.
    loss, f_scale : str, float
        Robust loss (:data:`LOSSES`) and its inlier scale.
    max_iter : int
        Iterations (each one residual-and-Jacobian evaluation) per problem.
    ftol : float
        A problem has converged when an accepted step lowers its cost by less than
        ``ftol * cost``.
    xtol : float
        ... or when the step is below ``xtol * (xtol + |x|)`` (both Euclidean norms; the
        test of ``scipy.optimize.least_squares``).
    lam0 : float
        Initial damping.
    stall : tuple (int, float), optional
        ``(k, tol)``: a problem has also converged when its last ``k`` accepted steps
        together lowered its cost by less than ``tol * cost``. This stops problems that crawl
        along a nearly flat valley (the angle of a near-circle) in many small decrements,
        each above ``ftol``, which keep the slowest problem, and so every batched
        iteration, running.
    bounds : tuple of two ndarray, shape (n,), optional
        Box the iterates are clipped to (projected steps): a parameter whose effect
        saturates (a sigmoid's argument) would otherwise drift without bound in tiny
        cost decrements.

    Returns
    -------
    x : ndarray, shape (P, n)
    cost : ndarray, shape (P,)
        Robust cost at ``x`` (``inf`` for a problem whose start was not finite).
    converged : ndarray, shape (P,), bool
    n_iter : ndarray, shape (P,), int
    """
    x = np.array(x0, dtype=float, copy=True)
    n_prob, n_par = x.shape
    cost = np.full(n_prob, np.inf)
    converged = np.zeros(n_prob, bool)
    n_iter = np.zeros(n_prob, int)
    if n_prob == 0:
        return x, cost, converged, n_iter
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        half_f2 = 0.5 * f_scale**2
        r, J = fun(x, *data)
        # rho' of the accepted residuals is kept from their cost evaluation (the IRLS weights).
        rho, w = robust_rho((r / f_scale) ** 2, loss)
        cost = half_f2 * rho.sum(axis=-1)
        ok = np.isfinite(cost)
        cost[~ok] = np.inf
        active = np.flatnonzero(ok)
        r, J, w = r[active], J[active], w[active]
        lam = np.full(active.size, float(lam0))
        if stall is not None:
            k_stall, stall_tol = int(stall[0]), float(stall[1])
            # Cost before each of the last k accepted steps (a ring buffer per problem).
            hist = np.full((n_prob, k_stall), np.inf)
            n_acc = np.zeros(n_prob, int)
        eye = np.eye(n_par, dtype=bool)
        for _ in range(int(max_iter)):
            if active.size == 0:
                break
            Jw = J * w[:, None, :]
            A = np.matmul(Jw, J.transpose(0, 2, 1))
            g = np.matmul(Jw, r[:, :, None])[:, :, 0]
            # A non-finite Jacobian shows in the small normal equations: such a problem stops
            # where it is (its last finite iterate), not converged.
            bad = ~(np.all(np.isfinite(A), axis=(1, 2)) & np.all(np.isfinite(g), axis=1))
            if bad.any():
                keep = ~bad
                active, r, J, lam = active[keep], r[keep], J[keep], lam[keep]
                A, g, w = A[keep], g[keep], w[keep]
                if active.size == 0:
                    break
            d = np.diagonal(A, axis1=1, axis2=2)
            d = np.maximum(d, 1e-12 * np.maximum(d.max(axis=1, keepdims=True), 1e-300))
            if bounds is not None:
                # Active set: a parameter on its bound that the gradient pushes outwards is
                # held fixed (a clipped full step would also distort the other parameters).
                xa = x[active]
                held = ((xa <= bounds[0]) & (g > 0)) | ((xa >= bounds[1]) & (g < 0))
                if held.any():
                    g = np.where(held, 0.0, g)
                    A = np.where(held[:, :, None] | held[:, None, :], 0.0, A)
            # Diagonal damping keeps M positive definite.
            M = A + np.where(eye, (lam[:, None] * d)[:, :, None], 0.0)
            dx = -np.linalg.solve(M, g[:, :, None])[:, :, 0]
            x_try = x[active] + dx
            if bounds is not None:
                x_try = np.clip(x_try, bounds[0], bounds[1])
                dx = x_try - x[active]
            r_try, J_try = fun(x_try, *(a[active] for a in data))
            rho_try, w_try = robust_rho((r_try / f_scale) ** 2, loss)
            c_try = half_f2 * rho_try.sum(axis=-1)
            c_old = cost[active]
            good = np.isfinite(c_try) & (c_try < c_old)
            n_iter[active] += 1
            step = np.sqrt(np.einsum("pn,pn->p", dx, dx))
            x_norm = np.sqrt(np.einsum("pn,pn->p", x[active], x[active]))
            small = step <= xtol * (xtol + x_norm)
            done = (good & (c_old - c_try <= ftol * c_old)) | small
            idx_good = active[good]
            if stall is not None and idx_good.size:
                slot = n_acc[idx_good] % k_stall
                oldest = hist[idx_good, slot]
                hist[idx_good, slot] = c_old[good]
                n_acc[idx_good] += 1
                crawl = np.zeros(active.size, bool)
                crawl[good] = oldest - c_try[good] < stall_tol * c_try[good]
                done |= crawl
            x[idx_good] = x_try[good]
            cost[idx_good] = c_try[good]
            r[good], J[good], w[good] = r_try[good], J_try[good], w_try[good]
            lam = np.where(good, np.maximum(lam * 0.3, 1e-9), lam * 10.0)
            # A damping this large makes steps vanish: the problem is at a (local) minimum.
            done |= lam > 1e12
            converged[active[done]] = True
            keep = ~done
            active, r, J, w, lam = active[keep], r[keep], J[keep], w[keep], lam[keep]
    return x, cost, converged, n_iter
