"""Compiled per-point loops of the height-map stage (Numba): the grid cells, maxima and counts of
the object points, the median point spacing on the top faces, and the points' segments.

Each repeats the array version it replaces (:func:`perception._heightmap._build_heightmap_numpy`
and the array expressions kept in the tests) in one pass over the points: ``np.maximum.at``,
``np.bincount``, the cell arithmetic and their temporaries cost 1.4 ms per frame of 24k object
points, the spacing 0.9 ms. Compiled on first use and cached next to this file.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["cell_maxima", "median_spacing", "cell_labels"]


@numba.njit(cache=True)
def cell_maxima(uv, heights, u0, v0, resolution, width, height):
    """Highest point and point count per cell of a ``height x width`` grid at ``(u0, v0)``.

    Parameters
    ----------
    uv : ndarray, shape (n, 2)
        Plane coordinates.
    heights : ndarray, shape (n,)
        Finite heights.
    u0, v0, resolution : float
        Grid origin (lower corner of cell (0, 0)) and cell size.
    width, height : int
        Columns and rows.

    Returns
    -------
    hmax : ndarray, shape (height, width), float32
        NaN in empty cells.
    count : ndarray, shape (height, width), int32
    cell : ndarray, shape (n,), int64
        Flat cell of each point (``row * width + col``), -1 off the grid.
    """
    n = uv.shape[0]
    top = np.full(width * height, -np.inf)
    count = np.zeros(width * height, np.int32)
    cell = np.empty(n, np.int64)
    for i in range(n):
        c = np.int64(np.floor((uv[i, 0] - u0) / resolution))
        r = np.int64(np.floor((uv[i, 1] - v0) / resolution))
        if c < 0 or c >= width or r < 0 or r >= height:
            cell[i] = -1
            continue
        f = r * width + c
        cell[i] = f
        count[f] += 1
        if heights[i] > top[f]:
            top[f] = heights[i]
    hmax = np.empty(width * height, np.float32)
    for f in range(width * height):
        hmax[f] = np.float32(top[f]) if count[f] else np.float32(np.nan)
    return hmax.reshape(height, width), count.reshape(height, width), cell


@numba.njit(cache=True)
def median_spacing(points, origin, normal, focal):
    """Median of ``range / (focal * max(|cos incidence|, 0.2))`` over the points.

    Parameters
    ----------
    points : ndarray, shape (n, 3)
    origin, normal : ndarray, shape (3,)
        Camera centre and plane normal.
    focal : float
        Focal length (pixels).
    """
    n = points.shape[0]
    vals = np.empty(n)
    for i in range(n):
        x = points[i, 0] - origin[0]
        y = points[i, 1] - origin[1]
        z = points[i, 2] - origin[2]
        rng = np.sqrt(x * x + y * y + z * z)
        cos_inc = abs(x * normal[0] + y * normal[1] + z * normal[2]) / max(rng, 1e-12)
        vals[i] = rng / (focal * max(cos_inc, 0.2))
    return np.median(vals)


@numba.njit(cache=True)
def cell_labels(labels, grown, cell):
    """Segment of each point from its cell: ``labels`` where positive, else the grown map.

    As ``np.where(labels > 0, labels, grown).astype(int32)[cell]`` (0 where ``cell`` is -1),
    reading only the points' cells.

    Parameters
    ----------
    labels : ndarray, shape (h, w), int32
    grown : ndarray, shape (h, w), float32
        ``labels`` dilated (as float32: OpenCV's dilation of a label image).
    cell : ndarray, shape (n,), int64
        Flat cell of each point, -1 off the grid.
    """
    lab = labels.ravel()
    gro = grown.ravel()
    out = np.zeros(cell.shape[0], np.int32)
    for i in range(cell.shape[0]):
        f = cell[i]
        if f >= 0:
            out[i] = lab[f] if lab[f] > 0 else np.int32(gro[f])
    return out
