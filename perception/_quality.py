"""Fit quality of one fitted footprint: trimmed residual RMS, outline coverage, and the IoU
with the observed top face (see :class:`perception.FitQuality`)."""

from __future__ import annotations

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
    from perception._fit_jit import boundaries

    shape = np.array([(sq.a, sq.b, sq.eps, sq.theta, sq.center[0], sq.center[1]) for sq in sqs])
    return list(boundaries(shape, _C_DENSE, _S_DENSE, int(n)))


def _boundaries_numpy(sqs, n):
    """:func:`_boundaries` in array operations (the compiled kernel's reference).

    Returns
    -------
    list of ndarray, each shape (n, 2)
    """
    if not sqs:
        return []
    a = np.array([[sq.a] for sq in sqs])
    b = np.array([[sq.b] for sq in sqs])
    eps = np.array([[sq.eps] for sq in sqs])
    c, s = _C_DENSE, _S_DENSE
    lu = a * np.sign(c) * np.abs(c) ** eps
    lv = b * np.sign(s) * np.abs(s) ** eps
    arc = np.cumsum(np.hypot(np.diff(lu, axis=1), np.diff(lv, axis=1)), axis=1)
    out = []
    for i, sq in enumerate(sqs):
        si = np.concatenate([[0.0], arc[i]])
        t = np.arange(n) * (si[-1] / n)
        loc = np.stack([np.interp(t, si, lu[i]), np.interp(t, si, lv[i])], -1)
        out.append(loc @ sq.rotation.T + sq.position)
    return out


def _region_iou(sq, top_mask, top_origin, hm):
    """IoU of the fitted footprint with the observed top face, on the height-map cells.

    Cells are inside when ``|u/a|^(2/eps) + |v/b|^(2/eps) <= 1`` (the gauge test without
    its root); only cells in the footprint's bounding box are tested.
    """
    # The raster of the quality kernel (most cells decided by row ranges), so the tests of
    # this function check it too.
    from perception._fit_jit import _footprint_counts

    box = _iou_box(sq, top_mask, top_origin, hm)
    if box is None:
        return 0.0
    r_lo, r_hi, c_lo, c_hi, n_top = box
    n_in, inter = _footprint_counts(
        np.ascontiguousarray(top_mask, bool),
        r_lo,
        r_hi,
        c_lo,
        c_hi,
        int(top_origin[0]),
        int(top_origin[1]),
        float(hm.u0),
        float(hm.v0),
        float(hm.resolution),
        float(sq.center[0]),
        float(sq.center[1]),
        float(np.cos(sq.theta)),
        float(np.sin(sq.theta)),
        float(sq.a),
        float(sq.b),
        2.0 / sq.eps,
    )
    union = n_in + n_top - inter
    return float(inter / union) if union else 0.0


def _iou_box(sq, top_mask, top_origin, hm):
    """The crop cells that may hold the footprint ``(r_lo, r_hi, c_lo, c_hi)`` and the
    top face's cell count; None when the box is empty."""
    h, w = top_mask.shape
    # The rotated local box [-a, a] x [-b, b] holds the shape (cheaper than ``sq.bounds()``).
    half = np.abs(sq.rotation) @ sq.axes
    lo, hi = sq.position - half, sq.position + half
    res = hm.resolution
    c_lo = max(int(np.floor((lo[0] - hm.u0) / res - 0.5)) - top_origin[1], 0)
    c_hi = min(int(np.ceil((hi[0] - hm.u0) / res - 0.5)) - top_origin[1] + 1, w)
    r_lo = max(int(np.floor((lo[1] - hm.v0) / res - 0.5)) - top_origin[0], 0)
    r_hi = min(int(np.ceil((hi[1] - hm.v0) / res - 0.5)) - top_origin[0] + 1, h)
    n_top = int(np.count_nonzero(top_mask))
    if c_hi <= c_lo or r_hi <= r_lo:
        return None
    return r_lo, r_hi, c_lo, c_hi, n_top


def _region_iou_numpy(sq, top_mask, top_origin, hm):
    """:func:`_region_iou` in array operations (the compiled kernel's reference)."""
    box = _iou_box(sq, top_mask, top_origin, hm)
    if box is None:
        return 0.0
    r_lo, r_hi, c_lo, c_hi, n_top = box
    res = hm.resolution
    u = hm.u0 + (np.arange(c_lo, c_hi) + top_origin[1] + 0.5) * res - sq.center[0]
    v = hm.v0 + (np.arange(r_lo, r_hi) + top_origin[0] + 0.5) * res - sq.center[1]
    c, s = np.cos(sq.theta), np.sin(sq.theta)
    lu = np.abs(c * u[None, :] + s * v[:, None]) / sq.a
    lv = np.abs(c * v[:, None] - s * u[None, :]) / sq.b
    p = 2.0 / sq.eps
    # For p >= 1 the unit p-ball holds the diamond |u| + |v| <= 1 and the square
    # max(|u|, |v|) <= 2^(-1/p); outside max <= 1 nothing is inside. Only the band between
    # needs the powers (a few percent of the box for a box-like shape).
    big = np.maximum(lu, lv)
    sure = (big <= 2.0 ** (-1.0 / p)) | (lu + lv <= 1.0)
    band = (big <= 1.0) & ~sure
    inside = sure
    inside[band] = lu[band] ** p + lv[band] ** p <= 1.0
    n_in = int(np.count_nonzero(inside))
    inter = int(np.count_nonzero(inside & top_mask[r_lo:r_hi, c_lo:c_hi]))
    union = n_in + n_top - inter
    return float(inter / union) if union else 0.0


def _quality(fit, uv, reliable, top_mask, top_origin, hm, params, noise=0.0, bnd=None):
    """The :class:`FitQuality` of one fit: its numbers in one compiled call
    (:func:`perception._fit_jit.quality_terms`; :func:`_quality_numpy` is the reference)."""
    residuals = fit.residuals
    if not (len(residuals) == len(reliable) == len(uv) > 0):
        return _quality_numpy(fit, uv, reliable, top_mask, top_origin, hm, params, noise, bnd)
    from perception._fit_jit import quality_terms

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


def _quality_numpy(fit, uv, reliable, top_mask, top_origin, hm, params, noise=0.0, bnd=None):
    """:func:`_quality` in array operations (the reference)."""
    r_use = fit.residuals[reliable] if reliable.any() else fit.residuals
    # Trimmed RMS: the worst 5 % (stray edge pixels) do not decide the flag.
    r2 = np.sort(r_use**2)
    rms = float(np.sqrt(np.mean(r2[: max(1, int(np.ceil(0.95 * r2.size)))])))
    # Coverage: fitted boundary samples near a reliable outline point.
    ref = uv[reliable]
    cov_tol = max(_COVERAGE_TOL_MIN, _COVERAGE_TOL_CELLS * hm.resolution)
    if ref.size:
        if bnd is None:
            bnd = _boundary(fit.sq, 64)
        # |b - q|^2 expanded around one small matrix product (7x faster than the broadcast
        # difference); taken relative to the shape's centre, the cancellation is ~1e-19 m^2.
        b0, q0 = bnd - fit.sq.position, ref - fit.sq.position
        d2 = np.einsum("ij,ij->i", q0, q0)[None, :] - 2.0 * (b0 @ q0.T)
        d2 = d2.min(axis=1) + np.einsum("ij,ij->i", b0, b0)
        coverage = float(np.mean(d2 <= cov_tol**2))
    else:
        coverage = 0.0
    iou = _region_iou(fit.sq, top_mask, top_origin, hm)
    return _quality_result(fit, rms, coverage, iou, len(uv), reliable.sum(), params, noise)
