"""Compiled per-pixel loops of the point stage (Numba): back-projection and the neighbour
distances of the organized outlier removal.

Both repeat, value for value, the NumPy expressions they replace in :mod:`perception._points`
(same operations in the same order and precision, no fused multiply-adds): one pass over the
pixels instead of a dozen whole-image array operations and temporaries. Compiled on first use
and cached next to this file.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "backproject",
    "neighbour_means",
    "above_in_roi",
    "height_peak_pool",
    "rows_within",
    "count_within",
    "mark_missing",
    "scatter",
]


@numba.njit(cache=True)
def backproject(depth, xn, yn, R, t):
    """World points and flat pixel indices of the finite pixels of ``depth`` (row-major).

    Parameters
    ----------
    depth : ndarray, shape (H, W), float32
    xn, yn : ndarray, shape (H * W,)
        Normalized image coordinates of every pixel.
    R : ndarray, shape (3, 3)
    t : ndarray, shape (3,)

    Returns
    -------
    points : ndarray, shape (n, 3)
    pixel : ndarray, shape (n,), int64
    """
    flat = depth.ravel()
    n = 0
    for f in range(flat.shape[0]):
        if np.isfinite(flat[f]):
            n += 1
    points = np.empty((n, 3))
    pixel = np.empty(n, np.int64)
    j = 0
    for f in range(flat.shape[0]):
        v = flat[f]
        if np.isfinite(v):
            z = np.float64(v)
            x, y = xn[f], yn[f]
            for i in range(3):
                points[j, i] = z * (R[i, 0] * x + R[i, 1] * y + R[i, 2]) + t[i]
            pixel[j] = f
            j += 1
    return points, pixel


@numba.njit(cache=True)
def neighbour_means(p, flat, n_cells, offsets, m):
    """Mean distance of each point to its ``m`` nearest selected 8-neighbours.

    Parameters
    ----------
    p : ndarray, shape (n, 3), float32
        Points (relative to the camera).
    flat : ndarray, shape (n,), int64
        Each point's cell in a padded grid of ``n_cells`` cells (neighbours never fall off).
    offsets : ndarray, shape (8,), int64
        Flat offsets of the 8 neighbours in that grid.
    m : int
        Neighbours averaged (1..8).

    Returns
    -------
    near : ndarray, shape (n,)
        ``inf`` for points with fewer than two selected neighbours.
    """
    n = p.shape[0]
    where = np.full(n_cells, -1, np.int32)
    for i in range(n):
        where[flat[i]] = i
    near = np.empty(n)
    d = np.empty(8, np.float32)
    inf32 = np.float32(np.inf)
    for i in range(n):
        for q in range(8):
            j = where[flat[i] + offsets[q]]
            if j < 0:
                d[q] = inf32
                continue
            s = np.float32(0.0)
            for k in range(3):
                dk = p[j, k] - p[i, k]
                s += dk * dk
            d[q] = s
        _sort8(d)
        total = np.float32(0.0)
        count = 0
        for q in range(m):
            v = np.sqrt(d[q])
            if np.isfinite(v):
                total += v
                count += 1
        near[i] = np.float64(total) / np.float64(max(count, 1)) if count >= 2 else np.inf
    return near


@numba.njit(cache=True, inline="always")
def _cx(a, b):
    return min(a, b), max(a, b)


@numba.njit(cache=True, inline="always")
def _sort8(d):
    """Sort 8 values in place with the sorting network of :data:`perception._points._SORT8`:
    branch-free, 2.6x faster here than an insertion sort, whose branches on noisy distances
    mispredict."""
    d0, d1, d2, d3, d4, d5, d6, d7 = d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7]
    d0, d2 = _cx(d0, d2)
    d1, d3 = _cx(d1, d3)
    d4, d6 = _cx(d4, d6)
    d5, d7 = _cx(d5, d7)
    d0, d4 = _cx(d0, d4)
    d1, d5 = _cx(d1, d5)
    d2, d6 = _cx(d2, d6)
    d3, d7 = _cx(d3, d7)
    d0, d1 = _cx(d0, d1)
    d2, d3 = _cx(d2, d3)
    d4, d5 = _cx(d4, d5)
    d6, d7 = _cx(d6, d7)
    d2, d4 = _cx(d2, d4)
    d3, d5 = _cx(d3, d5)
    d1, d4 = _cx(d1, d4)
    d3, d6 = _cx(d3, d6)
    d1, d2 = _cx(d1, d2)
    d3, d4 = _cx(d3, d4)
    d5, d6 = _cx(d5, d6)
    d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7] = d0, d1, d2, d3, d4, d5, d6, d7


@numba.njit(cache=True)
def above_in_roi(points, heights, lo, hi, x0, y0, x1, y1, use_roi):
    """``lo < heights < hi``, and with ``use_roi`` ``x0 <= x <= x1`` and ``y0 <= y <= y1``
    of the points: the object-point selection in one pass instead of nine."""
    n = heights.shape[0]
    out = np.zeros(n, np.bool_)
    for i in range(n):
        h = heights[i]
        if not (h > lo and h < hi):
            continue
        if use_roi:
            x, y = points[i, 0], points[i, 1]
            if not (x >= x0 and x <= x1 and y >= y0 and y <= y1):
                continue
        out[i] = True
    return out


@numba.njit(cache=True)
def height_peak_pool(z, bin_width, half_window):
    """Indices of the values within ``half_window`` of the centre of the fullest bin of a
    histogram of ``z`` (bins of ``bin_width`` from ``z.min()``); empty when ``z`` spans
    less than 1 cm. As ``np.bincount(((z - lo) / w).astype(int64))``, ``argmax`` and
    ``flatnonzero(abs(z - z0) < half_window)``, without the temporaries."""
    n = z.shape[0]
    lo = np.inf
    hi = -np.inf
    for i in range(n):
        lo = min(lo, z[i])
        hi = max(hi, z[i])
    if n == 0 or not hi - lo > 0.01:
        return np.empty(0, np.int64)
    counts = np.zeros(np.int64((hi - lo) / bin_width) + 1, np.int64)
    for i in range(n):
        counts[np.int64((z[i] - lo) / bin_width)] += 1
    k = np.argmax(counts)
    z0 = lo + bin_width * (k + 0.5)
    out = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        if abs(z[i] - z0) < half_window:
            out[m] = i
            m += 1
    return out[:m]


@numba.njit(cache=True)
def rows_within(points, r, threshold):
    """The rows of ``points`` with ``|r| < threshold``, in order (``points[abs(r) < t]``)."""
    n = r.shape[0]
    m = 0
    for i in range(n):
        if abs(r[i]) < threshold:
            m += 1
    out = np.empty((m, points.shape[1]))
    m = 0
    for i in range(n):
        if abs(r[i]) < threshold:
            for k in range(points.shape[1]):
                out[m, k] = points[i, k]
            m += 1
    return out


@numba.njit(cache=True)
def count_within(r, threshold):
    """``np.count_nonzero(np.abs(r) < threshold)`` without the temporaries."""
    m = 0
    for i in range(r.shape[0]):
        if abs(r[i]) < threshold:
            m += 1
    return m


@numba.njit(cache=True)
def mark_missing(d):
    """Set the missing pixels of a float32 depth image (NaN, 0, +inf) to NaN, in place.

    Returns the number of valid pixels (``0 < d < inf``) and the smallest negative value
    (``d < 0``, -inf included; 0.0 when there is none), in one pass instead of six.
    """
    flat = d.ravel()
    n_ok = 0
    neg = np.float32(0.0)
    for i in range(flat.shape[0]):
        v = flat[i]
        if v < 0:
            neg = min(neg, v)
        elif v > 0 and v < np.inf:
            n_ok += 1
            continue
        flat[i] = np.nan
    return n_ok, neg


@numba.njit(cache=True)
def scatter(out, idx, values):
    """``out[idx] = values`` (a scalar or one value per index), in place: NumPy's fancy
    assignment took twice as long on the 300k pixels of a frame."""
    for i in range(idx.shape[0]):
        out[idx[i]] = values[i] if values.ndim else values[()]
