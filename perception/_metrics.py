"""Accuracy measures of fitted footprints against ground truth (benchmark, CLI, tests)."""

from __future__ import annotations

import numpy as np

__all__ = ["footprint_iou", "match_objects", "object_errors", "angle_error", "stick_out"]


def footprint_iou(sq_a, sq_b, resolution=0.0005):
    """IoU of two superellipses, rasterized on a grid over their joint bounds.

    Parameters
    ----------
    sq_a, sq_b : Superellipse
    resolution : float
        Grid step (m); the error of the estimate is about ``perimeter * resolution / area``
        per shape, well below 1 % for centimetre objects at the default 0.5 mm.

    Returns
    -------
    float
    """
    la, ha = sq_a.bounds()
    lb, hb = sq_b.bounds()
    lo, hi = np.minimum(la, lb), np.maximum(ha, hb)
    xs = np.arange(lo[0], hi[0] + resolution, resolution)
    ys = np.arange(lo[1], hi[1] + resolution, resolution)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    ia = sq_a.gauge(pts) <= 1.0
    ib = sq_b.gauge(pts) <= 1.0
    union = np.count_nonzero(ia | ib)
    return float(np.count_nonzero(ia & ib) / union) if union else 0.0


def angle_error(theta_a, theta_b):
    """Absolute angle difference modulo pi (a superellipse is symmetric under a half turn)."""
    d = (float(theta_a) - float(theta_b) + 0.5 * np.pi) % np.pi - 0.5 * np.pi
    return abs(d)


def _canonical(sq):
    from perception._fit import canonical_params

    return canonical_params(sq.a, sq.b, sq.theta)


def object_errors(truth, fitted):
    """Errors of one fitted footprint against its ground truth.

    Parameters
    ----------
    truth, fitted : Superellipse

    Returns
    -------
    dict
        ``center`` (m), ``angle`` (rad, modulo pi, after both are put in canonical form
        ``a >= b``), ``axis_a``, ``axis_b``, ``axis`` (max of the two, m), ``eps``, ``iou``,
        ``aspect`` (of the truth, ``a / b``).
    """
    at, bt, tht = _canonical(truth)
    af, bf, thf = _canonical(fitted)
    return {
        "center": float(np.linalg.norm(np.subtract(truth.center, fitted.center))),
        "angle": angle_error(tht, thf),
        "axis_a": abs(at - af),
        "axis_b": abs(bt - bf),
        "axis": max(abs(at - af), abs(bt - bf)),
        "eps": abs(truth.eps - fitted.eps),
        "iou": footprint_iou(truth, fitted),
        "aspect": at / bt,
    }


def match_objects(truths, fitted, gate=0.02):
    """One-to-one matching of fitted footprints to ground truth by centre distance.

    A pair is admissible if the fitted centre lies inside the true footprint or within
    ``gate`` of the true centre; the assignment minimizing the total distance is taken
    (Hungarian algorithm).

    Parameters
    ----------
    truths, fitted : sequence of Superellipse
    gate : float

    Returns
    -------
    list of (int, int)
        ``(truth_index, fitted_index)`` pairs.
    """
    from scipy.optimize import linear_sum_assignment

    if not truths or not fitted:
        return []
    ct = np.array([t.center for t in truths])
    cf = np.array([f.center for f in fitted])
    d = np.linalg.norm(ct[:, None, :] - cf[None, :, :], axis=-1)
    ok = d <= gate
    for i, t in enumerate(truths):
        ok[i] |= t.contains(cf)
    cost = np.where(ok, d, 1e6)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if ok[r, c]]


def _raster_inside(sq, X, Y):
    """Boolean raster of a superellipse (gauge <= 1) at the grid points ``X, Y``."""
    c, s = np.cos(sq.theta), np.sin(sq.theta)
    dx, dy = X - sq.center[0], Y - sq.center[1]
    u = np.abs(c * dx + s * dy) / sq.a
    v = np.abs(c * dy - s * dx) / sq.b
    m = np.maximum(u, v)
    q = np.minimum(u, v) / np.where(m > 0, m, 1.0)
    return m * (1.0 + q ** (2.0 / sq.eps)) ** (sq.eps / 2.0) <= 1.0


def stick_out(polygons, obstacles, resolution=0.00025, margin=0.03):
    """How far a true footprint sticks out of the union of obstacles (m).

    Parameters
    ----------
    polygons : list of ndarray, each shape (k_i, 2)
        Convex polygons whose union is the true footprint (world ``xy``).
    obstacles : sequence of Superellipse
        Everything handed to the planner.
    resolution : float
        Raster step (m); the result is exact to about one step.
    margin : float
        Raster margin around the footprint (m): a footprint farther than this from every
        obstacle reports the distance to the margin's edge at least (nothing near it).

    Returns
    -------
    excess : float
        Largest distance from a footprint point to the union (0: contained).
    covered : ndarray, shape (ny, nx), bool
        The union's raster on the footprint's grid (for area measures); with ``truth``, the
        footprint's raster, and ``grid`` ``(X, Y)``, as the third and fourth values.
    """
    import cv2

    allp = np.concatenate([np.asarray(p, float) for p in polygons])
    lo, hi = allp.min(0) - margin, allp.max(0) + margin
    nx, ny = (np.ceil((hi - lo) / resolution).astype(int) + 1).tolist()
    X, Y = np.meshgrid(lo[0] + resolution * np.arange(nx), lo[1] + resolution * np.arange(ny))
    truth = np.zeros((ny, nx), np.uint8)
    for p in polygons:
        pix = np.round((np.asarray(p, float) - lo) / resolution * 16).astype(np.int32)
        cv2.fillConvexPoly(truth, pix, 1, lineType=cv2.LINE_8, shift=4)
    truth = truth.astype(bool)
    union = np.zeros((ny, nx), bool)
    for s in obstacles:
        r = max(s.a, s.b)
        if np.all(np.asarray(s.center) - r <= hi) and np.all(np.asarray(s.center) + r >= lo):
            union |= _raster_inside(s, X, Y)
    if not truth.any():
        return 0.0, union, truth, (X, Y)
    if not union.any():
        return float(np.hypot(*(hi - lo)) / 2), union, truth, (X, Y)
    dist = cv2.distanceTransform((~union).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return float(dist[truth].max()) * resolution, union, truth, (X, Y)
