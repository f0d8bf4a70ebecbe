"""Accuracy measures of fitted footprints against ground truth (benchmark, CLI, tests)."""

from __future__ import annotations

import numpy as np

from perception._types import canonical_params

__all__ = ["footprint_iou", "match_objects", "object_errors", "angle_error"]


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
    # Here, not at the top: the package root imports this module and stays light (0.37 s).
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
