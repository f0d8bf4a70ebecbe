"""Compiled per-object loops of the fit stage (Numba): the outline pixel pairs of a top face
and the raster of a fitted footprint.

Each repeats the array version it replaces (:func:`perception._edges._top_edge_points_numpy`
and :func:`perception._quality._region_iou_numpy`, the references of the tests) in one pass
over an object's crop instead of some forty small array operations (the outline pairs of
one recorded object: 430 us as arrays, 47 us compiled). Compiled on first use and cached
next to this file.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["edge_pairs", "footprint_counts"]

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
                # The two pixels' rays (as _rays), each met with the plane at height hp.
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
def footprint_counts(
    top_mask, r_lo, r_hi, c_lo, c_hi, orow, ocol, u0, v0, res, cx, cy, c, s, a, b, p
):
    """Cells of the crop box ``[r_lo, r_hi) x [c_lo, c_hi)`` inside a superellipse, and
    those of them in ``top_mask``.

    The crop starts at cell ``(orow, ocol)`` of a height map whose first cell corner is at
    ``(u0, v0)``; ``(cx, cy, c, s)`` are the centre and the cosine and sine of the angle,
    ``p = 2 / eps``. A cell is inside when ``|u/a|^p + |v/b|^p <= 1`` at its centre.
    """
    sure_r = 2.0 ** (-1.0 / p)
    n_in = 0
    inter = 0
    for r in range(r_lo, r_hi):
        v = v0 + (r + orow + 0.5) * res - cy
        for col in range(c_lo, c_hi):
            u = u0 + (col + ocol + 0.5) * res - cx
            lu = abs(c * u + s * v) / a
            lv = abs(c * v - s * u) / b
            big = max(lu, lv)
            if big <= sure_r or lu + lv <= 1.0:
                inside = True
            elif big > 1.0:
                inside = False
            else:
                # The unit disk lies inside the p-ball for p >= 2 and holds it for p <= 2:
                # the powers are needed on one side of the circle only.
                r2 = lu * lu + lv * lv
                if p >= 2.0 and r2 <= 1.0:
                    inside = True
                elif p <= 2.0 and r2 > 1.0:
                    inside = False
                else:
                    inside = lu**p + lv**p <= 1.0
            if inside:
                n_in += 1
                if top_mask[r, col]:
                    inter += 1
    return n_in, inter
