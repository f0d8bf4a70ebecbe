"""OpenCV's labellings of the segmentation, exactly, compiled (Numba): connected components
and the nearest-region labelling of a distance transform.

:func:`perception._segment._segment_faces` only looks up the results of several OpenCV calls
on the whole map; these kernels compute those results where they are needed, with OpenCV's
numbering, statistics and tie-breaking, each proven equal to the call it replaces in
``tests/test_segment_kernels.py``:

* ``fill_small_holes`` / ``drop_small_blobs``: the 4- and 8-connected labellings of the hole
  and blob steps (``cv2.connectedComponentsWithStats`` on the whole map, about 1 ms each) by
  runs of cells, a few thousand per map;
* ``nearest_regions`` / ``nearest_regions_near``: OpenCV's chamfer passes of
  ``cv2.distanceTransformWithLabels`` (the latter only near the free cells, when a bound
  proves that enough: 2.4 -> 1.3 ms with the look-ups);
* ``components8`` / ``top_faces``: the per-segment top-face labellings (OpenCV's numbering and
  stats) and percentiles (3.0 -> 1.7 ms).

The kernels call only functions of this module: a cached kernel is not recompiled when a
callee in another module changes. Compiled on first use and cached next to this file.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "fill_small_holes",
    "drop_small_blobs",
    "nearest_regions",
    "nearest_regions_near",
    "components8",
    "top_faces",
]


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
