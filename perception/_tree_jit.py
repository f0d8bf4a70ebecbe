"""Compiled component tree of the distance transform's level sets (Numba union-find).

:func:`perception._segment._split_markers_levels` follows the upper level sets
``{dt >= t}`` down a ladder of levels with one connected-components labelling per level.
Here the same tree is grown in one pass: the cells are taken level by level and joined to
their active 8-neighbours in a union-find, so every cell is visited a bounded number of times
instead of once per level. At each level the components, their previous-level children, the
children's peaks and split flags, and the order of the markers follow the order of OpenCV's
labelling (a component is ordered by its first 2x2 block in raster order), so the markers
are those of the levelled version, number for number.

Numba compiles the kernel on first use and caches it next to this file.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["tree_markers", "reach_box"]


@numba.njit(cache=True, inline="always")
def _find(parent, x):
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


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
                rb = _find(parent, nb)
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
            r = _find(parent, prev_roots[k])
            kid_cur[k] = r
            if stamp[r] != i + 1:
                stamp[r] = i + 1
                roots[n_cur] = r
                n_cur += 1
        for j in range(a, b):
            r = _find(parent, j)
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
        r = _find(parent, j)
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
        Split ratio (see :func:`perception._segment._split_markers_levels`).

    Returns
    -------
    markers : ndarray, shape (h, w), int32
    """
    dt = np.ascontiguousarray(dt, dtype=np.float32)
    cells, mk = _tree_kernel(dt, np.ascontiguousarray(levels, dtype=np.float64), float(ratio))
    out = np.zeros(dt.size, np.int32)
    out[cells] = mk
    return out.reshape(dt.shape)
