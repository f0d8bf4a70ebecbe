"""The point stage: input validation, depth back-projection, object points and outlier removal
on the organized cloud.

The per-pixel loops are compiled (Numba, cached next to this file): one pass over the pixels
instead of a dozen whole-image array operations and temporaries. Back-projection is our own,
not Open3D's: as NumPy array operations it already measured 2.9 ms on a 640x480 frame against
6.0 ms for Open3D's ``PointCloud.create_from_depth_image`` (same points to 1e-8 m), and it
keeps the pixel index of every point, which the image-space masks and the sub-pixel outline
extraction need.
"""

from __future__ import annotations

import numba
import numpy as np

from perception._types import minus_rows
from retrieval.errors import ValidationError

__all__ = [
    "validate_inputs",
    "depth_to_points",
    "object_points",
    "organized_outlier_mask",
    "scatter",
]


def validate_inputs(depth, intrinsics, camera_pose):
    """Check and convert the camera inputs.

    Parameters
    ----------
    depth : array-like, shape (H, W)
        Metric z-depth; NaN, +inf or 0 mark missing pixels.
    intrinsics : array-like, shape (3, 3)
    camera_pose : array-like, shape (4, 4)
        ``world_from_camera``, OpenCV convention (x right, y down, z forward).

    Returns
    -------
    depth : ndarray, shape (H, W), float32
        Missing pixels as NaN.
    K : ndarray, shape (3, 3)
    T : ndarray, shape (4, 4)

    Raises
    ------
    retrieval.errors.ValidationError
        Wrong shape or dtype, negative depth, no valid pixel, bad intrinsics or pose.
    """
    d = np.asarray(depth)
    if d.ndim != 2 or min(d.shape) < 8:
        raise ValidationError("depth", d.shape, "expected a 2-D image of at least 8x8 pixels")
    if d.dtype == bool or not (
        np.issubdtype(d.dtype, np.floating) or np.issubdtype(d.dtype, np.integer)
    ):
        raise ValidationError("depth", str(d.dtype), "expected a real-valued image (metres)")
    d = np.ascontiguousarray(d.astype(np.float32, copy=True))
    # NaN compares false: ``d < 0`` finds the negative values and -inf.
    n_ok, neg = mark_missing(d)
    if neg < 0:
        raise ValidationError(
            "depth", float(neg), "negative depth; use NaN or 0 for missing pixels"
        )
    if n_ok == 0:
        raise ValidationError("depth", "all missing", "no valid depth pixel (all NaN/0/inf)")
    K = np.asarray(intrinsics, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValidationError("intrinsics", K.shape, "expected a finite 3x3 matrix")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise ValidationError(
            "intrinsics", K.tolist(), "expected [[fx,s,cx],[0,fy,cy],[0,0,1]], f>0"
        )
    T = np.asarray(camera_pose, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValidationError("camera_pose", T.shape, "expected a finite 4x4 matrix")
    R = T[:3, :3]
    if (
        not np.allclose(T[3], [0, 0, 0, 1])
        or np.abs(R.T @ R - np.eye(3)).max() > 1e-4
        or np.linalg.det(R) <= 0
    ):
        raise ValidationError("camera_pose", T.tolist(), "expected a rigid world_from_camera")
    return d, K, T


_GRID_CACHE = {}


def _normalized_grid(shape, K):
    """Normalized image coordinates ``(x/z, y/z)`` of every pixel, flat, for one camera.

    The same camera takes every frame: the grid is computed once per (shape, intrinsics) and
    gathered per frame, cheaper than the divisions and conversions it replaces. Up to four
    cameras are kept; the arrays are read-only.
    """
    key = (tuple(shape), np.asarray(K, float).tobytes())
    hit = _GRID_CACHE.get(key)
    if hit is None:
        h, w = shape
        row, col = np.divmod(np.arange(h * w), w)
        yn = (row - K[1, 2]) / K[1, 1]
        xn = (col - K[0, 2] - K[0, 1] * yn) / K[0, 0]
        xn.flags.writeable = False
        yn.flags.writeable = False
        if len(_GRID_CACHE) >= 4:
            _GRID_CACHE.pop(next(iter(_GRID_CACHE)))
        hit = _GRID_CACHE[key] = (xn, yn)
    return hit


def depth_to_points(depth, K, T):
    """Back-project valid pixels to world points.

    Parameters
    ----------
    depth : ndarray, shape (H, W), float32
        NaN for missing pixels (as returned by :func:`validate_inputs`).
    K : ndarray, shape (3, 3)
    T : ndarray, shape (4, 4)
        ``world_from_camera``.

    Returns
    -------
    points : ndarray, shape (n, 3)
        World coordinates.
    pixel : ndarray, shape (n,), int64
        Flat pixel index ``row * W + col`` of each point.
    """
    xn, yn = _normalized_grid(depth.shape, K)
    T = np.asarray(T, float)
    return backproject(
        np.ascontiguousarray(depth, np.float32),
        xn,
        yn,
        np.ascontiguousarray(T[:3, :3]),
        np.ascontiguousarray(T[:3, 3]),
    )


_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def organized_outlier_mask(points, pixel, shape, select, K, origin, n_neighbors=4, std_ratio=3.0):
    """Statistical outlier removal using the pixel grid as the neighbourhood.

    For each selected point, the mean 3-D distance to its ``n_neighbors`` nearest among the 8
    pixel neighbours (also selected) is divided by the pixel footprint ``range / f`` (so near and
    far points are comparable); points whose score exceeds ``mean + std_ratio * std`` are
    outliers, as are points with fewer than two selected neighbours. Taking the nearest few of
    the 8 keeps the points on depth edges, whose other neighbours lie across the edge. A kNN
    search (Open3D ``remove_statistical_outlier``) does the same on unorganized clouds but
    measured 29 ms on 15k points here, against a few ms for this.

    Parameters
    ----------
    points : ndarray, shape (n, 3)
    pixel : ndarray, shape (n,)
        Flat pixel indices.
    shape : tuple (H, W)
    select : ndarray, shape (n,), bool
        Points taking part (e.g. object points); others are neither tested nor neighbours.
    K : ndarray, shape (3, 3)
    origin : ndarray, shape (3,)
        Camera centre (world).
    n_neighbors : int
    std_ratio : float

    Returns
    -------
    keep : ndarray, shape (n,), bool
        ``select`` with the outliers removed.
    """
    keep = np.array(select, dtype=bool, copy=True)
    idx = np.flatnonzero(select)
    if idx.size < 16:
        return keep
    h, w = shape
    pix = pixel[idx]
    rows, cols = pix // w, pix % w
    r0, c0 = rows.min(), cols.min()
    gw = cols.max() - c0 + 3
    gh = rows.max() - r0 + 3
    # Flat, padded grids of the selected points (relative to the camera, float32: micrometre
    # precision at shelf range), read back for all 8 neighbours with one gather per axis.
    flat = (rows - r0 + 1) * gw + (cols - c0 + 1)
    p = minus_rows(points.take(idx, axis=0), origin).astype(np.float32)
    m = max(1, min(int(n_neighbors), 8))
    # Isolated pixels (no or one selected neighbour) get inf.
    offsets = np.array([dr * gw + dc for dr, dc in _NEIGHBOURS], np.int64)
    near = neighbour_means(p, flat.astype(np.int64), int(gh * gw), offsets, m)
    footprint = np.sqrt(np.einsum("nc,nc->n", p, p)) / (0.5 * (K[0, 0] + K[1, 1]))
    score = near / footprint
    finite = np.isfinite(score)
    if finite.sum() < 16:
        return keep
    sf = score[finite].astype(np.float64)
    mu, sd = sf.mean(), sf.std()
    keep[idx[~finite | (score > mu + std_ratio * sd)]] = False
    return keep


def object_points(points, pixel, shape, plane, K, origin, params, heights=None):
    """Boolean mask of the object points: above the plane and not statistical outliers.

    Parameters
    ----------
    points : ndarray, shape (n, 3)
    pixel : ndarray, shape (n,)
    shape : tuple (H, W)
    plane : PlaneModel
    K : ndarray, shape (3, 3)
    origin : ndarray, shape (3,)
        Camera centre.
    params : PerceptionParams
    heights : ndarray, shape (n,), optional
        ``plane.height(points)``, when already known.

    Returns
    -------
    keep : ndarray, shape (n,), bool
    heights : ndarray, shape (n,)
    threshold : float
        The height threshold used.
    """
    if heights is None:
        heights = plane.height(points)
    thr = max(params.min_height, params.height_sigmas * plane.noise_sigma)
    (x0, y0), (x1, y1) = ((0.0, 0.0), (0.0, 0.0)) if params.roi is None else params.roi
    above = above_in_roi(
        np.ascontiguousarray(points, float),
        heights,
        float(thr),
        float(params.max_height),
        float(x0),
        float(y0),
        float(x1),
        float(y1),
        params.roi is not None,
    )
    keep = organized_outlier_mask(
        points, pixel, shape, above, K, origin, params.outlier_neighbors, params.outlier_std_ratio
    )
    return keep, heights, thr


# -- compiled kernels ------------------------------------------------------------------------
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
    """Sort 8 values in place with Knuth's 19-comparator sorting network: branch-free,
    2.6x faster here than an insertion sort, whose branches on noisy distances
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
