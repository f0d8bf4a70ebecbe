"""Top-down orthographic height map of the object points in the plane frame."""

from __future__ import annotations

import numpy as np

from perception._types import HeightMap

__all__ = ["build_heightmap", "points_to_cells", "percentile_linear"]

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
    """:func:`build_heightmap`, also returning each point's flat cell (-1 off the grid), by
    the compiled :func:`perception._heightmap_jit.cell_maxima`."""
    from perception._heightmap_jit import cell_maxima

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


def _build_heightmap_numpy(uv, heights, resolution):
    """:func:`build_heightmap` in array operations (the compiled kernel's reference)."""
    lo, size = _grid(uv, resolution)
    cols, rows, ok = _cells(uv, lo, resolution, size)
    flat = rows[ok] * size[0] + cols[ok]
    hmax = np.full(size[0] * size[1], -np.inf)
    np.maximum.at(hmax, flat, heights[ok])
    count = np.bincount(flat, minlength=size[0] * size[1]).reshape(size[1], size[0])
    hmax = hmax.reshape(size[1], size[0])
    hmax[~np.isfinite(hmax)] = np.nan
    return HeightMap(
        height=hmax.astype(np.float32),
        count=count.astype(np.int32),
        u0=float(lo[0]),
        v0=float(lo[1]),
        resolution=float(resolution),
    )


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
