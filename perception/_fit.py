"""The fit stage: robust superellipse fits to object outlines, batched over objects and starts.

The model is ``(cx, cy, theta, log a, log b, z)`` with ``eps = 0.05 + 1.9 sigmoid(z)``, so the
problem is unconstrained; the residual of an outline point is its first-order geometric
distance to the curve, ``(N - 1) / |grad N|``, where ``N`` is the radial gauge (``N = 1`` on the
curve, homogeneous of degree one). The Jacobian is the analytic Gauss-Newton one, ``h dN/dx``
(``h = 1 / |grad N|`` held fixed: the dropped term is proportional to ``N - 1``, zero on the
curve). The weighted residuals are minimized under a robust loss (``soft_l1`` by default) by a
Levenberg-Marquardt iteration over all objects and all their starts, compiled with the starts
and the start selection (:func:`perception._fit_kernels.fit_batch`).

Initialization is from the outline's second moments (PCA axes; extents from the projections)
and, as a second start when it disagrees, from ``cv2.minAreaRect``; ``eps`` starts from the
area ratio ``area / (4 a b) = Gamma(1 + eps/2)^2 / Gamma(1 + eps)`` inverted numerically.
Near-isotropic outlines also try the square-or-diamond reading (theta + pi/4, eps -> 2 - eps).
Starts run in two rounds: first the cheapest start of each object (both readings for
near-isotropic ones), then the other start only for objects whose first fit is poor; the
lowest cost wins. Symmetries are folded into a canonical form: ``a >= b`` (else swap and
rotate by pi/2) and ``theta`` modulo pi in ``[-pi/2, pi/2)``.

A fit that has not converged within the budget, or of a degenerate outline (fewer than
:data:`MIN_POINTS` finite points, or points on a line: such fits have no unique minimum), is
returned with ``success`` False; its quality is then flagged ``not_converged`` and the
obstacle stage does not use it (:mod:`perception._obstacles`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from perception import _fit_kernels as _k
from perception._types import canonical_params
from retrieval.geometry import Superellipse

__all__ = [
    "fit_superellipse",
    "fit_superellipses",
    "canonical_params",
    "eps_from_area_ratio",
    "SEResult",
    "MIN_POINTS",
]

EPS_LO, EPS_HI = 0.05, 1.95
MIN_POINTS = 8

_EPS_GRID = np.linspace(0.0, 2.0, 401)
# Gamma(1 + eps/2)^2 / Gamma(1 + eps), decreasing 1 -> 0.5 (math.gamma: scipy.special's import
# alone cost 0.18 s of the first frame).
_NEG_RATIO_GRID = -np.array([math.gamma(1 + e / 2) ** 2 / math.gamma(1 + e) for e in _EPS_GRID])
# |z| <= 12 keeps eps within 1e-5 of its bounds: beyond, the sigmoid is flat and the
# iteration would only crawl.
# Converged also when 4 accepted steps together gain less than 0.1 % of the cost: on recorded
# frames such crawls (near-circles turning in angle) were the last 10-40 of up to 50
# iterations, for a shape change of a few hundredths of a millimetre.
_STALL = (4, 1e-3)
_BOUNDS = (np.array([-np.inf] * 5 + [-12.0]), np.array([np.inf] * 5 + [12.0]))
# Start angles closer than this are one start.
_DIFF_TOL = math.radians(3.0)
# An outline whose minAreaRect is thinner than this times its length lies on a line.
_MIN_ASPECT = 1e-4
_TOL = 1e-5  # ftol and xtol of the iteration
_LAMBDA0 = 1e-3  # initial Marquardt damping


def eps_from_area_ratio(ratio):
    """Invert ``area / (4ab)`` of a superellipse to its exponent (clipped to the fit bounds)."""
    e = float(np.interp(-float(ratio), _NEG_RATIO_GRID, _EPS_GRID))
    return min(max(e, EPS_LO + 0.02), EPS_HI - 0.02)


class SEResult:
    """Raw fit output: the shape, residuals at the solution, success flag, robust cost."""

    __slots__ = ("sq", "residuals", "success", "cost")

    def __init__(self, sq, residuals, success, cost):
        self.sq, self.residuals, self.success, self.cost = sq, residuals, success, cost


def fit_superellipse(
    points, weights=None, *, loss="soft_l1", f_scale=0.0015, max_nfev=50, accept_rms=0.0012
):
    """Fit a superellipse to outline points (:func:`fit_superellipses` of one outline).

    Parameters
    ----------
    points : array-like, shape (n, 2)
        Outline points (at least :data:`MIN_POINTS` finite ones for a successful fit).
    weights : array-like, shape (n,), optional
        Per-point confidence in [0, 1].
    loss : str
        Robust loss: ``"linear"``, ``"soft_l1"``, ``"cauchy"``, ``"huber"`` or ``"arctan"``
        (those of ``scipy.optimize.least_squares``).
    f_scale : float
        Inlier scale of the loss (m).
    max_nfev : int
        Iteration budget per start.
    accept_rms : float
        The second start is skipped once a fit has this RMS (m) on the full-weight points
        (near-isotropic outlines always try both the square and the diamond reading).

    Returns
    -------
    SEResult
        ``sq`` canonical, ``residuals`` unweighted geometric distances of the finite points,
        shape (n_finite,).
    """
    return fit_superellipses(
        [points],
        None if weights is None else [weights],
        loss=loss,
        f_scale=f_scale,
        max_nfev=max_nfev,
        accept_rms=accept_rms,
    )[0]


def _degenerate(pts):
    """The result for an outline without a unique fit: its centroid, half extents, failed."""
    if len(pts) == 0:
        sq = Superellipse(1e-4, 1e-4, 1.0, (0.0, 0.0), 0.0)
        return SEResult(sq, np.zeros(0), False, float("inf"))
    half = np.maximum(0.5 * (pts.max(axis=0) - pts.min(axis=0)), 1e-4)
    a, b, th = canonical_params(float(half[0]), float(half[1]), 0.0)
    c = 0.5 * (pts.max(axis=0) + pts.min(axis=0))
    sq = Superellipse(a, b, 1.0, (float(c[0]), float(c[1])), th)
    return SEResult(sq, np.full(len(pts), np.inf), False, float("inf"))


def fit_superellipses(
    point_sets, weight_sets=None, *, loss="soft_l1", f_scale=0.0015, max_nfev=50, accept_rms=0.0012
):
    """Fit a superellipse to each outline, all objects and starts in one compiled call.

    Solving the problems in one call replaces a ``scipy.optimize.least_squares`` call per
    object and start, whose fixed per-call overhead dominated: on 40 recorded frames of 9
    objects the fit took 41 ms of CPU per frame with ``least_squares``, 12 ms batched in NumPy,
    4.4 ms compiled (with the quality of its fits).

    Parameters
    ----------
    point_sets : list of array-like, each shape (n_i, 2)
    weight_sets : list of array-like, each shape (n_i,), optional
    loss, f_scale, max_nfev, accept_rms
        See :func:`fit_superellipse`.

    Returns
    -------
    list of SEResult

    Raises
    ------
    ValueError
        Unknown loss, or weights that do not match the points.
    """
    n_obj = len(point_sets)
    if weight_sets is not None and len(weight_sets) != n_obj:
        raise ValueError(
            f"weight_sets: {len(weight_sets)} sets for {n_obj} point sets, expected equal"
        )
    if loss not in _k.LOSS_CODES:
        raise ValueError(f"loss: unknown {loss!r}, expected one of {sorted(_k.LOSS_CODES)}")
    if n_obj == 0:
        return []
    raw = [np.asarray(p, dtype=float).reshape(-1, 2) for p in point_sets]
    wts = [
        np.ones(len(p))
        if weight_sets is None or weight_sets[i] is None
        else np.asarray(weight_sets[i], dtype=float).ravel()
        for i, p in enumerate(raw)
    ]
    for i, (p, w) in enumerate(zip(raw, wts, strict=True)):
        if len(w) != len(p):
            raise ValueError(f"weight_sets[{i}]: {len(w)} weights for {len(p)} points")
    raw_off = np.zeros(n_obj + 1, np.int64)
    np.cumsum([len(p) for p in raw], out=raw_off[1:])
    pts, sw, off = _k.clean_points(np.concatenate(raw), np.concatenate(wts), raw_off)
    bounds = off.tolist()
    good = []
    th_rect, area = [], []
    p32 = pts.astype(np.float32)
    for i in range(n_obj):
        if bounds[i + 1] - bounds[i] < MIN_POINTS:
            continue
        # minAreaRect takes the hull of its points first; given the hull, it skips that work.
        hull = cv2.convexHull(p32[bounds[i] : bounds[i + 1]])
        (_, _), (w, h), angle = cv2.minAreaRect(hull)
        if not min(w, h) > _MIN_ASPECT * max(w, h):
            continue
        good.append(i)
        th_rect.append(math.radians(angle))
        area.append(abs(cv2.contourArea(hull)))
    out = [_degenerate(pts[bounds[i] : bounds[i + 1]]) for i in range(n_obj)]
    if not good:
        return out
    sel = np.concatenate([np.arange(bounds[i], bounds[i + 1]) for i in good])
    g_off = np.zeros(len(good) + 1, np.int64)
    np.cumsum([bounds[i + 1] - bounds[i] for i in good], out=g_off[1:])
    k_stall, s_tol = _STALL
    _x, best_cost, best_ok, res, shape = _k.fit_batch(
        np.ascontiguousarray(pts[sel]),
        np.ascontiguousarray(sw[sel]),
        g_off,
        np.array(th_rect),
        np.array(area),
        _EPS_GRID,
        _NEG_RATIO_GRID,
        _DIFF_TOL,
        _k.LOSS_CODES[loss],
        float(f_scale),
        int(max_nfev),
        _TOL,
        _TOL,
        _LAMBDA0,
        _BOUNDS[0],
        _BOUNDS[1],
        k_stall,
        s_tol,
        float(accept_rms),
    )
    g_bounds = g_off.tolist()
    for j, (i, (a, b, eps, cx, cy, th)) in enumerate(zip(good, shape.tolist(), strict=True)):
        sq = Superellipse(a, b, eps, (cx, cy), th)
        ok = bool(best_ok[j]) and math.isfinite(best_cost[j])
        out[i] = SEResult(sq, res[g_bounds[j] : g_bounds[j + 1]], ok, float(best_cost[j]))
    return out
