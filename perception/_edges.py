"""Sub-pixel outline points of an object's top face, from the depth image.

A boundary cell of a height map lies on average half a point spacing *inside* the true outline
(the last sample before the edge is, on average, half a spacing short of it), which at 0.5-0.7 m
range is 0.5-1 mm of systematic shrinkage. Instead, each outline point here is the midpoint of
an inside/outside pixel pair: the rays of a top-face pixel and of its 4-neighbour outside the top
face are both intersected with the horizontal plane at the inside point's height, and the edge
is put halfway between. That estimate is unbiased to first order, whatever the range and the
viewing angle.

The same pair says what is outside the edge: if the outside pixel is markedly closer to the
camera than the inside one, something in front hides the object there (an occlusion edge,
not the outline); a missing outside pixel says nothing and the pair is skipped.

Also the small per-object steps around the outline: bounding boxes of the segments' pixels,
their top-face pixels and height, the angular subsample handed to the fit. The per-pixel loops
are compiled (Numba, cached next to this file): one pass over an object's crop instead of
several small array operations (the outline pairs of one recorded object: 430 us as arrays,
47 us compiled).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "top_edge_points",
    "edge_pairs",
    "pixel_boxes",
    "face_pixels",
    "face_median",
    "even_subsample",
]


def top_edge_points(member, own, offset, depth, heights, K, T, plane, occlusion_tol):
    """Outline points of one object's top face.

    Parameters
    ----------
    member : ndarray, shape (h, w), bool
        Pixels of the object's top face in a crop of the image with a margin of one pixel
        (where the image allows).
    own : ndarray, shape (h, w), bool
        All pixels of the object (top face and side walls) in the same crop.
    offset : tuple (row, col)
        Image position of the crop's first pixel.
    depth : ndarray, shape (H, W)
        Validated depth (NaN missing).
    heights : ndarray, shape (H, W)
        Height above the shelf plane of every valid pixel.
    K : ndarray, shape (3, 3)
    T : ndarray, shape (4, 4)
        ``world_from_camera``.
    plane : PlaneModel
    occlusion_tol : float
        An outside pixel closer than the inside one by more than this (m) marks an
        occlusion edge.

    Returns
    -------
    uv : ndarray, shape (n, 2)
        Edge points in plane coordinates.
    occluded : ndarray, shape (n,), bool
    """
    depth = np.ascontiguousarray(depth, np.float32)
    o = np.ascontiguousarray(T[:3, 3], float)
    n = np.ascontiguousarray(plane.normal, float)
    edge, occluded = edge_pairs(
        np.ascontiguousarray(member, bool),
        np.ascontiguousarray(own, bool),
        depth,
        np.asarray(heights, float),
        int(offset[0]),
        int(offset[1]),
        np.ascontiguousarray(K, float),
        np.ascontiguousarray(T[:3, :3], float),
        o,
        n,
        float(plane.offset + n @ o),
        # Compared in the depth image's precision.
        np.float32(occlusion_tol),
    )
    if len(edge) == 0:
        return np.zeros((0, 2)), occluded
    return plane.to_plane(edge), occluded


# -- compiled kernels ------------------------------------------------------------------------
_DR = np.array([0, 0, 1, -1])
_DC = np.array([1, -1, 0, 0])


@numba.njit(cache=True, inline="always")
def _denom(ray, n):
    """``ray . n``, replaced by ``-1e-12`` where it is (near) zero or not finite."""
    d = ray[0] * n[0] + ray[1] * n[1] + ray[2] * n[2]
    return d if abs(d) > 1e-12 else -1e-12


@numba.njit(cache=True)
def edge_pairs(member, own, depth, heights, r0, c0, K, R, o, n, base, tol):
    """Edge points (world) of a top face from its inside/outside pixel pairs.

    Parameters
    ----------
    member, own : ndarray, shape (h, w), bool
        Top-face and all pixels of the object in an image crop.
    depth, heights : ndarray, shape (H, W)
        Whole images (NaN missing); the crop starts at ``(r0, c0)``.
    K, R : ndarray, shape (3, 3)
        Intrinsics and the camera's rotation (``world_from_camera``).
    o, n : ndarray, shape (3,)
        Camera origin and plane normal.
    base : float
        ``plane.offset + n . o``.
    tol : float
        Occlusion tolerance (m).

    Returns
    -------
    edge : ndarray, shape (m, 3)
    occluded : ndarray, shape (m,), bool
        Pairs in the order of the reference: by direction (+col, -col, +row, -row), then
        row-major over the inside pixel.
    """
    h, w = member.shape
    # Open neighbours: finite pixels off the face, inside the crop.
    open_nb = np.zeros((h, w), np.bool_)
    for i in range(h):
        for j in range(w):
            open_nb[i, j] = not member[i, j] and np.isfinite(depth[r0 + i, c0 + j])
    count = 0
    for d in range(4):
        dr, dc = _DR[d], _DC[d]
        for i in range(max(0, -dr), min(h, h - dr)):
            for j in range(max(0, -dc), min(w, w - dc)):
                if member[i, j] and open_nb[i + dr, j + dc]:
                    count += 1
    edge = np.empty((count, 3))
    occluded = np.zeros(count, np.bool_)
    ray_in = np.empty(3)
    ray_out = np.empty(3)
    k = 0
    for d in range(4):
        dr, dc = _DR[d], _DC[d]
        for i in range(max(0, -dr), min(h, h - dr)):
            for j in range(max(0, -dc), min(w, w - dc)):
                if not (member[i, j] and open_nb[i + dr, j + dc]):
                    continue
                ri, ci = r0 + i, c0 + j
                ro, co = ri + dr, ci + dc
                hp = np.float64(heights[ri, ci])
                # The two pixels' rays, each met with the plane at height hp.
                yi = (ri - K[1, 2]) / K[1, 1]
                xi = (ci - K[0, 2] - K[0, 1] * yi) / K[0, 0]
                yo = (ro - K[1, 2]) / K[1, 1]
                xo = (co - K[0, 2] - K[0, 1] * yo) / K[0, 0]
                for q in range(3):
                    ray_in[q] = xi * R[q, 0] + yi * R[q, 1] + R[q, 2]
                    ray_out[q] = xo * R[q, 0] + yo * R[q, 1] + R[q, 2]
                t_in = (hp - base) / _denom(ray_in, n)
                t_out = (hp - base) / _denom(ray_out, n)
                d_out = np.float64(depth[ro, co])
                if own[i + dr, j + dc]:
                    # A pixel on the object's own side wall: its point is on the outline.
                    for q in range(3):
                        edge[k, q] = o[q] + d_out * ray_out[q]
                else:
                    for q in range(3):
                        p_in = o[q] + t_in * ray_in[q]
                        p_out = o[q] + t_out * ray_out[q]
                        edge[k, q] = 0.5 * (p_in + p_out)
                    # In the depth image's precision, as the array version compares.
                    occluded[k] = depth[ro, co] < depth[ri, ci] - tol
                k += 1
    return edge, occluded


@numba.njit(cache=True)
def pixel_boxes(flat, lab, n, width):
    """Bounding boxes ``(r0, r1, c0, c1)`` of labels ``1..n``, row ``k - 1`` for label ``k``
    (``r0 = -1``: absent), of labelled pixels given as flat indices ``flat`` (row-major,
    ``width`` columns) with labels ``lab`` (others than ``1..n`` ignored): one pass over the
    object pixels instead of the whole image."""
    out = np.full((n, 4), -1, np.int64)
    for i in range(flat.shape[0]):
        k = lab[i]
        if k <= 0 or k > n:
            continue
        r = flat[i] // width
        c = flat[i] - r * width
        b = out[k - 1]
        if b[0] < 0:
            b[0], b[1], b[2], b[3] = r, r + 1, c, c + 1
        else:
            b[0] = min(b[0], r)
            b[1] = max(b[1], r + 1)
            b[2] = min(b[2], c)
            b[3] = max(b[3], c + 1)
    return out


@numba.njit(cache=True)
def face_pixels(pixel_label, heights, r0, r1, c0, c1, k, thr):
    """The object's pixels ``pixel_label == k`` in the image crop ``[r0, r1) x [c0, c1)``,
    those of them at least ``thr`` high (0/1, for OpenCV), and its crop of ``heights``."""
    own = np.zeros((r1 - r0, c1 - c0), np.bool_)
    high = np.zeros((r1 - r0, c1 - c0), np.uint8)
    for i in range(r1 - r0):
        for j in range(c1 - c0):
            if pixel_label[r0 + i, c0 + j] == k:
                own[i, j] = True
                if heights[r0 + i, c0 + j] >= thr:
                    high[i, j] = 1
    return own, high


@numba.njit(cache=True)
def face_median(member, own, heights, r0, c0):
    """Median height over the finite pixels of ``member & own`` (crop at ``(r0, c0)`` of
    ``heights``); NaN when there is none."""
    h, w = member.shape
    vals = np.empty(h * w)
    m = 0
    for i in range(h):
        for j in range(w):
            if member[i, j] and own[i, j]:
                v = heights[r0 + i, c0 + j]
                if np.isfinite(v):
                    vals[m] = v
                    m += 1
    if m == 0:
        return np.nan
    return np.median(vals[:m])


@numba.njit(cache=True)
def even_subsample(uv, occluded, occluded_weight, n_max):
    """At most ``n_max`` outline points evenly spread in angle about their centroid, with
    their weights (``occluded_weight`` for occluded points, else 1)."""
    n = uv.shape[0]
    cu = 0.0
    cv = 0.0
    for i in range(n):
        cu += uv[i, 0]
        cv += uv[i, 1]
    cu /= n
    cv /= n
    ang = np.empty(n)
    for i in range(n):
        ang[i] = np.arctan2(uv[i, 1] - cv, uv[i, 0] - cu)
    # Stable: equal angles (a side-wall pixel paired twice) keep their input order.
    order = np.argsort(ang, kind="mergesort")
    m = n
    if n > n_max:
        m = n_max
        step = n / n_max
        sel = np.empty(m, np.int64)
        for i in range(m):
            sel[i] = order[np.int64(i * step)]
        order = sel
    out = np.empty((m, 2))
    w = np.empty(m)
    for i in range(m):
        j = order[i]
        out[i, 0] = uv[j, 0]
        out[i, 1] = uv[j, 1]
        w[i] = occluded_weight if occluded[j] else 1.0
    return out, w
