"""Smallest enclosing superellipses of planar point sets (NumPy only, batched).

A superellipse contains a point set exactly when it contains the set's convex hull (it is
convex), and scaling its semi-axes by ``s`` about its centre scales its radial gauge ``N`` by
``1 / s`` (``N`` is homogeneous of degree one). So for any candidate centre, orientation,
aspect and exponent, ``s = max N(hull)`` is the smallest scale that puts every point inside
(``F <= 0``), and its area follows in closed form; the smallest-area candidate wins.

Candidates per point set: the hull's bounding rectangles at ``n_angles`` orientations, at the
orientation of its minimum-area bounding rectangle (which has a side along a hull edge:
rotating calipers) and at the given start angles, with their centres, aspect ratios around
the rectangle's, and exponents from :data:`EPS_GRID`; and every given start superellipse
(e.g. a least-squares fit of the outline), scaled as it is. All candidates of all point sets
are scored in one array expression. Used for the obstacles perception hands the planner
(:mod:`perception._obstacles`) and for the bounding superellipse of mesh objects
(:mod:`robots._mesh`).
"""

from __future__ import annotations

import numpy as np
from scipy.special import gamma

from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse, gauge_local

__all__ = ["EPS_GRID", "enclose", "enclose_batch", "superellipse_area", "hull_points"]

# Box-like to elliptic: rounder exponents than 1 (towards the diamond) never enclose a
# shelf object's hull with less area than a rounder candidate of the same box.
EPS_GRID = np.array([0.1, 0.4, 0.7, 1.0])
# Aspect ratio factors around each bounding rectangle's own aspect.
_RATIOS = np.array([1 / 1.15, 1.0, 1.15])
# Ratio of the superellipse area to 4ab, on the exponent grid (closed form).
_MIN_AXIS = 1e-4


def superellipse_area(a, b, eps):
    """Area ``4 a b Gamma(1 + eps/2)^2 / Gamma(1 + eps)``, element-wise (any shapes)."""
    eps = np.asarray(eps, float)
    return 4.0 * np.asarray(a) * np.asarray(b) * gamma(1 + eps / 2) ** 2 / gamma(1 + eps)


def hull_points(points):
    """Vertices of the convex hull of a point set, shape (k, 2) (all points if degenerate).

    Parameters
    ----------
    points : array-like, shape (n, 2)
    """
    from scipy.spatial import ConvexHull, QhullError

    pts = np.asarray(points, float).reshape(-1, 2)
    if len(pts) < 3:
        return pts
    try:
        return pts[ConvexHull(pts).vertices]
    except QhullError:  # collinear or repeated points: the set is its own hull
        return pts


def _check(points, i):
    pts = np.asarray(points, float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0 or not np.all(np.isfinite(pts)):
        raise ValidationError(f"point_sets[{i}]", f"shape {pts.shape}", "expected finite (n>=1, 2)")
    return pts


def _rect_angles(sets):
    """Angle in ``[0, pi/2)`` of each set's minimum-area bounding rectangle, shape (S,)
    (rotating calipers on the hull, ``cv2.minAreaRect``)."""
    import cv2

    out = np.empty(len(sets))
    for i, p in enumerate(sets):
        if len(p) < 3:
            out[i] = 0.0
            continue
        _c, _wh, ang = cv2.minAreaRect(np.ascontiguousarray(p, np.float32))
        out[i] = np.mod(np.radians(ang), 0.5 * np.pi)
    return out


# The coarse family: for comparing candidates (e.g. splits), not for the final shapes.
_COARSE = (np.array([0.1, 0.7]), np.array([1.0]))


def enclose_batch(point_sets, starts=None, n_angles=6, coarse=False):
    """The smallest candidate superellipse containing each point set (see the module text).

    Parameters
    ----------
    point_sets : list of array-like, each shape (n_i, 2)
        Convex hull vertices in order (any points are contained, but the minimum-area
        rectangle is searched over consecutive pairs: pass a hull, see :func:`hull_points`).
    starts : list of (list of Superellipse), optional
        Per set, superellipses to try as they are (scaled to contain the set).
    n_angles : int
        Bounding-rectangle orientations tried in ``[0, pi/2)`` besides the starts' angles.
    coarse : bool
        Two exponents and the rectangles' own aspect only: 6x fewer candidates, for ranking
        alternatives (the result still contains its set, with some more area).

    Returns
    -------
    list of Superellipse
        Every point of set ``i`` has gauge <= 1 (to round-off: the axes carry a relative
        ``1e-9`` of slack) in result ``i``.
    """
    n_set = len(point_sets)
    if n_set == 0:
        return []
    sets = [_check(p, i) for i, p in enumerate(point_sets)]
    starts = [[] for _ in sets] if starts is None else [list(s or []) for s in starts]
    if len(starts) != n_set:
        raise ValidationError("starts", len(starts), f"expected {n_set} lists")
    width = max(len(p) for p in sets)
    # Padding repeats each set's first point: it changes no maximum.
    P = np.stack([np.concatenate([p, np.repeat(p[:1], width - len(p), 0)]) for p in sets])
    base = np.linspace(0.0, 0.5 * np.pi, int(n_angles), endpoint=False)
    n_st = max(len(s) for s in starts)
    # Angles per set: the grid, the minimum-area rectangle's and the starts' (padded with the
    # rectangle's).
    nb = len(base)
    ang = np.zeros((n_set, nb + 1 + n_st))
    ang[:, :nb] = base
    ang[:, nb] = _rect_angles(sets)
    for i, s in enumerate(starts):
        ang[i, nb + 1 :] = [sq.theta for sq in s] + [ang[i, nb]] * (n_st - len(s))
    c, s_ = np.cos(ang), np.sin(ang)
    # Coordinates along each angle's axes: (set, angle, point).
    pu = c[..., None] * P[:, None, :, 0] + s_[..., None] * P[:, None, :, 1]
    pv = -s_[..., None] * P[:, None, :, 0] + c[..., None] * P[:, None, :, 1]
    lo_u, hi_u = pu.min(-1), pu.max(-1)
    lo_v, hi_v = pv.min(-1), pv.max(-1)
    half_u = np.maximum(0.5 * (hi_u - lo_u), _MIN_AXIS)
    half_v = np.maximum(0.5 * (hi_v - lo_v), _MIN_AXIS)
    du = pu - 0.5 * (lo_u + hi_u)[..., None]
    dv = pv - 0.5 * (lo_v + hi_v)[..., None]
    # Candidates (set, angle, ratio, eps, point) in normalized local coordinates.
    eps_grid, ratios = _COARSE if coarse else (EPS_GRID, _RATIOS)
    r = np.sqrt(ratios)
    au = half_u[..., None] / r  # (set, angle, ratio)
    bv = half_v[..., None] * r
    tu = du[:, :, None, None, :] / au[..., None, None]  # (set, angle, ratio, 1, point)
    tv = dv[:, :, None, None, :] / bv[..., None, None]
    e = eps_grid[:, None, None]  # (eps, 1, 1): gauge_local reads eps[..., 0]
    scale = gauge_local(np.stack(np.broadcast_arrays(tu, tv), -1), e).max(-1)
    area = superellipse_area(scale * au[..., None], scale * bv[..., None], eps_grid)
    flat = area.reshape(n_set, -1)
    k = np.argmin(flat, axis=1)
    out = []
    for i in range(n_set):
        ia, ir, ie = np.unravel_index(k[i], area.shape[1:])
        sc = scale[i, ia, ir, ie] * (1 + 1e-9)
        th = ang[i, ia]
        cu = 0.5 * (lo_u[i, ia] + hi_u[i, ia])
        cv = 0.5 * (lo_v[i, ia] + hi_v[i, ia])
        centre = (cu * c[i, ia] - cv * s_[i, ia], cu * s_[i, ia] + cv * c[i, ia])
        best = Superellipse(
            float(sc * au[i, ia, ir]), float(sc * bv[i, ia, ir]), float(eps_grid[ie]), centre, th
        )
        best_area = flat[i, k[i]]
        # The starts as they are, scaled to contain the set.
        for sq in starts[i]:
            g = float(np.max(sq.gauge(sets[i]))) * (1 + 1e-9)
            a_st = superellipse_area(sq.a * g, sq.b * g, sq.eps)
            if a_st < best_area:
                best = Superellipse(sq.a * g, sq.b * g, sq.eps, sq.center, sq.theta)
                best_area = a_st
        out.append(best)
    return out


def enclose(points, starts=(), n_angles=6):
    """:func:`enclose_batch` of one point set, shape (n, 2); returns a Superellipse."""
    return enclose_batch([points], [list(starts)], n_angles)[0]
