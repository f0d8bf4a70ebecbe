"""Fit quality of one fitted footprint: trimmed residual RMS, outline coverage, and the IoU
with the observed top face (see :class:`perception.FitQuality`), and the boundary samples of
fitted superellipses.

The numbers of one fit come from one compiled call (Numba, cached next to this file):
:func:`quality_terms` fuses the trimmed RMS, the coverage of the boundary samples and the
footprint raster (most cells decided by row ranges, see :func:`_footprint_counts`), in place of
some twenty small NumPy operations per object; :func:`boundaries` samples all shapes in one
pass.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from perception._types import FitQuality

_COVERAGE_TOL_CELLS = 3.0
_COVERAGE_TOL_MIN = 0.003


def _boundary(sq, n):
    """``n`` points on (to micrometres) a superellipse, near-uniform in arc length, (n, 2).

    The signed-power parametrization is sampled densely (256 points) and the polyline is
    resampled at equal arc length: cheaper than :meth:`Superellipse.sample_boundary`'s 2048
    projected rays, and straight box sides, where the parametrization leaves gaps, are exact.
    """
    return _boundaries([sq], n)[0]


_W_DENSE = np.linspace(-np.pi, np.pi, 257)
_C_DENSE, _S_DENSE = np.cos(_W_DENSE), np.sin(_W_DENSE)
# sin(pi) = 1e-16 would become 1e-16^eps (0.16 for a box): exact zeros on the axes.
_C_DENSE[np.abs(_C_DENSE) < 1e-12] = 0.0
_S_DENSE[np.abs(_S_DENSE) < 1e-12] = 0.0


def _boundaries(sqs, n):
    """:func:`_boundary` of several superellipses, in one compiled pass over them.

    Returns
    -------
    list of ndarray, each shape (n, 2)
    """
    if not sqs:
        return []
    shape = np.array([(sq.a, sq.b, sq.eps, sq.theta, sq.center[0], sq.center[1]) for sq in sqs])
    return list(boundaries(shape, _C_DENSE, _S_DENSE, int(n)))


def _quality(fit, uv, reliable, top_mask, top_origin, hm, params, noise=0.0, bnd=None):
    """The :class:`FitQuality` of one fit, its numbers in one compiled call.

    Parameters
    ----------
    fit : SEResult
        ``residuals`` shape (n,).
    uv : ndarray, shape (n, 2)
        The outline points fitted.
    reliable : ndarray, shape (n,), bool
        The points not on an occlusion edge (the trimmed RMS and the coverage use these;
        all points when none is).
    top_mask : ndarray, shape (h, w), bool
        The observed top face on a crop of the height map whose first cell is
        ``top_origin`` (row, col).
    hm : HeightMap
    params : PerceptionParams
    noise : float
        Height noise of the shelf points (m).
    bnd : ndarray, shape (64, 2), optional
        The fit's boundary samples (:func:`_boundary`), when already known.
    """
    residuals = fit.residuals
    if not (len(residuals) == len(reliable) == len(uv) > 0):
        raise ValueError(
            f"residuals, reliable, uv: lengths {len(residuals)}, {len(reliable)}, {len(uv)}"
            " must be equal and > 0"
        )
    sq = fit.sq
    if bnd is None:
        bnd = _boundary(sq, 64)
    rms, coverage, iou, n_rel = quality_terms(
        np.ascontiguousarray(residuals, float),
        np.ascontiguousarray(reliable, bool),
        np.ascontiguousarray(uv, float),
        np.ascontiguousarray(bnd, float),
        np.array([sq.a, sq.b, sq.eps, sq.theta, sq.center[0], sq.center[1]]),
        max(_COVERAGE_TOL_MIN, _COVERAGE_TOL_CELLS * hm.resolution),
        np.ascontiguousarray(top_mask, bool),
        int(top_origin[0]),
        int(top_origin[1]),
        np.array([hm.u0, hm.v0, hm.resolution], float),
    )
    return _quality_result(fit, rms, coverage, iou, len(uv), n_rel, params, noise)


def _quality_result(fit, rms, coverage, iou, n_points, n_reliable, params, noise):
    reasons = [] if fit.success else ["not_converged"]
    # What the sensor noise alone explains is not a poor fit.
    if rms > max(params.rms_max, 2.0 * noise):
        reasons.append("rms")
    if coverage < params.coverage_min:
        reasons.append("coverage")
    if iou < params.mask_iou_min:
        reasons.append("shape_mismatch")
    return FitQuality(
        rms=rms,
        coverage=coverage,
        flagged=bool(reasons),
        reason=";".join(reasons),
        mask_iou=iou,
        n_points=int(n_points),
        n_reliable=int(n_reliable),
    )


# -- compiled kernels ------------------------------------------------------------------------
@numba.njit(cache=True)
def _block_sum(x, lo, n):
    """NumPy's pairwise-sum leaf (``n <= 128``): eight running sums, then the rest."""
    if n < 8:
        s = 0.0
        for i in range(lo, lo + n):
            s += x[i]
        return s
    r0, r1, r2, r3 = x[lo], x[lo + 1], x[lo + 2], x[lo + 3]
    r4, r5, r6, r7 = x[lo + 4], x[lo + 5], x[lo + 6], x[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += x[lo + i]
        r1 += x[lo + i + 1]
        r2 += x[lo + i + 2]
        r3 += x[lo + i + 3]
        r4 += x[lo + i + 4]
        r5 += x[lo + i + 5]
        r6 += x[lo + i + 6]
        r7 += x[lo + i + 7]
        i += 8
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        s += x[lo + i]
        i += 1
    return s


@numba.njit(cache=True)
def _pairwise_sum(x, lo, n):
    """``np.sum`` of the contiguous ``x[lo:lo + n]`` in NumPy's pairwise order (the same
    float), so that the means below equal ``np.mean``.

    NumPy halves a range of more than 128 (the first half a multiple of 8) and adds the two
    sums; the recursion runs here on an explicit stack (a cached recursive Numba function
    crashed on loading).
    """
    seg_lo = np.empty(64, np.int64)
    seg_n = np.empty(64, np.int64)
    state = np.zeros(64, np.int64)
    left = np.empty(64)
    seg_lo[0], seg_n[0], state[0] = lo, n, 0
    sp = 1
    result = 0.0
    while sp > 0:
        t = sp - 1
        if seg_n[t] <= 128 or state[t] == 2:
            if seg_n[t] <= 128:
                val = _block_sum(x, seg_lo[t], seg_n[t])
            else:
                val = left[t] + result
            sp -= 1
            if sp > 0 and state[sp - 1] == 1:
                left[sp - 1] = val
            else:
                result = val
            continue
        n2 = seg_n[t] // 2
        n2 -= n2 % 8
        if state[t] == 0:
            state[t] = 1
            seg_lo[sp], seg_n[sp], state[sp] = seg_lo[t], n2, 0
        else:
            state[t] = 2
            seg_lo[sp], seg_n[sp], state[sp] = seg_lo[t] + n2, seg_n[t] - n2, 0
        sp += 1
    return result


@numba.njit(cache=True)
def boundaries(shape, cos_w, sin_w, n):
    """``n`` near-equal-arc boundary points of each superellipse.

    Parameters
    ----------
    shape : ndarray, shape (n_obj, 6)
        ``(a, b, eps, theta, cx, cy)`` per shape.
    cos_w, sin_w : ndarray, shape (n_dense + 1,)
        Cosine and sine of the dense parameter samples (from -pi to pi), exact zeros on the
        axes.
    n : int

    Returns
    -------
    ndarray, shape (n_obj, n, 2)
    """
    n_obj = shape.shape[0]
    n_dense = cos_w.shape[0]
    out = np.empty((n_obj, n, 2))
    lu = np.empty(n_dense)
    lv = np.empty(n_dense)
    si = np.empty(n_dense)
    t = np.empty(n)
    # |c|^eps as exp(eps log|c|), the logarithms once (0 -> -inf -> 0): within 1e-16 of the
    # power (|eps log|c|| <= 8 on this grid); 9 shapes took 154 us with the powers, 105 us so.
    log_c = np.empty(n_dense)
    log_s = np.empty(n_dense)
    for k in range(n_dense):
        log_c[k] = np.log(abs(cos_w[k]))
        log_s[k] = np.log(abs(sin_w[k]))
    for o in range(n_obj):
        a, b, eps, th, cx, cy = shape[o]
        for k in range(n_dense):
            lu[k] = a * np.sign(cos_w[k]) * np.exp(eps * log_c[k])
            lv[k] = b * np.sign(sin_w[k]) * np.exp(eps * log_s[k])
        si[0] = 0.0
        for k in range(1, n_dense):
            si[k] = si[k - 1] + math.hypot(lu[k] - lu[k - 1], lv[k] - lv[k - 1])
        step = si[n_dense - 1] / n
        for j in range(n):
            t[j] = j * step
        x = np.interp(t, si, lu)
        y = np.interp(t, si, lv)
        c, s = np.cos(th), np.sin(th)
        for j in range(n):
            out[o, j, 0] = x[j] * c + y[j] * -s + cx
            out[o, j, 1] = x[j] * s + y[j] * c + cy
    return out


_MARGIN = 1e-9


@numba.njit(cache=True)
def _cell_range(alpha, beta, lim, inner):
    """Cells ``k`` (real bounds) of a row where ``|alpha + beta k| <= lim``: for ``inner``
    the integers surely within, else a superset (rounded outwards)."""
    if abs(beta) < 1e-300:
        if abs(alpha) <= lim:
            return -1e18, 1e18
        return 1e18, -1e18
    t1 = (-lim - alpha) / beta
    t2 = (lim - alpha) / beta
    lo, hi = min(t1, t2), max(t1, t2)
    if inner:
        return np.ceil(lo), np.floor(hi)
    return np.floor(lo), np.ceil(hi)


@numba.njit(cache=True)
def _footprint_counts(
    top_mask, r_lo, r_hi, c_lo, c_hi, orow, ocol, u0, v0, res, cx, cy, c, s, a, b, p
):
    """Cells of the crop box ``[r_lo, r_hi) x [c_lo, c_hi)`` inside a superellipse, and
    those of them in ``top_mask``, with most cells decided without the powers.

    The crop starts at cell ``(orow, ocol)`` of a height map whose first cell corner is at
    ``(u0, v0)``; ``(cx, cy, c, s)`` are the centre and the cosine and sine of the angle,
    ``p = 2 / eps``. A cell is inside when ``|u/a|^p + |v/b|^p <= 1`` at its centre.

    Along a row the local coordinates are linear in the column, ``lu = |alpha + beta k|``:
    the cells with both ``lu, lv <= 2^(-1/p) - 1e-9`` pass the test's first branch (inside)
    and those with ``lu`` or ``lv >= 1 + 1e-9`` its second (outside), so only the columns
    between these ranges (the band near the boundary) run the test; the margin is six
    orders above the rounding of either form (1e-15 for coordinates of a few units). In the
    band a second disk (radius ``2^(1/2 - 1/p)`` times the unit one, the bound of the ratio
    of the 2-norm and the p-norm) decides most cells the unit disk leaves open, again with
    the margin. The cells that still need the powers are collected and tested in one loop,
    a single-precision estimate first: its error is below 1e-5 (``x^p`` with ``x <= 1``:
    rounding ``x`` and ``p`` to single precision moves it by at most ``(p + 0.4) 6e-8``,
    ``log``/``exp``/``*`` in single precision by at most
    ``(x^p |p log x| + 1) 1.2e-7 <= 1.7e-7``, over two terms and ``p <= 40``), so outside
    ``1 +- 1e-4`` it answers as the double-precision test, which runs only inside (one
    cell in some thousand). On the 540 objects of 60 recorded frames: 82 us per object with
    a plain loop over the cells, 43 us with this one (same run).
    """
    sure_r = 2.0 ** (-1.0 / p)
    kappa = 2.0 ** (1.0 - 2.0 / p)
    kappa_out = kappa * (1.0 + _MARGIN) ** 2
    kappa_in = kappa * (1.0 - _MARGIN) ** 2
    n_in = 0
    inter = 0
    nc = c_hi - c_lo
    n_cells = (r_hi - r_lo) * nc
    BU = np.empty(n_cells)
    BV = np.empty(n_cells)
    BM = np.empty(n_cells, np.bool_)
    nb = 0
    u_first = u0 + (c_lo + ocol + 0.5) * res - cx
    beta_u, beta_v = c * res / a, -s * res / b
    for r in range(r_lo, r_hi):
        v = v0 + (r + orow + 0.5) * res - cy
        alpha_u = (c * u_first + s * v) / a
        alpha_v = (c * v - s * u_first) / b
        o_lo_u, o_hi_u = _cell_range(alpha_u, beta_u, 1.0 + _MARGIN, False)
        o_lo_v, o_hi_v = _cell_range(alpha_v, beta_v, 1.0 + _MARGIN, False)
        i_lo_u, i_hi_u = _cell_range(alpha_u, beta_u, sure_r - _MARGIN, True)
        i_lo_v, i_hi_v = _cell_range(alpha_v, beta_v, sure_r - _MARGIN, True)
        k_lo = int(max(max(o_lo_u, o_lo_v), 0.0))
        k_hi = int(min(min(o_hi_u, o_hi_v), nc - 1.0))
        if k_hi < k_lo:
            continue
        in_lo = int(min(max(max(i_lo_u, i_lo_v), k_lo), k_hi + 1.0))
        in_hi = int(max(min(min(i_hi_u, i_hi_v), k_hi), in_lo - 1.0))
        for k in range(in_lo, in_hi + 1):
            n_in += 1
            if top_mask[r, c_lo + k]:
                inter += 1
        # The band: the columns of the outer range on either side of the inner one.
        for seg in range(2):
            k0, k1 = (k_lo, in_lo) if seg == 0 else (in_hi + 1, k_hi + 1)
            for k in range(k0, k1):
                col = c_lo + k
                u = u0 + (col + ocol + 0.5) * res - cx
                lu = abs(c * u + s * v) / a
                lv = abs(c * v - s * u) / b
                big = max(lu, lv)
                if big <= sure_r or lu + lv <= 1.0:
                    inside = True
                elif big > 1.0:
                    inside = False
                else:
                    # The unit disk lies inside the p-ball for p >= 2 and holds it for
                    # p <= 2; the disk of radius^2 kappa = 2^(1 - 2/p) holds it (p >= 2) or
                    # lies inside it (p <= 2): 2^(1/p - 1/2) bounds the ratio of the two
                    # norms (with a margin for the rounding).
                    r2 = lu * lu + lv * lv
                    if p >= 2.0 and r2 <= 1.0:
                        inside = True
                    elif p <= 2.0 and r2 > 1.0:
                        inside = False
                    elif p >= 2.0 and r2 > kappa_out:
                        inside = False
                    elif p <= 2.0 and r2 < kappa_in:
                        inside = True
                    else:
                        BU[nb], BV[nb], BM[nb] = lu, lv, top_mask[r, col]
                        nb += 1
                        continue
                if inside:
                    n_in += 1
                    if top_mask[r, col]:
                        inter += 1
    p32 = np.float32(p)
    lo32, hi32 = np.float32(1.0 - 1e-4), np.float32(1.0 + 1e-4)
    for k in range(nb):
        est = np.exp(p32 * np.log(np.float32(BU[k]))) + np.exp(p32 * np.log(np.float32(BV[k])))
        if est < lo32:
            inside = True
        elif est > hi32:
            inside = False
        else:
            inside = BU[k] ** p + BV[k] ** p <= 1.0
        if inside:
            n_in += 1
            if BM[k]:
                inter += 1
    return n_in, inter


@numba.njit(cache=True)
def quality_terms(residuals, reliable, uv, bnd, shape, cov_tol, top_mask, orow, ocol, grid):
    """Trimmed RMS, coverage and footprint IoU of one fit (``_quality``'s numbers).

    Parameters
    ----------
    residuals : ndarray, shape (n,)
    reliable : ndarray, shape (n,), bool
    uv : ndarray, shape (n, 2)
    bnd : ndarray, shape (m, 2)
        Boundary samples of the fit.
    shape : ndarray, shape (6,)
        ``(a, b, eps, theta, cx, cy)`` of the fit.
    cov_tol : float
    top_mask : ndarray, shape (h, w), bool
        Observed top face on a height-map crop starting at cell ``(orow, ocol)``.
    grid : ndarray, shape (3,)
        ``(u0, v0, resolution)`` of the height map.

    Returns
    -------
    rms, coverage, iou : float
    n_reliable : int
    """
    n = residuals.shape[0]
    a, b, eps, th, cx, cy = shape[0], shape[1], shape[2], shape[3], shape[4], shape[5]
    n_rel = 0
    for i in range(n):
        if reliable[i]:
            n_rel += 1
    # Trimmed RMS: the best 95 % of the squared residuals (of the reliable points, or all).
    r2 = np.empty(n_rel if n_rel else n)
    k = 0
    for i in range(n):
        if reliable[i] or n_rel == 0:
            r2[k] = residuals[i] * residuals[i]
            k += 1
    r2.sort()
    k = max(1, int(np.ceil(0.95 * r2.size)))
    rms = np.sqrt(_pairwise_sum(r2, 0, k) / k)
    # Coverage: |b - q|^2 = |q|^2 - 2 b.q + |b|^2 relative to the centre.
    coverage = 0.0
    if n_rel:
        q0 = np.empty((n_rel, 2))
        qq = np.empty(n_rel)
        k = 0
        for i in range(n):
            if reliable[i]:
                q0[k, 0], q0[k, 1] = uv[i, 0] - cx, uv[i, 1] - cy
                qq[k] = q0[k, 0] * q0[k, 0] + q0[k, 1] * q0[k, 1]
                k += 1
        tol2 = cov_tol**2
        # The minimum over the outline points of each sample, the points outermost (the
        # samples' loop vectorizes); a NaN makes the minimum NaN, as np.min.
        m = bnd.shape[0]
        b0 = np.empty(m)
        b1 = np.empty(m)
        best = np.full(m, np.inf)
        nan = np.zeros(m, np.bool_)
        for j in range(m):
            b0[j], b1[j] = bnd[j, 0] - cx, bnd[j, 1] - cy
        for i in range(n_rel):
            qi, q0i, q1i = qq[i], q0[i, 0], q0[i, 1]
            for j in range(m):
                d = qi - 2.0 * (b0[j] * q0i + b1[j] * q1i)
                best[j] = min(best[j], d)
                nan[j] |= d != d
        hits = 0
        for j in range(m):
            if not nan[j] and best[j] + (b0[j] * b0[j] + b1[j] * b1[j]) <= tol2:
                hits += 1
        coverage = hits / bnd.shape[0]
    # Footprint IoU on the crop cells of the shape's rotated bounding box (``_iou_box``).
    c, s = np.cos(th), np.sin(th)
    u0, v0, res = grid[0], grid[1], grid[2]
    h, w = top_mask.shape
    half0 = abs(c) * a + abs(s) * b
    half1 = abs(s) * a + abs(c) * b
    c_lo = max(int(np.floor((cx - half0 - u0) / res - 0.5)) - ocol, 0)
    c_hi = min(int(np.ceil((cx + half0 - u0) / res - 0.5)) - ocol + 1, w)
    r_lo = max(int(np.floor((cy - half1 - v0) / res - 0.5)) - orow, 0)
    r_hi = min(int(np.ceil((cy + half1 - v0) / res - 0.5)) - orow + 1, h)
    iou = 0.0
    if c_hi > c_lo and r_hi > r_lo:
        n_top = 0
        for i in range(h):
            for j in range(w):
                if top_mask[i, j]:
                    n_top += 1
        n_in, inter = _footprint_counts(
            top_mask,
            r_lo,
            r_hi,
            c_lo,
            c_hi,
            orow,
            ocol,
            u0,
            v0,
            res,
            cx,
            cy,
            c,
            s,
            a,
            b,
            2.0 / eps,
        )
        union = n_in + n_top - inter
        iou = inter / union if union else 0.0
    return rms, coverage, iou, n_rel
