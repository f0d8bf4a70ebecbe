"""Containment measure: how far a true footprint sticks out of the obstacles handed to the planner.

Imports nothing from the project (NumPy and OpenCV only): ``benchmarks/bench_real_objects.py``
loads this file by path to measure any perception version (a baseline's included) with the
same code.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["stick_out"]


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
