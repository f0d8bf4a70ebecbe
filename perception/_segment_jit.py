"""Compiled per-cell steps of the height-map segmentation (Numba).

Between its OpenCV calls, :func:`perception._segment._segment_faces` combines whole maps cell
by cell: masks, thresholds, label look-ups. As array expressions each step took three to six
passes over the map, each with its own temporary; here each is one pass. The values are those
of the array expressions, in the same precision (float32 where the maps are float32, as NumPy
computes a float32 map with a Python scalar); ``tests/test_perception_internals.py`` holds
the array expressions and compares. Compiled on first use and cached next to this file.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "range_inputs",
    "jump_cells",
    "jump_core",
    "watershed_inputs",
    "split_regions",
    "fill_nearest",
]


@numba.njit(cache=True)
def range_inputs(inside, hmed, big):
    """``where(inside, hmed, -big)`` and ``where(inside, hmed, big)`` (float32 maps)."""
    h, w = hmed.shape
    hi = np.empty((h, w), np.float32)
    lo = np.empty((h, w), np.float32)
    for i in range(h):
        for j in range(w):
            if inside[i, j]:
                hi[i, j] = hmed[i, j]
                lo[i, j] = hmed[i, j]
            else:
                hi[i, j] = -big
                lo[i, j] = big
    return hi, lo


@numba.njit(cache=True)
def jump_cells(hmax, hmin, thr, rim_free):
    """``((hmax - hmin) > thr) & (rim_free > 0)`` as 0/1 ``uint8`` (float32 range)."""
    h, w = hmax.shape
    out = np.zeros((h, w), np.uint8)
    for i in range(h):
        for j in range(w):
            if (hmax[i, j] - hmin[i, j]) > thr and rim_free[i, j] > 0:
                out[i, j] = 1
    return out


@numba.njit(cache=True)
def jump_core(jump, inside, jl, keep):
    """Blob cells off the kept jumps, ``inside & ~(jump & keep[jl])``, as 0/1 ``uint8``
    (``jl`` the jump components' labels, ``keep`` a table over them)."""
    h, w = jump.shape
    core = np.zeros((h, w), np.uint8)
    for i in range(h):
        for j in range(w):
            if inside[i, j] and not (jump[i, j] and keep[jl[i, j]]):
                core[i, j] = 1
    return core


@numba.njit(cache=True)
def watershed_inputs(hfill, scale, markers, inside, outside_id):
    """The watershed's image and seeds: ``clip(hfill / scale * 255, 0, 255)`` as ``uint8``
    in three channels (float32 arithmetic), and the markers with every cell off the blobs set
    to ``outside_id``."""
    h, w = hfill.shape
    img = np.empty((h, w, 3), np.uint8)
    wm = np.empty((h, w), np.int32)
    s = np.float32(scale)
    k = np.float32(255.0)
    for i in range(h):
        for j in range(w):
            v = hfill[i, j] / s * k
            v = min(max(v, np.float32(0.0)), k)
            u = np.uint8(v)
            img[i, j, 0] = u
            img[i, j, 1] = u
            img[i, j, 2] = u
            wm[i, j] = markers[i, j] if inside[i, j] else outside_id
    return img, wm


@numba.njit(cache=True)
def split_regions(lab, n_mark, inside):
    """Watershed labels to regions (``lab`` in ``1..n_mark``, else 0), the free cells as 0/1
    ``uint8`` (region 0), the count of free blob cells and whether any region exists."""
    h, w = lab.shape
    regions = np.zeros((h, w), np.int32)
    free = np.zeros((h, w), np.uint8)
    n_unassigned = 0
    any_region = False
    for i in range(h):
        for j in range(w):
            v = lab[i, j]
            if v > 0 and v <= n_mark:
                regions[i, j] = v
                any_region = True
            else:
                free[i, j] = 1
                if inside[i, j]:
                    n_unassigned += 1
    return regions, free, n_unassigned, any_region


@numba.njit(cache=True)
def fill_nearest(regions, near, inside):
    """Free blob cells take the region of their nearest region cell; off the blobs 0.

    ``near`` is OpenCV's pixel labelling of the free map (each region cell, a zero of that
    map, has its own label; a free cell the label of the nearest one).
    """
    h, w = regions.shape
    n_lab = 0
    for i in range(h):
        for j in range(w):
            n_lab = max(n_lab, near[i, j])
    lut = np.zeros(n_lab + 1, np.int64)
    for i in range(h):
        for j in range(w):
            if regions[i, j] != 0:
                lut[near[i, j]] = regions[i, j]
    out = np.zeros((h, w), np.int64)
    for i in range(h):
        for j in range(w):
            if inside[i, j]:
                out[i, j] = regions[i, j] if regions[i, j] != 0 else lut[near[i, j]]
    return out
