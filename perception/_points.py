"""Input validation, depth back-projection, and outlier removal on the organized cloud.

Back-projection is our own (compiled, :func:`perception._points_jit.backproject`), not Open3D's:
as NumPy array operations it already measured 2.9 ms on a 640x480 frame against 6.0 ms for
Open3D's ``PointCloud.create_from_depth_image`` (same points to 1e-8 m), and it keeps the pixel
index of every point, which the image-space masks and the sub-pixel outline extraction need.
"""

from __future__ import annotations

import numpy as np

from perception._types import minus_rows
from retrieval.errors import ValidationError

__all__ = [
    "validate_inputs",
    "depth_to_points",
    "organized_outlier_mask",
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
    from perception._points_jit import mark_missing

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
    from perception._points_jit import backproject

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
# Knuth's 19-comparator sorting network for 8 inputs, in parallel layers.
_SORT8 = (
    ((0, 2), (1, 3), (4, 6), (5, 7)),
    ((0, 4), (1, 5), (2, 6), (3, 7)),
    ((0, 1), (2, 3), (4, 5), (6, 7)),
    ((2, 4), (3, 5)),
    ((1, 4), (3, 6)),
    ((1, 2), (3, 4), (5, 6)),
)


def _smallest_rows(d, m):
    """The ``m`` smallest of 8 rows, element-wise, sorted: shape (8, n) -> (m, n).

    A sorting network of element-wise min/max over whole rows: a few vector operations,
    where ``np.partition(axis=0)`` on short columns pays a per-column cost (5x slower here).
    """
    rows = list(d)
    for layer in _SORT8:
        for i, j in layer:
            lo = np.minimum(rows[i], rows[j])
            rows[j] = np.maximum(rows[i], rows[j])
            rows[i] = lo
    return np.stack(rows[:m])


def _neighbour_means_numpy(p, flat, n_cells, offsets, m):
    """:func:`perception._points_jit.neighbour_means` in array operations (its reference)."""
    nb = flat[None, :] + offsets[:, None]
    d2 = np.zeros(nb.shape, np.float32)
    grid = np.empty(n_cells, np.float32)
    for k in range(3):
        grid.fill(np.nan)
        grid[flat] = p[:, k]
        dk = grid.take(nb) - p[:, k]
        d2 += dk * dk
    d2[np.isnan(d2)] = np.inf
    near = np.sqrt(_smallest_rows(d2, m))
    finite_nb = np.isfinite(near)
    n_finite = finite_nb.sum(axis=0)
    near = np.where(finite_nb, near, 0.0).sum(axis=0) / np.maximum(n_finite, 1)
    near[n_finite < 2] = np.inf
    return near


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
    # Isolated pixels (no or one selected neighbour) get inf. Compiled: one pass over the
    # points; :func:`_neighbour_means_numpy` is the same in array operations.
    from perception._points_jit import neighbour_means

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
