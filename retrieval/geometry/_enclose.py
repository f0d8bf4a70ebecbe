"""Smallest enclosing superellipses of planar point sets (compiled, batched).

A superellipse contains a point set exactly when it contains the set's convex hull (it is
convex), and scaling its semi-axes by ``s`` about its centre scales its radial gauge ``N`` by
``1 / s`` (``N`` is homogeneous of degree one). So for any candidate centre, orientation,
aspect and exponent, ``s = max N(hull)`` is the smallest scale that puts every point inside
(``F <= 0``), and its area follows in closed form; the smallest-area candidate wins.

Candidates per point set: the hull's bounding rectangles at ``n_angles`` orientations, at the
orientation of its minimum-area bounding rectangle (which has a side along a hull edge:
rotating calipers) and at the given start angles, with their centres, aspect ratios around
the rectangle's, and exponents from :data:`EPS_GRID`; and every given start superellipse
(e.g. a least-squares fit of the outline), scaled as it is. The search runs in
:func:`retrieval.geometry._enclose_kernels.enclose_sets`, one compiled call for all sets of a batch.
Used for the obstacles perception hands the planner (:mod:`perception._obstacles`) and for
the bounding superellipse of mesh objects (:mod:`robots._mesh`).
"""

from __future__ import annotations

import numpy as np

from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse
from retrieval.geometry import _enclose_kernels as _k

__all__ = ["EPS_GRID", "enclose", "enclose_batch", "enclose_arrays", "hull_points"]

# Box-like to elliptic: rounder exponents than 1 (towards the diamond) never enclose a
# shelf object's hull with less area than a rounder candidate of the same box.
EPS_GRID = np.array([0.1, 0.4, 0.7, 1.0])
# Aspect ratio factors around each bounding rectangle's own aspect.
_RATIOS = np.array([1 / 1.15, 1.0, 1.15])
# The coarse family: for comparing candidates (e.g. splits), not for the final shapes.
_COARSE = (np.array([0.1, 0.7]), np.array([1.0]))
_NO_GROWTH = (np.zeros((1, 2)), np.zeros(1), np.zeros(1), np.zeros((1, 2)))


def hull_points(points):
    """Vertices of the convex hull of a point set, counter-clockwise.

    Parameters
    ----------
    points : array-like, shape (n, 2)

    Returns
    -------
    ndarray, shape (k, 2)
        Without repeated or collinear vertices (``k = 2`` for collinear points, 1 for
        coincident ones, 0 for none).
    """
    pts = np.asarray(points, float).reshape(-1, 2)
    if not np.all(np.isfinite(pts)):
        raise ValidationError("points", f"shape {pts.shape}", "expected finite coordinates")
    return _k.convex_hull(np.ascontiguousarray(pts))


def _check(points, i):
    pts = np.asarray(points, float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0 or not np.all(np.isfinite(pts)):
        raise ValidationError(f"point_sets[{i}]", f"shape {pts.shape}", "expected finite (n>=1, 2)")
    return pts


def _start_rows(starts, n_set):
    """Starts as rows ``(a, b, eps, cx, cy, theta)``, shape (M, 6), and offsets (n_set + 1,)."""
    if starts is None:
        return np.zeros((0, 6)), np.zeros(n_set + 1, np.int64)
    starts = [list(s or []) for s in starts]
    if len(starts) != n_set:
        raise ValidationError("starts", len(starts), f"expected {n_set} lists")
    rows, off = [], [0]
    for i, ss in enumerate(starts):
        for sq in ss:
            if not isinstance(sq, Superellipse):
                raise ValidationError(f"starts[{i}]", type(sq).__name__, "expected Superellipse")
            rows.append((sq.a, sq.b, sq.eps, sq.center[0], sq.center[1], sq.theta))
        off.append(len(rows))
    return np.array(rows, float).reshape(-1, 6), np.array(off, np.int64)


def enclose_arrays(P, off, st, st_off, n_angles=6, coarse=False, growth=None):
    """:func:`enclose_batch` on packed arrays, without building Superellipse objects.

    Parameters
    ----------
    P : ndarray, shape (N, 2)
        Finite points of all sets; set ``i`` is ``P[off[i]:off[i + 1]]`` (not empty).
    off : ndarray of int, shape (S + 1,)
    st : ndarray, shape (M, 6)
        Start superellipses ``(a, b, eps, cx, cy, theta)`` (valid shapes); set ``i`` has
        ``st[st_off[i]:st_off[i + 1]]``.
    st_off : ndarray of int, shape (S + 1,)
    n_angles : int
        Bounding-rectangle orientations tried in ``[0, pi/2)`` besides the starts' angles.
    coarse : bool
        Two exponents and the rectangles' own aspect only: 6x fewer candidates, for ranking
        alternatives (the result still contains its set, with some more area).
    growth : tuple, optional
        ``(dirs (S, 2), exts (S,), deltas (S,), poly (m, 2))``: each set's hull is extended by
        ``exts`` along the unit ``dirs`` on its far side and grown by ``deltas`` times the
        polygon ``poly`` (circumscribing the unit disk) before it is enclosed.

    Returns
    -------
    out : ndarray, shape (S, 7)
        ``(a, b, eps, cx, cy, theta, area)`` per set.
    perimeter : ndarray, shape (S,)
        Perimeter of each (grown) hull.
    """
    n_angles = int(n_angles)
    if n_angles < 1:
        raise ValidationError("n_angles", n_angles, "expected >= 1")
    eps_grid, ratios = _COARSE if coarse else (EPS_GRID, _RATIOS)
    base = np.linspace(0.0, 0.5 * np.pi, n_angles, endpoint=False)
    dirs, exts, deltas, poly = _NO_GROWTH if growth is None else growth
    return _k.enclose_sets(
        np.ascontiguousarray(P, float),
        np.asarray(off, np.int64),
        growth is not None,
        np.ascontiguousarray(dirs, float),
        np.ascontiguousarray(exts, float),
        np.ascontiguousarray(deltas, float),
        np.ascontiguousarray(poly, float),
        base,
        eps_grid,
        ratios,
        np.ascontiguousarray(st, float),
        np.asarray(st_off, np.int64),
    )


def as_superellipse(row):
    """The Superellipse of one result row ``(a, b, eps, cx, cy, theta, ...)``."""
    return Superellipse(
        float(row[0]), float(row[1]), float(row[2]), (float(row[3]), float(row[4])), float(row[5])
    )


def enclose_batch(point_sets, starts=None, n_angles=6, coarse=False):
    """The smallest candidate superellipse containing each point set (see the module text).

    Parameters
    ----------
    point_sets : list of array-like, each shape (n_i, 2)
        Any finite points (the search runs on their convex hull).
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
    st, st_off = _start_rows(starts, n_set)
    off = np.zeros(n_set + 1, np.int64)
    off[1:] = np.cumsum([len(p) for p in sets])
    out, _per = enclose_arrays(np.concatenate(sets), off, st, st_off, n_angles, coarse)
    return [as_superellipse(r) for r in out]


def enclose(points, starts=(), n_angles=6):
    """:func:`enclose_batch` of one point set, shape (n, 2); returns a Superellipse."""
    return enclose_batch([points], [list(starts)], n_angles)[0]
