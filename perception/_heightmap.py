"""The height-map stage: a top-down orthographic height map of the object points in the plane
frame, the median point spacing on the top faces, and the points' segments.

The per-point loops are compiled (Numba, cached next to this file), one pass over the points:
``np.maximum.at``, ``np.bincount``, the cell arithmetic and their temporaries cost 1.4 ms per
frame of 24k object points, the spacing 0.9 ms.
"""

from __future__ import annotations

import numba
import numpy as np

from perception._types import HeightMap

__all__ = [
    "build_heightmap",
    "points_to_cells",
    "percentile_linear",
    "median_spacing",
    "cell_labels",
]

_MARGIN_CELLS = 4
_MAX_CELLS = 4096  # per side; a 1 mm grid of 4 m is far beyond any shelf


def build_heightmap(uv, heights, resolution):
    """Height map (maximum height per cell) and point counts.

    Parameters
    ----------
    uv : ndarray, shape (n, 2)
        Plane coordinates of the object points.
    heights : ndarray, shape (n,)
        Their heights above the plane.
    resolution : float
        Cell size (m).

    Returns
    -------
    HeightMap
    """
    return _build_heightmap_cells(uv, heights, resolution)[0]


def _grid(uv, resolution):
    """Lower corner and size (columns, rows) of the grid holding ``uv`` with its margin."""
    # Column by column: a reduction over axis 0 of an (n, 2) array is 10x slower here.
    lo = np.array([uv[:, 0].min(), uv[:, 1].min()]) - _MARGIN_CELLS * resolution
    hi = np.array([uv[:, 0].max(), uv[:, 1].max()]) + _MARGIN_CELLS * resolution
    size = np.minimum(np.ceil((hi - lo) / resolution).astype(int) + 1, _MAX_CELLS)
    return lo, size


def _build_heightmap_cells(uv, heights, resolution):
    """:func:`build_heightmap`, also returning each point's flat cell (-1 off the grid)."""
    uv = np.ascontiguousarray(uv, float)
    lo, size = _grid(uv, resolution)
    hmax, count, cell = cell_maxima(
        uv,
        np.ascontiguousarray(heights, float),
        float(lo[0]),
        float(lo[1]),
        float(resolution),
        int(size[0]),
        int(size[1]),
    )
    hm = HeightMap(
        height=hmax, count=count, u0=float(lo[0]), v0=float(lo[1]), resolution=float(resolution)
    )
    return hm, cell


def _cells(uv, lo, resolution, size):
    cols = np.floor((uv[:, 0] - lo[0]) / resolution).astype(np.int64)
    rows = np.floor((uv[:, 1] - lo[1]) / resolution).astype(np.int64)
    ok = (cols >= 0) & (cols < size[0]) & (rows >= 0) & (rows < size[1])
    return cols, rows, ok


def points_to_cells(hm, uv):
    """Cell ``(rows, cols)`` of plane points and whether they fall inside the grid.

    Returns
    -------
    rows, cols : ndarray, shape (n,), int64
    inside : ndarray, shape (n,), bool
    """
    size = np.array([hm.shape[1], hm.shape[0]])
    cols, rows, ok = _cells(uv, (hm.u0, hm.v0), hm.resolution, size)
    return rows, cols, ok


def percentile_linear(x, q):
    """``np.percentile(x, q)`` (linear method) of a 1-D array by partition, not a full sort."""
    x = np.asarray(x).ravel()
    pos = (x.size - 1) * q / 100.0
    lo = int(np.floor(pos))
    hi = min(lo + 1, x.size - 1)
    part = np.partition(x, [lo, hi])
    return float(part[lo] + (pos - lo) * (float(part[hi]) - float(part[lo])))


# -- compiled kernels ------------------------------------------------------------------------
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
