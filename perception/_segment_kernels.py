"""Compiled steps of the height-map segmentation (Numba): per-cell passes, OpenCV's labellings
computed where they are needed, and the component tree of the distance transform.

Between its OpenCV calls, :func:`perception._segment._segment_faces` combines whole maps cell
by cell (masks, thresholds, label look-ups): as array expressions each step took three to six
passes over the map, each with its own temporary; here each is one pass, in the maps'
precision (float32 where the maps are float32). ``jump_core_fused`` does the jump range, the
jumps' labelling and the core cut in one pass (1.4 -> 0.4 ms per recorded frame).

Labellings with OpenCV's numbering, statistics and tie-breaking (the tests compare them with
the OpenCV calls):

* ``fill_small_holes`` / ``drop_small_blobs``: the 4- and 8-connected labellings of the hole
  and blob steps (``cv2.connectedComponentsWithStats`` on the whole map, about 1 ms each) by
  runs of cells, a few thousand per map;
* ``nearest_regions`` / ``nearest_regions_near``: OpenCV's chamfer passes of
  ``cv2.distanceTransformWithLabels`` (the latter only near the free cells, when a bound
  proves that enough: 2.4 -> 1.3 ms with the look-ups);
* ``components8`` / ``top_faces``: the per-segment top-face labellings (OpenCV's numbering and
  stats) and percentiles (3.0 -> 1.7 ms).

The split analysis (:func:`tree_markers`) follows the upper level sets ``{dt >= t}`` of the
distance transform down a ladder of levels: the cells are taken level by level and joined to
their active 8-neighbours in a union-find, so every cell is visited a bounded number of times
instead of once per level (one OpenCV labelling per level was 3x slower). At each level the
components, their previous-level children, the children's peaks and split flags, and the order
of the markers follow the order of OpenCV's labelling (a component is ordered by its first 2x2
block in raster order).

The kernels call only functions of this module (a cached kernel is not recompiled when a
callee in another module changes). Compiled on first use and cached next to this file.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "heights_in",
    "hole_heights",
    "jump_core_fused",
    "watershed_inputs",
    "free_cells",
    "label_boxes",
    "relabel",
    "fill_small_holes",
    "drop_small_blobs",
    "nearest_regions",
    "nearest_regions_near",
    "components8",
    "top_faces",
    "tree_markers",
    "reach_box",
]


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


# -- OpenCV's labellings --------------------------------------------------------------------
@numba.njit(cache=True)
def _runs(mask, value):
    """Runs of cells equal to ``value`` (row, start, stop), row by row, left to right; and
    the index of each row's first run (``row_start``, length h + 1)."""
    h, w = mask.shape
    cap = h * ((w + 1) // 2)  # runs of a row are separated by at least one other cell
    row = np.empty(cap, np.int32)
    start = np.empty(cap, np.int32)
    stop = np.empty(cap, np.int32)
    row_start = np.zeros(h + 1, np.int32)
    k = 0
    for i in range(h):
        row_start[i] = k
        j = 0
        while j < w:
            if mask[i, j] == value:
                s = j
                while j < w and mask[i, j] == value:
                    j += 1
                row[k], start[k], stop[k] = i, s, j
                k += 1
            else:
                j += 1
    row_start[h] = k
    return row[:k], start[:k], stop[:k], row_start


@numba.njit(cache=True, inline="always")
def _root(parent, x):
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@numba.njit(cache=True)
def _run_components(mask, value, reach):
    """Connected components of the cells equal to ``value``, run by run: runs of consecutive
    rows are joined when their columns overlap (``reach`` 0: 4-connectivity) or touch
    diagonally (``reach`` 1: 8-connectivity). Returns the runs, each run's component root
    and each root's cell count and whether it touches the map border."""
    h, w = mask.shape
    row, start, stop, row_start = _runs(mask, value)
    n = row.shape[0]
    parent = np.arange(n).astype(np.int32)
    for i in range(1, h):
        a, a1 = row_start[i - 1], row_start[i]
        b, b1 = row_start[i], row_start[i + 1]
        while a < a1 and b < b1:
            if start[a] < stop[b] + reach and start[b] < stop[a] + reach:
                ra, rb = _root(parent, a), _root(parent, b)
                if ra < rb:
                    parent[rb] = ra
                elif rb < ra:
                    parent[ra] = rb
            # Advance the run that ends first (both when they end together).
            if stop[a] < stop[b]:
                a += 1
            elif stop[b] < stop[a]:
                b += 1
            else:
                a += 1
                b += 1
    area = np.zeros(n, np.int64)
    border = np.zeros(n, np.bool_)
    for k in range(n):
        r = _root(parent, k)
        parent[k] = r
        area[r] += stop[k] - start[k]
        if row[k] == 0 or row[k] == h - 1 or start[k] == 0 or stop[k] == w:
            border[r] = True
    return row, start, stop, parent, area, border


@numba.njit(cache=True)
def fill_small_holes(mask, max_area):
    """Set to 1, in place, the 4-connected components of 0 cells that do not touch the map
    border and hold fewer than ``max_area`` cells (the small holes of the blobs)."""
    row, start, stop, root, area, border = _run_components(mask, 0, 0)
    for k in range(row.shape[0]):
        r = root[k]
        if area[r] < max_area and not border[r]:
            mask[row[k], start[k] : stop[k]] = 1


@numba.njit(cache=True)
def drop_small_blobs(mask, min_cells):
    """Set to 0, in place, the 8-connected components of non-zero cells holding fewer than
    ``min_cells`` cells; returns how many were dropped and how many cells are left."""
    row, start, stop, root, area, _border = _run_components(mask, 1, 1)
    n_drop = 0
    n_left = 0
    for k in range(row.shape[0]):
        r = root[k]
        if area[r] < min_cells:
            mask[row[k], start[k] : stop[k]] = 0
            if r == k:
                n_drop += 1
        else:
            n_left += stop[k] - start[k]
    return n_drop, n_left


# OpenCV's fixed-point weights of the 5x5 L2 chamfer mask (1, 1.4, 2.1969) x 2**16, and the
# "infinite" distance of its padding.
_HV, _DIAG, _LONG = 65536, 91750, 143976
_DIST_MAX = 4294967295 - _LONG
# A smaller "infinite" distance for int32 maps: it is never the smaller of a comparison
# either, as every finite distance (a path across the map) is far below it.
_FAR = 2147483647 - _LONG


@numba.njit(cache=True)
def nearest_regions(lab, n_mark, inside):
    """:func:`split_regions` then :func:`fill_nearest` on OpenCV's nearest-zero labelling of
    the free map (``cv2.distanceTransformWithLabels(free, DIST_L2, 5, DIST_LABEL_PIXEL)``),
    in one: the same two chamfer passes, same weights, neighbour order and strict
    comparisons, carrying each zero's region instead of its pixel label (a lookup of that
    label afterwards is what :func:`fill_nearest` does). Without free blob cells or without
    regions, the regions on the blobs (``where(inside, regions, 0)``)."""
    h, w = lab.shape
    wp = w + 4
    dist = np.full((h + 4) * wp, _DIST_MAX, np.int64)
    near = np.zeros((h + 4) * wp, np.int64)
    n_free = 0
    any_region = False
    for i in range(h):
        for j in range(w):
            v = lab[i, j]
            p = (i + 2) * wp + j + 2
            if v > 0 and v <= n_mark:
                dist[p] = 0
                near[p] = v
                any_region = True
            elif inside[i, j]:
                n_free += 1
    out = np.zeros((h, w), np.int64)
    if n_free == 0 or not any_region:
        for i in range(h):
            for j in range(w):
                if inside[i, j]:
                    out[i, j] = near[(i + 2) * wp + j + 2]
        return out
    for i in range(h):
        for j in range(w):
            p = (i + 2) * wp + j + 2
            if dist[p] == 0:
                continue
            t0 = _DIST_MAX
            l0 = 0
            for d, c in (
                (-2 * wp - 1, _LONG),
                (-2 * wp + 1, _LONG),
                (-wp - 2, _LONG),
                (-wp - 1, _DIAG),
                (-wp, _HV),
                (-wp + 1, _DIAG),
                (-wp + 2, _LONG),
                (-1, _HV),
            ):
                t = dist[p + d] + c
                if t0 > t:
                    t0 = t
                    l0 = near[p + d]
            dist[p] = t0
            near[p] = l0
    for i in range(h - 1, -1, -1):
        for j in range(w - 1, -1, -1):
            p = (i + 2) * wp + j + 2
            t0 = dist[p]
            if t0 > _HV:
                l0 = near[p]
                for d, c in (
                    (2 * wp + 1, _LONG),
                    (2 * wp - 1, _LONG),
                    (wp + 2, _LONG),
                    (wp + 1, _DIAG),
                    (wp, _HV),
                    (wp - 1, _DIAG),
                    (wp - 2, _LONG),
                    (1, _HV),
                ):
                    t = dist[p + d] + c
                    if t0 > t:
                        t0 = t
                        l0 = near[p + d]
                dist[p] = t0
                near[p] = l0
            if inside[i, j]:
                out[i, j] = near[p]
    return out


@numba.njit(cache=True, inline="always")
def _join(parent, a, b):
    """Union of the label sets of ``a`` and ``b`` (the smaller root wins); the new root."""
    ra = _root(parent, a)
    rb = _root(parent, b)
    if ra < rb:
        parent[rb] = ra
        return ra
    parent[ra] = rb
    return rb


@numba.njit(cache=True)
def components8(img):
    """``cv2.connectedComponentsWithStats(img, connectivity=8)`` without centroids: labels
    (int32) numbered as OpenCV numbers them (by each component's first 2x2 block in raster
    order, the block scan of its labelling) and the stats (int32, one row per label, 0 the
    background; an empty background row is OpenCV's ``(-1, INT_MAX, 0, 0, 0)``)."""
    h, w = img.shape
    labels = np.zeros((h, w), np.int32)
    cap = ((h + 1) // 2) * ((w + 1) // 2) * 2 + 2
    parent = np.empty(cap, np.int32)
    block = np.empty(cap, np.int32)  # first 2x2 block of each provisional label's cells
    bw = (w + 1) // 2
    n = 0
    for i in range(h):
        for j in range(w):
            if img[i, j] == 0:
                continue
            # Decision tree over the scanned neighbours: the cell above is adjacent to the
            # other three, which are then already joined to it; up-left and left are too.
            up = labels[i - 1, j] if i > 0 else 0
            ul = labels[i - 1, j - 1] if i > 0 and j > 0 else 0
            ur = labels[i - 1, j + 1] if i > 0 and j + 1 < w else 0
            left = labels[i, j - 1] if j > 0 else 0
            if up > 0:
                lab = up
            elif ul > 0:
                lab = ul if ur == 0 else _join(parent, ul, ur)
            elif left > 0:
                lab = left if ur == 0 else _join(parent, left, ur)
            else:
                lab = ur
            b = (i >> 1) * bw + (j >> 1)
            if lab == 0:
                n += 1
                lab = n
                parent[lab] = lab
                block[lab] = b
            elif b < block[lab]:
                block[lab] = b
            labels[i, j] = lab
    # Components ordered by their first block: the smallest block over their labels.
    n_comp = 0
    for q in range(1, n + 1):
        r = _root(parent, q)
        parent[q] = r
        if r == q:
            n_comp += 1
        elif block[q] < block[r]:
            block[r] = block[q]
    roots = np.empty(n_comp, np.int32)
    keys = np.empty(n_comp, np.int32)
    c = 0
    for q in range(1, n + 1):
        if parent[q] == q:
            roots[c] = q
            keys[c] = block[q]
            c += 1
    order = np.argsort(keys)
    rank = np.zeros(n + 1, np.int32)
    for c in range(n_comp):
        rank[roots[order[c]]] = c + 1
    for q in range(1, n + 1):
        rank[q] = rank[parent[q]]
    lo_r = np.full(n_comp + 1, h, np.int64)
    lo_c = np.full(n_comp + 1, w, np.int64)
    hi_r = np.full(n_comp + 1, -1, np.int64)
    hi_c = np.full(n_comp + 1, -1, np.int64)
    area = np.zeros(n_comp + 1, np.int64)
    for i in range(h):
        for j in range(w):
            k = rank[labels[i, j]]  # rank[0] == 0: the background
            labels[i, j] = k
            if j < lo_c[k]:
                lo_c[k] = j
            if j > hi_c[k]:
                hi_c[k] = j
            if i < lo_r[k]:
                lo_r[k] = i
            hi_r[k] = i
            area[k] += 1
    stats = np.zeros((n_comp + 1, 5), np.int32)
    for k in range(n_comp + 1):
        if area[k] == 0:
            stats[k, 0], stats[k, 1] = -1, 2147483647
            continue
        stats[k, 0] = lo_c[k]
        stats[k, 1] = lo_r[k]
        stats[k, 2] = hi_c[k] - lo_c[k] + 1
        stats[k, 3] = hi_r[k] - lo_r[k] + 1
        stats[k, 4] = area[k]
    return labels, stats


@numba.njit(cache=True)
def _select(x, k):
    """The ``k``-th smallest of ``x`` (0-based), partially sorting ``x`` in place so that
    ``x[:k] <= x[k] <= x[k + 1:]`` (Hoare's selection, as ``np.partition``; its Numba
    version took 10 s of the kernel's first compilation)."""
    lo, hi = 0, x.shape[0] - 1
    while lo < hi:
        pivot = x[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while x[i] < pivot:
                i += 1
            while x[j] > pivot:
                j -= 1
            if i <= j:
                x[i], x[j] = x[j], x[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return x[k]


@numba.njit(cache=True)
def top_faces(regions, hfill, valid, sizes, boxes, min_cells, band):
    """The per-segment top-band analysis of :func:`perception._segment._split_top_faces`:
    for each label with at least ``2 * min_cells`` cells and a valid cell, the 95th
    percentile ``h_top`` of its valid heights (``percentile_linear``, NumPy's float32
    arithmetic), its top band ``h >= h_top - band`` (compared in float32) on its box and the
    band's :func:`components8`. ``status`` per label: 0 not looked at, 1 looked at, 2 the
    band holds two or more faces of ``min_cells`` cells (a split). The labellings and stats
    are packed: label ``k``'s are ``lab_buf[lab_off[k]:lab_off[k + 1]]`` (box-shaped) and
    ``stats_buf[st_off[k]:st_off[k + 1]]``."""
    n_lab = sizes.shape[0]
    status = np.zeros(n_lab, np.int8)
    h_top = np.zeros(n_lab)
    lab_off = np.zeros(n_lab + 1, np.int64)
    st_off = np.zeros(n_lab + 1, np.int64)
    for k in range(1, n_lab):
        r0, r1, c0, c1 = boxes[k, 0], boxes[k, 1], boxes[k, 2], boxes[k, 3]
        if sizes[k] > 0 and not sizes[k] < 2 * min_cells:
            lab_off[k + 1] = (r1 - r0) * (c1 - c0)
    big_box = 0
    for k in range(1, n_lab):
        big_box = max(big_box, lab_off[k + 1])
    buf = np.empty(big_box, np.float32)
    lab_off = np.cumsum(lab_off)
    lab_buf = np.zeros(lab_off[n_lab], np.int32)
    stats_list = []
    n_st = 0
    for k in range(1, n_lab):
        st_off[k + 1] = n_st
        if lab_off[k + 1] == lab_off[k]:
            continue
        r0, r1, c0, c1 = boxes[k, 0], boxes[k, 1], boxes[k, 2], boxes[k, 3]
        n_known = 0
        for i in range(r0, r1):
            for j in range(c0, c1):
                if regions[i, j] == k and valid[i, j]:
                    buf[n_known] = hfill[i, j]
                    n_known += 1
        if n_known == 0:
            continue
        pos = (n_known - 1) * 95 / 100.0
        lo = int(np.floor(pos))
        hi = min(lo + 1, n_known - 1)
        # The two order statistics percentile_linear interpolates (exact values, any order).
        vals = buf[:n_known]
        v_lo = _select(vals, lo)
        v_hi = v_lo
        if hi > lo:
            v_hi = vals[hi]
            for q in range(hi + 1, n_known):
                v_hi = min(v_hi, vals[q])
        delta = (pos - lo) * (np.float64(v_hi) - np.float64(v_lo))
        top = np.float64(v_lo + np.float32(delta))
        thr = np.float32(top - band)
        face = np.zeros((r1 - r0, c1 - c0), np.uint8)
        for i in range(r0, r1):
            for j in range(c0, c1):
                if regions[i, j] == k and hfill[i, j] >= thr:
                    face[i - r0, j - c0] = 1
        lab, stats = components8(face)
        lab_buf[lab_off[k] : lab_off[k + 1]] = lab.ravel()
        n_big = 0
        for q in range(1, stats.shape[0]):
            n_big += stats[q, 4] >= min_cells
        status[k] = 2 if n_big >= 2 else 1
        h_top[k] = top
        stats_list.append(stats)
        n_st += stats.shape[0]
        st_off[k + 1] = n_st
    stats_buf = np.empty((n_st, 5), np.int32)
    q = 0
    for s in stats_list:
        stats_buf[q : q + s.shape[0]] = s
        q += s.shape[0]
    return status, h_top, lab_buf, lab_off, stats_buf, st_off


@numba.njit(cache=True, inline="always")
def _relax(dist, near, q, c, t0, l0):
    """One candidate of a chamfer pass: ``(t0, l0)`` replaced by the neighbour ``q`` at
    weight ``c`` when strictly nearer (branch-free: both loads are made)."""
    t = dist[q] + c
    lq = near[q]
    better = t < t0
    return (t if better else t0), (lq if better else l0)


@numba.njit(cache=True)
def nearest_regions_near(lab, n_mark, regions, free_idx, near_free, reach):
    """:func:`nearest_regions` with the chamfer passes run on the cells of ``near_free``
    only (the free blob cells dilated by a ``2 reach + 1`` square); the cells off it count
    as infinitely far. Distances only grow by that, and a chamfer chain of length ``d`` moves
    at most ``d / HV`` cells: a free blob cell whose distance comes out at most
    ``reach * HV`` has its whole chain, and so OpenCV's label, within its square.

    ``regions`` (from :func:`free_cells`) gets the free blob cells' regions in place
    (``free_idx``: their flat indices); returns whether the bound holds for every one of
    them (else their regions are unproven)."""
    h, w = lab.shape
    wp = w + 4
    cells = np.empty(h * w, np.int64)  # padded index of each cell of near_free, raster order
    dist = np.full((h + 4) * wp, _FAR, np.int32)
    near = np.zeros((h + 4) * wp, np.int32)
    n_w = 0
    for i in range(h):
        for j in range(w):
            if near_free[i, j]:
                p = (i + 2) * wp + j + 2
                cells[n_w] = p
                n_w += 1
                v = lab[i, j]
                if v > 0 and v <= n_mark:
                    dist[p] = 0
                    near[p] = v
    for k in range(n_w):
        p = cells[k]
        if dist[p] == 0:
            continue
        t0, l0 = np.int32(_FAR), np.int32(0)
        t0, l0 = _relax(dist, near, p - 2 * wp - 1, _LONG, t0, l0)
        t0, l0 = _relax(dist, near, p - 2 * wp + 1, _LONG, t0, l0)
        t0, l0 = _relax(dist, near, p - wp - 2, _LONG, t0, l0)
        t0, l0 = _relax(dist, near, p - wp - 1, _DIAG, t0, l0)
        t0, l0 = _relax(dist, near, p - wp, _HV, t0, l0)
        t0, l0 = _relax(dist, near, p - wp + 1, _DIAG, t0, l0)
        t0, l0 = _relax(dist, near, p - wp + 2, _LONG, t0, l0)
        t0, l0 = _relax(dist, near, p - 1, _HV, t0, l0)
        dist[p] = t0
        near[p] = l0
    ok = True
    limit = reach * _HV
    for k in range(n_w - 1, -1, -1):
        p = cells[k]
        t0 = dist[p]
        if t0 > _HV:
            l0 = near[p]
            t0, l0 = _relax(dist, near, p + 2 * wp + 1, _LONG, t0, l0)
            t0, l0 = _relax(dist, near, p + 2 * wp - 1, _LONG, t0, l0)
            t0, l0 = _relax(dist, near, p + wp + 2, _LONG, t0, l0)
            t0, l0 = _relax(dist, near, p + wp + 1, _DIAG, t0, l0)
            t0, l0 = _relax(dist, near, p + wp, _HV, t0, l0)
            t0, l0 = _relax(dist, near, p + wp - 1, _DIAG, t0, l0)
            t0, l0 = _relax(dist, near, p + wp - 2, _LONG, t0, l0)
            t0, l0 = _relax(dist, near, p + 1, _HV, t0, l0)
            dist[p] = t0
            near[p] = l0
    for f in free_idx:
        i, j = f // w, f % w
        p = (i + 2) * wp + j + 2
        regions[i, j] = near[p]
        if dist[p] > limit:
            ok = False
    return ok


# -- component tree of the distance transform ----------------------------------------------
@numba.njit(cache=True, inline="always")
def _neighbours(c, h, w, pos, out):
    """Reaching cells (indices into the cell list) among the 8 neighbours of flat cell ``c``,
    in raster order, into ``out``; returns how many. ``pos`` is over the map padded by one
    cell on every side (-1 there), so no neighbour needs a bounds test."""
    wp = w + 2
    base = (c // w + 1) * wp + (c % w + 1)
    k = 0
    for d in (-wp - 1, -wp, -wp + 1, -1, 1, wp - 1, wp, wp + 1):
        nb = pos[base + d]
        if nb >= 0:
            out[k] = nb
            k += 1
    return k


@numba.njit(cache=True)
def _freeze(seed, level, mark, cells, pos, lev, markers, stack, nbuf, h, w):
    """Give ``mark`` to the component of ``seed`` among the cells of levels below ``level``
    (the component as it was at the previous level), by a flood from ``seed``."""
    markers[seed] = mark
    stack[0] = seed
    top = 1
    while top > 0:
        top -= 1
        for q in range(_neighbours(cells[stack[top]], h, w, pos, nbuf)):
            nb = nbuf[q]
            if lev[nb] < level and markers[nb] == 0:
                markers[nb] = mark
                stack[top] = nb
                top += 1


@numba.njit(cache=True)
def _tree_kernel(dt, levels, ratio):
    h, w = dt.shape
    n = h * w
    flat = dt.ravel()
    n_lev = levels.shape[0]
    low = levels[n_lev - 1]
    # First level each cell reaches (levels descend); -1 below the lowest. Everything
    # else is kept per reaching cell only (a quarter of the crop): fresh full-size work
    # arrays cost more in page faults than the whole analysis.
    lev_f = np.full(n, -1, np.int16)
    counts = np.zeros(n_lev + 1, np.int32)
    for f in range(n):
        v = np.float64(flat[f])
        if v >= low:
            i = 0
            while v < levels[i]:
                i += 1
            lev_f[f] = i
            counts[i + 1] += 1
    ends = np.cumsum(counts)
    m = ends[n_lev]
    cells = np.empty(m, np.int32)
    pos = np.full((h + 2) * (w + 2), -1, np.int32)  # padded (see _neighbours)
    fill = ends[:n_lev].copy()
    for f in range(n):  # raster order within each level
        if lev_f[f] >= 0:
            j = fill[lev_f[f]]
            cells[j] = f
            pos[(f // w + 1) * (w + 2) + f % w + 1] = j
            fill[lev_f[f]] += 1
    lev = np.empty(m, np.int16)
    for j in range(m):
        lev[j] = lev_f[cells[j]]
    parent = np.full(m, -1, np.int32)
    peak = np.zeros(m)
    first = np.zeros(m, np.int32)  # first 2x2 block (raster order) of each root's component
    stamp = np.zeros(m, np.int32)
    slot = np.zeros(m, np.int32)
    markers = np.zeros(m, np.int32)
    stack = np.empty(m, np.int32)
    nbuf = np.empty(8, np.int32)
    prev_roots = np.empty(0, np.int32)
    prev_peak = np.empty(0)
    prev_split = np.empty(0, np.bool_)
    n_mark = 0
    bw = (w + 1) // 2
    for i in range(n_lev):
        t = levels[i]
        a, b = ends[i], ends[i + 1]
        # Each ring cell joins the active neighbours (earlier levels, and ring cells
        # before it): every edge is looked at once. ``rj`` stays the root of j's component.
        for j in range(a, b):
            parent[j] = j
            peak[j] = np.float64(flat[cells[j]])
            c = cells[j]
            # OpenCV's labelling scans 2x2 blocks in raster order and numbers components
            # by their first block (two cells of a block are always 8-connected).
            first[j] = ((c // w) // 2) * bw + (c % w) // 2
            rj = j
            for q in range(_neighbours(c, h, w, pos, nbuf)):
                nb = nbuf[q]
                # Inactive, or a direct child of j's root (most neighbours, once joined):
                # nothing to join, and no find.
                if parent[nb] < 0 or parent[nb] == rj:
                    continue
                rb = _root(parent, nb)
                if rb != rj:
                    if first[rb] < first[rj]:
                        parent[rj] = rb
                        peak[rb] = max(peak[rb], peak[rj])
                        rj = rb
                    else:
                        parent[rb] = rj
                        peak[rj] = max(peak[rj], peak[rb])
        # Current components: those holding a previous one, then those born in the ring.
        n_prev = prev_roots.shape[0]
        kid_cur = np.empty(n_prev, np.int32)
        roots = np.empty(n_prev + (b - a), np.int32)
        n_cur = 0
        for k in range(n_prev):
            r = _root(parent, prev_roots[k])
            kid_cur[k] = r
            if stamp[r] != i + 1:
                stamp[r] = i + 1
                roots[n_cur] = r
                n_cur += 1
        for j in range(a, b):
            r = _root(parent, j)
            if stamp[r] != i + 1:
                stamp[r] = i + 1
                roots[n_cur] = r
                n_cur += 1
        roots = roots[:n_cur]
        keys = np.empty(n_cur, np.int32)
        for q in range(n_cur):
            keys[q] = first[roots[q]]
        roots = roots[np.argsort(keys)]
        for q in range(n_cur):
            slot[roots[q]] = q
        # Children of each component, in the previous labelling's order.
        n_kids = np.zeros(n_cur + 1, np.int32)
        for k in range(n_prev):
            n_kids[slot[kid_cur[k]] + 1] += 1
        kid_start = np.cumsum(n_kids)
        kids = np.empty(n_prev, np.int32)
        put = kid_start[:n_cur].copy()
        for k in range(n_prev):
            q = slot[kid_cur[k]]
            kids[put[q]] = k
            put[q] += 1
        cur_peak = np.empty(n_cur)
        cur_split = np.zeros(n_cur, np.bool_)
        for q in range(n_cur):
            k0, k1 = kid_start[q], kid_start[q + 1]
            if k0 == k1:
                cur_peak[q] = peak[roots[q]]
                continue
            n_strong = 0
            n_split_weak = 0
            split = False
            best = -np.inf
            for kk in range(k0, k1):
                k = kids[kk]
                strong = t < ratio * prev_peak[k]
                if strong:
                    n_strong += 1
                elif prev_split[k]:
                    n_split_weak += 1
                split = split or prev_split[k]
                best = max(best, prev_peak[k])
            if n_strong + n_split_weak >= 2:
                for kk in range(k0, k1):
                    k = kids[kk]
                    if t < ratio * prev_peak[k] and not prev_split[k]:
                        # Freeze the child as it was at the previous level: its cells,
                        # reached by a flood over the cells of the previous levels.
                        n_mark += 1
                        _freeze(
                            prev_roots[k], i, n_mark, cells, pos, lev, markers, stack, nbuf, h, w
                        )
                split = True
            cur_peak[q] = best
            cur_split[q] = split
        prev_roots, prev_peak, prev_split = roots, cur_peak, cur_split
    # Components of the lowest level never split: one marker each, on their unmarked cells.
    final = np.zeros(m, np.int32)
    for q in range(prev_roots.shape[0]):
        if not prev_split[q]:
            n_mark += 1
            final[prev_roots[q]] = n_mark
    for j in range(m):
        r = _root(parent, j)
        if final[r] > 0 and markers[j] == 0:
            markers[j] = final[r]
    return cells, markers


@numba.njit(cache=True)
def reach_box(dt, min_peak):
    """The maximum of ``dt`` and the bounding rows and columns ``(r0, r1, c0, c1)``
    (half-open) of its cells ``>= min_peak`` (empty: ``r1 <= r0``), in one pass.

    ``min_peak`` has the type of ``dt`` (the comparison NumPy makes of a float32 map with a
    Python float is in float32)."""
    h, w = dt.shape
    top = dt[0, 0]
    r0, r1, c0, c1 = h, 0, w, 0
    for i in range(h):
        for j in range(w):
            v = dt[i, j]
            top = max(top, v)
            if v >= min_peak:
                r0 = min(r0, i)
                r1 = max(r1, i + 1)
                c0 = min(c0, j)
                c1 = max(c1, j + 1)
    return np.float64(top), r0, r1, c0, c1


def tree_markers(dt, levels, ratio):
    """Markers of the split analysis on ``dt`` over the descending ``levels``.

    Parameters
    ----------
    dt : ndarray, shape (h, w), float32
        Distance transform (inscribed radius per cell).
    levels : ndarray, shape (L,)
        Descending levels; the last is the lowest one looked at.
    ratio : float
        Split ratio (see :func:`perception._segment._split_markers`).

    Returns
    -------
    markers : ndarray, shape (h, w), int32
    """
    dt = np.ascontiguousarray(dt, dtype=np.float32)
    cells, mk = _tree_kernel(dt, np.ascontiguousarray(levels, dtype=np.float64), float(ratio))
    out = np.zeros(dt.size, np.int32)
    out[cells] = mk
    return out.reshape(dt.shape)
