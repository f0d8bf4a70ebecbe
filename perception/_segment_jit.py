"""Compiled per-cell steps of the height-map segmentation (Numba).

Between its OpenCV calls, :func:`perception._segment._segment_faces` combines whole maps cell
by cell: masks, thresholds, label look-ups. As array expressions each step took three to six
passes over the map, each with its own temporary; here each is one pass. The values are those
of the array expressions, in the same precision (float32 where the maps are float32, as NumPy
computes a float32 map with a Python scalar); ``tests/test_perception_internals.py`` and
``tests/test_segment_kernels.py`` hold the array expressions and compare.

The fused steps (``heights_in`` onwards) also take in the array passes around the OpenCV calls
that :mod:`perception._labels_jit` replaces; ``jump_core_fused`` does the jump range, the
jumps' labelling and the core cut in one pass (1.4 -> 0.4 ms per recorded frame). With both
modules the segmentation takes 0.55-0.62 of its time before them on the recorded shelf frames
(paired, the ratio varying with the machine's load). Compiled on first use and cached next to
this file.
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
    "heights_in",
    "hole_heights",
    "jump_core_fused",
    "free_cells",
    "label_boxes",
    "relabel",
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


# --- Fused steps (each replaces an OpenCV call and the array passes around it) -------------


@numba.njit(cache=True)
def heights_in(height):
    """``isfinite(height)`` and ``where(valid, height, 0)`` as float32, in one pass."""
    h, w = height.shape
    valid = np.zeros((h, w), np.bool_)
    h0 = np.zeros((h, w), np.float32)
    for i in range(h):
        for j in range(w):
            v = height[i, j]
            if np.isfinite(v):
                valid[i, j] = True
                h0[i, j] = np.float32(v)
    return valid, h0


@numba.njit(cache=True)
def hole_heights(valid, h0, closed, mask):
    """``where(valid, h0, closed) * mask``, then the heights of the blob cells still at or
    below 0 grown in from their 3x3 neighbours (the maximum, as ``cv2.dilate`` takes it), at
    most 8 times, each round from the previous round's map."""
    h, w = h0.shape
    out = np.empty((h, w), np.float32)
    n_need = 0
    for i in range(h):
        for j in range(w):
            v = h0[i, j] if valid[i, j] else closed[i, j]
            out[i, j] = v * np.float32(1.0 if mask[i, j] else 0.0)
            if mask[i, j] and out[i, j] <= 0:
                n_need += 1
    if n_need == 0:
        return out
    need = np.empty(n_need, np.int64)
    k = 0
    for i in range(h):
        for j in range(w):
            if mask[i, j] and out[i, j] <= 0:
                need[k] = i * w + j
                k += 1
    grown = np.empty(n_need, np.float32)
    for _ in range(8):
        if n_need == 0:
            break
        for q in range(n_need):
            i, j = need[q] // w, need[q] % w
            g = -np.inf
            for di in range(-1, 2):
                for dj in range(-1, 2):
                    ii, jj = i + di, j + dj
                    if 0 <= ii < h and 0 <= jj < w:
                        g = max(g, out[ii, jj])
            grown[q] = np.float32(g)
        kept = 0
        for q in range(n_need):
            f = need[q]
            out[f // w, f % w] = grown[q]
            if grown[q] <= 0:
                need[kept] = f
                kept += 1
        n_need = kept
    return out


@numba.njit(cache=True)
def jump_core_fused(hmed, mask, thr, rim, min_jump):
    """Blob cells off the height jumps (0/1 ``uint8``), as :func:`range_inputs`, the
    ``cv2.dilate``/``cv2.erode`` of its maps by the 3x3 cross, :func:`jump_cells`, the
    jumps' 8-connected components with ``min_jump`` cells or more and :func:`jump_core` give
    it (``rim`` is ``cv2.erode(mask, disk(2))``). A jump cell is rim-free: the disk of
    radius 2 around it holds the 3x3 cross and lies in the blob (or off the image, which
    ``cv2.erode`` ignores), so the range there is that of ``hmed`` over the cross cells on
    the image. Also returns the jump cell count."""
    h, w = hmed.shape
    core = np.zeros((h, w), np.uint8)
    jump = np.zeros((h, w), np.uint8)
    n_jump = 0
    for i in range(h):
        for j in range(w):
            if mask[i, j] == 0:
                continue
            core[i, j] = 1
            if rim[i, j] == 0:
                continue
            v = hmed[i, j]
            hi = v
            lo = v
            if i > 0:
                hi = max(hi, hmed[i - 1, j])
                lo = min(lo, hmed[i - 1, j])
            if i + 1 < h:
                hi = max(hi, hmed[i + 1, j])
                lo = min(lo, hmed[i + 1, j])
            if j > 0:
                hi = max(hi, hmed[i, j - 1])
                lo = min(lo, hmed[i, j - 1])
            if j + 1 < w:
                hi = max(hi, hmed[i, j + 1])
                lo = min(lo, hmed[i, j + 1])
            if (hi - lo) > thr:
                jump[i, j] = 1
                n_jump += 1
    if n_jump == 0:
        return core, n_jump
    # 8-connected components of the jumps, by a flood; kept ones are cut out of the core.
    queue = np.empty(n_jump, np.int64)
    for i in range(h):
        for j in range(w):
            if jump[i, j] != 1:
                continue
            jump[i, j] = 2
            queue[0] = i * w + j
            top, n = 1, 0
            while n < top:
                f = queue[n]
                n += 1
                ci, cj = f // w, f % w
                for ii in range(max(ci - 1, 0), min(ci + 2, h)):
                    for jj in range(max(cj - 1, 0), min(cj + 2, w)):
                        if jump[ii, jj] == 1:
                            jump[ii, jj] = 2
                            queue[top] = ii * w + jj
                            top += 1
            if top >= min_jump:
                for q in range(top):
                    core[queue[q] // w, queue[q] % w] = 0
    return core, n_jump


@numba.njit(cache=True)
def label_boxes(regions, n_max):
    """Cell count per label ``0..max`` (``np.bincount``) and each label's bounding rows and
    columns ``(r0, r1, c0, c1)``, half-open (``scipy.ndimage.find_objects``; ``r1 == 0``
    for absent labels); the labels are at most ``n_max``."""
    h, w = regions.shape
    sizes = np.zeros(n_max + 1, np.int64)
    boxes = np.zeros((n_max + 1, 4), np.int64)
    boxes[:, 0] = h
    boxes[:, 2] = w
    for i in range(h):
        j = 0
        while j < w:  # run by run: a label's cells come in runs along a row
            k = regions[i, j]
            j0 = j
            j += 1
            while j < w and regions[i, j] == k:
                j += 1
            sizes[k] += j - j0
            if k > 0:
                if i < boxes[k, 0]:
                    boxes[k, 0] = i
                boxes[k, 1] = i + 1
                if j0 < boxes[k, 2]:
                    boxes[k, 2] = j0
                if j > boxes[k, 3]:
                    boxes[k, 3] = j
    n_reg = n_max
    while n_reg > 0 and sizes[n_reg] == 0:
        n_reg -= 1
    return sizes[: n_reg + 1].copy(), boxes[: n_reg + 1].copy()


@numba.njit(cache=True)
def free_cells(lab, n_mark, inside):
    """The free blob cells (not in a region ``1..n_mark``) as 0/1 ``uint8``, their count,
    whether any region cell exists, the regions on the blobs (``where(inside, lab, 0)`` on
    the region cells, 0 elsewhere; int32) and the free blob cells' flat indices."""
    h, w = lab.shape
    free = np.zeros((h, w), np.uint8)
    regions = np.zeros((h, w), np.int32)
    idx = np.empty(h * w, np.int64)
    n_free = 0
    any_region = False
    for i in range(h):
        for j in range(w):
            v = lab[i, j]
            if v > 0 and v <= n_mark:
                any_region = True
                if inside[i, j]:
                    regions[i, j] = v
            elif inside[i, j]:
                free[i, j] = 1
                idx[n_free] = i * w + j
                n_free += 1
    return free, n_free, any_region, regions, idx[:n_free]


@numba.njit(cache=True)
def relabel(regions, lut):
    """``lut[regions]`` as int32 (NumPy's fancy index first converts int32 labels to intp)."""
    h, w = regions.shape
    out = np.empty((h, w), np.int32)
    for i in range(h):
        for j in range(w):
            out[i, j] = lut[regions[i, j]]
    return out
