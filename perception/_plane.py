"""The plane stage: the shelf plane by RANSAC on a sub-sample, refined by least squares on all
inliers.

RANSAC is our own compiled loop (Numba, cached next to this file), not Open3D's
``segment_plane``: the trials are drawn from the caller's seeded generator, so the result
repeats exactly (Open3D's is multi-threaded and needed a fixed trial count to repeat), and the
first frame of a process does not pay Open3D's import (0.6 s measured, most of it its
visualization modules).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from perception._types import PlaneModel

__all__ = ["fit_shelf_plane"]

_MAX_PLANES = 4


_REFINE_POINTS = 10000
_FIRST_TRIALS = 24
# Chance that RANSAC misses an all-inlier sample, given the measured inlier ratio: 1e-6.
_CONFIDENCE = 1.0 - 1e-6


def _refine(points, normal, offset, threshold):
    """Total-least-squares plane through the points within ``threshold``, to a fixed point.

    Iterating until the inlier set stops changing also makes the result independent of which
    RANSAC sample won. The
    iteration runs on an evenly strided subset of at most 10 000 points (a plane has three
    parameters; more points only cost time); one last total-least-squares step then uses all
    inliers.

    Returns
    -------
    normal : ndarray, shape (3,)
    offset : float
    n_inl : int
        Inliers among all points.
    sub_inl_r : ndarray
        Signed distances of the subset's inliers (for the noise estimate).
    r : ndarray, shape (n,)
        Signed distances of all points to the returned plane (``points @ normal + offset``).
    """
    step = max(1, int(np.ceil(len(points) / _REFINE_POINTS)))
    sub = points[::step]
    prev = None
    for _ in range(8):
        inl = np.abs(sub @ normal + offset) < threshold
        if inl.sum() < 3 or (prev is not None and np.array_equal(inl, prev)):
            break
        prev = inl
        normal, offset = _tls(sub.take(np.flatnonzero(inl), axis=0), normal)
    r = points @ normal + offset
    q = rows_within(points, r, threshold)
    n_inl = len(q)
    if n_inl >= 3:
        normal, offset = _tls(q, normal)
        r = points @ normal + offset
        n_inl = count_within(r, threshold)
    r_sub = r[::step]
    return normal, offset, n_inl, r_sub[np.abs(r_sub) < threshold], r


def _tls(q, normal):
    """Plane through ``q`` (smallest eigenvector of the 3x3 scatter), oriented like ``normal``."""
    # Column means (pairwise sums): ``q.mean(axis=0)`` of an (n, 3) array cost 1 ms at 60k.
    c = np.array([q[:, 0].mean(), q[:, 1].mean(), q[:, 2].mean()])
    # Scatter as q^T q - n c c^T: no centred copy of q (metre coordinates, float64: the
    # cancellation costs ~1e-16 m^2 per point against a noise variance of >= 1e-9 m^2).
    _, vecs = np.linalg.eigh(q.T @ q - len(q) * np.outer(c, c))
    n_new = vecs[:, 0]
    if n_new @ normal < 0:
        n_new = -n_new
    return n_new, -float(n_new @ c)


def _iterations_needed(inlier_ratio, confidence=_CONFIDENCE):
    """RANSAC trials for ``confidence`` that one 3-point sample is all inliers."""
    p_good = float(np.clip(inlier_ratio, 1e-6, 1.0 - 1e-9)) ** 3
    return int(np.ceil(np.log1p(-confidence) / np.log1p(-p_good)))


def _ransac(points, params, rng):
    """RANSAC with the trial count adapted to the inlier ratio.

    A short first run (``_FIRST_TRIALS``) measures the inlier ratio ``w`` of its best plane;
    RANSAC continues with the standard count ``log(1 - c) / log(1 - w^3)`` (confidence ``c``,
    capped at ``params.plane_iterations``) only when the short run had fewer. The best plane
    is refined by least squares afterwards, so a few trials lose no precision. On the shelf
    points near the height-histogram peak ``w`` is high and the first run suffices; a cloud
    where the board is a small part still gets the full count.

    Returns
    -------
    model : ndarray, shape (4,)
        ``(nx, ny, nz, d)`` with a unit normal: the plane ``n . p + d = 0``.
    inliers : ndarray of int
        Indices of the points within ``params.plane_threshold`` of it.
    """
    n_max = int(params.plane_iterations)
    thr = float(params.plane_threshold)
    first = min(_FIRST_TRIALS, n_max)
    triples = rng.integers(0, len(points), size=(first, 3))
    model, n_in = ransac_plane(points, triples, thr)
    need = min(_iterations_needed(n_in / max(len(points), 1)), n_max)
    if need > first:
        more = rng.integers(0, len(points), size=(need - first, 3))
        m2, n2 = ransac_plane(points, more, thr)
        if n2 > n_in:
            model = m2
    return model, plane_inliers(points, model, thr)


def fit_shelf_plane(points, camera_origin, params, rng=None):
    """Find the shelf as the largest admissible plane.

    RANSAC runs on ``params.plane_samples`` random points (drawn
    near the main peak of the height histogram along ``params.up`` when given); a plane
    tilted more than ``params.max_tilt_deg`` from ``params.up`` is set aside with its inliers
    and RANSAC runs again (up to 4 planes), so a back wall in view is not taken for the shelf.
    The winner is refined by total least squares on all points within the threshold, and its
    normal is oriented towards the camera.

    Parameters
    ----------
    points : ndarray, shape (n, 3)
        World points.
    camera_origin : ndarray, shape (3,)
    params : PerceptionParams
    rng : numpy.random.Generator, optional

    Returns
    -------
    PlaneModel or None
        None if no admissible plane has at least 3 % of the points.
    """
    return _fit_shelf_plane(points, camera_origin, params, rng)[0]


def _fit_shelf_plane(points, camera_origin, params, rng=None):
    """:func:`fit_shelf_plane`, also returning the points' heights above the plane (the
    refinement's last residuals, ``plane.height(points)`` exactly; None without a plane)."""
    rng = np.random.default_rng(params.seed if rng is None else rng)
    n = len(points)
    if n < 50:
        return None, None
    up = None if params.up is None else np.asarray(params.up, float) / np.linalg.norm(params.up)
    pool = None  # indices of the points RANSAC samples from (None: all)
    if up is not None:
        # A horizontal board puts a sharp peak in the histogram of heights along ``up``; RANSAC
        # then runs on the points near the highest peak, where the inlier ratio is high (on a
        # cluttered shelf the board can be a fifth of the image, walls and sides the rest).
        # 5 mm bins from the lowest point; the points within 2 cm of the fullest bin's centre.
        near = height_peak_pool(points @ up, 0.005, 0.02)
        if near.size >= 50:
            pool = near
    n_pool = n if pool is None else len(pool)
    # Without replacement by a partial shuffle of the pool's positions only when the pool is
    # small; otherwise a few repeated points among thousands change nothing for RANSAC (and
    # ``choice(replace=False)`` permutes the whole pool).
    n_take = min(n_pool, int(params.plane_samples))
    if n_take * 4 >= n_pool:
        take = rng.choice(n_pool, size=n_take, replace=False)
    else:
        take = rng.integers(0, n_pool, size=n_take)
    sample = points[take if pool is None else pool[take]]
    remaining = np.ones(len(sample), dtype=bool)
    for _ in range(_MAX_PLANES):
        if remaining.sum() < max(50, 0.03 * len(sample)):
            return None, None
        model, inliers = _ransac(np.ascontiguousarray(sample[remaining]), params, rng)
        if inliers.size < max(50, 0.03 * len(sample)):
            return None, None
        normal = np.asarray(model[:3], float)
        scale = np.linalg.norm(normal)
        normal, offset = normal / scale, float(model[3]) / scale
        if normal @ camera_origin + offset < 0:
            normal, offset = -normal, -offset
        tilt = 0.0 if up is None else float(np.degrees(np.arccos(np.clip(normal @ up, -1, 1))))
        if tilt <= params.max_tilt_deg:
            break
        idx = np.flatnonzero(remaining)
        remaining[idx[inliers]] = False
    else:
        return None, None
    normal, offset, n_inl, r_in, heights = _refine(points, normal, offset, params.plane_threshold)
    # Robust noise level of the shelf points (MAD, on the refinement subset), used for the
    # object-height threshold.
    sigma = float(1.4826 * np.median(np.abs(r_in - np.median(r_in)))) if r_in.size else 0.0
    ref = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ normal) * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    origin = -offset * normal
    tilt = 0.0 if up is None else float(np.degrees(np.arccos(np.clip(normal @ up, -1, 1))))
    plane = PlaneModel(
        normal=normal,
        offset=offset,
        origin=origin,
        e1=e1,
        e2=e2,
        n_inliers=int(n_inl),
        noise_sigma=sigma,
        tilt_deg=tilt,
    )
    return plane, heights


# -- compiled kernels ------------------------------------------------------------------------
@numba.njit(cache=True)
def ransac_plane(points, triples, threshold):
    """The plane through three points with the most points within ``threshold``.

    Parameters
    ----------
    points : ndarray, shape (n, 3)
    triples : ndarray, shape (trials, 3), int
        The point indices of each trial; degenerate (collinear) triples are skipped.
    threshold : float

    Returns
    -------
    model : ndarray, shape (4,)
        ``(nx, ny, nz, d)``, unit normal (zeros when every triple was degenerate).
    n_inliers : int
        Its count of points with ``|n . p + d| < threshold`` (the first best on ties).
    """
    best = np.zeros(4)
    best_n = -1
    n = points.shape[0]
    for t in range(triples.shape[0]):
        i, j, k = triples[t, 0], triples[t, 1], triples[t, 2]
        ux, uy, uz = (
            points[j, 0] - points[i, 0],
            points[j, 1] - points[i, 1],
            points[j, 2] - points[i, 2],
        )
        vx, vy, vz = (
            points[k, 0] - points[i, 0],
            points[k, 1] - points[i, 1],
            points[k, 2] - points[i, 2],
        )
        nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        norm = math.sqrt(nx * nx + ny * ny + nz * nz)
        if not norm > 1e-12:
            continue
        nx, ny, nz = nx / norm, ny / norm, nz / norm
        d = -(nx * points[i, 0] + ny * points[i, 1] + nz * points[i, 2])
        count = 0
        for p in range(n):
            if abs(nx * points[p, 0] + ny * points[p, 1] + nz * points[p, 2] + d) < threshold:
                count += 1
        if count > best_n:
            best_n = count
            best[0], best[1], best[2], best[3] = nx, ny, nz, d
    return best, max(best_n, 0)


@numba.njit(cache=True)
def plane_inliers(points, model, threshold):
    """Indices of the points with ``|n . p + d| < threshold`` for ``model = (n, d)``."""
    out = np.empty(points.shape[0], np.int64)
    m = 0
    for p in range(points.shape[0]):
        r = model[0] * points[p, 0] + model[1] * points[p, 1] + model[2] * points[p, 2]
        if abs(r + model[3]) < threshold:
            out[m] = p
            m += 1
    return out[:m]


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
