"""Segmentation of the height map into objects with OpenCV.

Blobs are the connected components of the occupied cells after a closing (sized from the point
spacing, to fill the sampling holes) and an opening (to remove specks). Objects that touch are
split in two ways:

* height discontinuities: cells whose 3x3 neighbourhood spans more than ``height_jump`` are cut
  out of the blob before the distance transform, so two touching objects of different heights
  fall apart even when their contact is long;
* necks: in the component tree of the distance transform (inscribed radius), two parts are
  kept apart when the neck where they meet is narrower than ``split_ratio`` times the smaller
  part's inscribed radius (touching convex objects); each part seeds a marker and OpenCV's
  watershed on the height map grows the markers over the blob.

Cut-out cells are finally given to the nearest region. Segments and blobs smaller than
``min_blob_area`` are dropped and counted.

One segment per object (:func:`merge_fragments`): the splits above also cut *one* real object
(a duck's head from its body, a teddy's limbs, a blob's lobes) where its surface narrows. Two
segments are fragments of one object, and merged, when they share a border of at least
:data:`MERGE_MIN_BORDER` cells across which the height is continuous (median step at most the
height-jump threshold: one surface, not a step between two objects) and together they are no
larger than one shelf object (the longer side of their minimum-area rectangle at most
:data:`MERGE_MAX_EXTENT`): two touching objects side by side make a larger blob and stay apart
(e.g. two cylinders in contact: that contact is indistinguishable from a waist in one object,
and keeping the pair apart is never less safe, since each part is an obstacle). Objects
touching a shelf wall are kept apart from the wall by the region of interest (only points above
the interior are object points, :class:`perception.PerceptionParams`), not by the segmentation.
Object points in cells near, but outside, a segment (the specks the opening trims, and small
pieces such as a mug's handle that fall apart from the body) are given to the nearest segment
within :data:`ATTACH_REACH` (:func:`attach_map`), so an object's every visible point is in its
obstacle.
"""

from __future__ import annotations

import cv2
import numpy as np

from perception import _segment_kernels as _k
from perception._heightmap import percentile_linear

__all__ = ["segment_heightmap", "merge_fragments", "attach_map"]

_LEVEL_FACTOR = 0.85
_JUMP_SIGMAS = 2.5
MERGE_MIN_BORDER = 3
# The largest object the shelf holds is 10 cm across (robots.generate_scene), plus 1 cm.
MERGE_MAX_EXTENT = 0.11
# Reach (m) within which object points outside every segment join the nearest one: the gap
# between a mug's body and the visible arc of its handle is up to about 8 mm.
ATTACH_REACH = 0.010


_DISKS = {}


def _disk(r):
    """The elliptic structuring element of radius ``r`` (at least 1), made once (read-only)."""
    r = max(int(r), 1)
    disk = _DISKS.get(r)
    if disk is None:
        disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        disk.setflags(write=False)
        _DISKS[r] = disk
    return disk


def _u8(mask):
    """A boolean image as the 0/1 ``uint8`` image OpenCV takes: a view, not a copy."""
    return np.ascontiguousarray(mask).view(np.uint8)


def _member_lut(ids, n):
    """Boolean table over labels ``0..n-1``, True at ``ids``: ``lut[labels]`` is
    ``np.isin(labels, ids)`` for label images, by one gather instead of a set search."""
    lut = np.zeros(max(int(n), 1), bool)
    lut[ids] = True
    return lut


def _ladder(dt, min_peak):
    """The crop of ``dt`` that reaches ``min_peak`` (a pair of slices) and the descending
    geometric ladder of levels from its top down to ``min_peak``; None if nothing reaches it."""
    if dt.size == 0:
        return None
    # The distance transform is float32 (a float64 field would compare in float64).
    dt = np.ascontiguousarray(dt)
    top, r0, r1, c0, c1 = _k.reach_box(dt, dt.dtype.type(min_peak))
    if top < min_peak or r1 <= r0:
        return None
    crop = (slice(r0, r1), slice(c0, c1))
    n_lev = int(np.floor(np.log(min_peak / top) / np.log(_LEVEL_FACTOR))) + 1
    levels = top * _LEVEL_FACTOR ** np.arange(1, n_lev + 1)
    levels = levels[levels >= min_peak]
    if levels.size == 0 or levels[-1] > min_peak:
        levels = np.append(levels, min_peak)
    return crop, levels


def _split_markers(dt, ratio, min_peak):
    """Seed markers from the component tree of the distance transform's upper level sets.

    Level sets ``{dt >= t}`` are followed from the top down on a geometric ladder of levels
    (factor 0.85). When components meet at level ``t``, those whose peak (inscribed radius) is
    above ``t / ratio`` are distinct objects: each is frozen as a marker. Components whose
    peaks are close to the meeting level (ridge wiggles, rounded corners) are absorbed.

    The tree is grown by a compiled union-find (:func:`perception._segment_kernels.tree_markers`).

    Returns
    -------
    markers : ndarray, shape dt.shape, int32
        0 unmarked, 1..M markers.
    """
    full = np.zeros(dt.shape, np.int32)
    ladder = _ladder(dt, min_peak)
    if ladder is not None:
        crop, levels = ladder
        full[crop] = _k.tree_markers(dt[crop], levels, ratio)
    return full


def _split_top_faces(regions, hfill, valid, min_cells, band):
    """Split segments whose top band falls apart into several large faces.

    Two touching objects of nearly the same height (within ``band``) show no height step and
    may show no neck either; their tops are still two separate faces when there is any gap
    between them. Each large face becomes a segment and the segment's other cells go to the
    nearest face; otherwise the fit, which keeps one top face, would drop an object.

    Returns
    -------
    regions : ndarray
        ``regions`` itself when nothing was split.
    faces : dict
        Segment -> ``(box, h_top, face_labels, stats)`` of the segments looked at and not
        split: the fit's top-face analysis of that segment, already done (same band).
    sizes : ndarray or None
        Cell count per label of the returned map (None when something was split).
    """
    out = None  # copied on the first split
    faces = {}
    n_reg = int(regions.max())
    next_id = n_reg + 1
    sizes, boxes = _k.label_boxes(np.ascontiguousarray(regions), n_reg)
    for k in range(1, len(sizes)):
        r0, r1, c0, c1 = boxes[k].tolist()
        if r1 == 0 or sizes[k] < 2 * min_cells:
            continue
        box = (slice(r0, r1), slice(c0, c1))
        reg = regions[r0:r1, c0:c1] == k
        h = hfill[r0:r1, c0:c1]
        known = reg & valid[r0:r1, c0:c1]
        if not known.any():
            continue
        h_top = percentile_linear(h[known], 95)
        face = _u8(reg & (h >= h_top - band))
        n, lab, stats, _ = cv2.connectedComponentsWithStats(face, connectivity=8)
        big = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_cells) + 1
        if big.size < 2:
            faces[k] = (box, h_top, lab, stats)
            continue
        seeds = np.where(_member_lut(big, n)[lab], lab, 0)
        _, near = cv2.distanceTransformWithLabels(
            _u8(seeds == 0), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
        )
        lut = np.zeros(int(near.max()) + 1, np.int64)
        lut[near[seeds > 0]] = seeds[seeds > 0]
        part = lut[near]
        if out is None:
            out = regions.copy()
        crop = out[r0:r1, c0:c1]
        for j, b in enumerate(big):
            crop[reg & (part == b)] = k if j == 0 else next_id
            next_id += j > 0
    return (regions, faces, sizes) if out is None else (out, faces, None)


def segment_heightmap(hm, params, spacing_cells=1.0, noise_sigma=0.0):
    """Label the objects of a height map.

    Parameters
    ----------
    hm : HeightMap
    params : PerceptionParams
    spacing_cells : float
        Typical distance between neighbouring object points, in cells (sets the closing).
    noise_sigma : float
        Height noise of the shelf points (m); the height-jump threshold is at least 6 sigma.

    Returns
    -------
    labels : ndarray, shape hm.shape, int32
        0 background, 1..K objects.
    height : ndarray, shape hm.shape, float32
        Heights with the closed holes filled (0 outside objects).
    n_dropped : int
        Blobs and segments dropped as too small.
    """
    labels, hfill, n_dropped, _faces = _segment_objects(hm, params, spacing_cells, noise_sigma)
    return labels, hfill, n_dropped


def _segment_objects(hm, params, spacing_cells=1.0, noise_sigma=0.0):
    """:func:`_segment_faces`, then :func:`merge_fragments` (one segment per object)."""
    labels, hfill, n_dropped, faces = _segment_faces(hm, params, spacing_cells, noise_sigma)
    jump_thr = max(params.height_jump, _JUMP_SIGMAS * noise_sigma)
    labels, faces, _n = merge_fragments(labels, hfill, jump_thr, faces, hm.resolution)
    return labels, hfill, n_dropped, faces


def merge_fragments(labels, hfill, jump_thr, faces=None, resolution=0.001):
    """Merge the fragments of one object (see the module docstring).

    Parameters
    ----------
    labels : ndarray, shape (h, w), int32
        Segments 1..K.
    hfill : ndarray, shape (h, w)
        Heights (hole-filled).
    jump_thr : float
        Height step (m) that separates two objects.
    faces : dict, optional
        Segment -> top-face analysis (:func:`_segment_faces`); merged segments lose theirs.
    resolution : float
        Cell size (m).

    Returns
    -------
    labels : ndarray, int32
        Segments 1..K' (``labels`` itself when nothing merged).
    faces : dict
    n_merged : int
    """
    faces = {} if faces is None else faces
    n = int(labels.max())
    if n < 2:
        return labels, faces, 0
    keys, steps = [], []
    for a, b, ha, hb in (
        (labels[:, :-1], labels[:, 1:], hfill[:, :-1], hfill[:, 1:]),
        (labels[:-1], labels[1:], hfill[:-1], hfill[1:]),
    ):
        m = (a > 0) & (b > 0) & (a != b)
        if m.any():
            lo, hi = np.minimum(a[m], b[m]).astype(np.int64), np.maximum(a[m], b[m])
            keys.append(lo * (n + 1) + hi)
            steps.append(np.abs(ha[m].astype(float) - hb[m]))
    if not keys:
        return labels, faces, 0
    keys, steps = np.concatenate(keys), np.concatenate(steps)
    order = np.lexsort((steps, keys))
    keys, steps = keys[order], steps[order]
    uk, first, count = np.unique(keys, return_index=True, return_counts=True)
    median = steps[first + count // 2]  # steps sorted within each key
    area = np.bincount(labels.ravel(), minlength=n + 1)
    lo, hi = uk // (n + 1), uk % (n + 1)
    ok = (count >= MERGE_MIN_BORDER) & (median <= jump_thr)
    if not ok.any():
        return labels, faces, 0
    # Hull of each segment's cells (rows, cols as float32 points), for the extent test.
    rc = np.argwhere(labels > 0)
    lab = labels[rc[:, 0], rc[:, 1]]
    order = np.argsort(lab, kind="stable")
    rc, lab = rc[order].astype(np.float32), lab[order]
    cuts = np.searchsorted(lab, np.arange(n + 2))
    hulls = {}

    def hull(k):
        if k not in hulls:
            hulls[k] = cv2.convexHull(rc[cuts[k] : cuts[k + 1]]).reshape(-1, 2)
        return hulls[k]

    max_cells = MERGE_MAX_EXTENT / resolution
    parent = np.arange(n + 1)
    members = {}

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    # Longest borders first; a fragment joins the larger segment's set while the set stays
    # the size of one object.
    for j in np.flatnonzero(ok)[np.argsort(-count[ok], kind="stable")].tolist():
        ra, rb = root(int(lo[j])), root(int(hi[j]))
        if ra == rb:
            continue
        pts = np.concatenate([hull(k) for k in members.get(ra, [ra]) + members.get(rb, [rb])])
        (_c, (w, h), _a) = cv2.minAreaRect(pts)
        if max(w, h) + 1.0 > max_cells:  # +1: the cells' own extent
            continue
        big, sm = (ra, rb) if area[ra] >= area[rb] else (rb, ra)
        parent[sm] = big
        members[big] = members.get(big, [big]) + members.pop(sm, [sm])
    roots = np.array([root(i) for i in range(n + 1)])
    merged = np.flatnonzero(roots != np.arange(n + 1))
    keep = np.flatnonzero((roots == np.arange(n + 1)) & (np.arange(n + 1) > 0))
    new = np.zeros(n + 1, np.int32)
    new[keep] = np.arange(1, keep.size + 1, dtype=np.int32)
    lut = new[roots]
    touched = set(roots[merged].tolist())
    faces = {
        int(new[k]): f
        for k, f in faces.items()
        if k not in touched and new[k] > 0 and roots[k] == k
    }
    return lut[labels], faces, int(merged.size)


def attach_map(labels, reach_cells):
    """Labels grown into the background by up to ``reach_cells`` (nearest segment), float32.

    The map perceive looks object points up in (:func:`perception._heightmap.cell_labels`):
    points within the reach of a segment belong to it.
    """
    inside = labels > 0
    if not inside.any():
        return labels.astype(np.float32)
    dist, near = cv2.distanceTransformWithLabels(
        _u8(~inside), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    lut = np.zeros(int(near.max()) + 1, np.float32)
    lut[near[inside]] = labels[inside]
    return np.where(dist <= reach_cells, lut[near], 0.0).astype(np.float32)


def _segment_faces(hm, params, spacing_cells=1.0, noise_sigma=0.0):
    """:func:`segment_heightmap`, also returning the top faces its split analysis found
    (final segment -> ``(box, h_top, face_labels, stats)``, see :func:`_split_top_faces`).

    Between the OpenCV filters, the steps run as compiled kernels
    (:mod:`perception._segment_kernels`): the hole and blob labellings by runs, the jump cut
    with its components, the nearest-region fill by the chamfer passes of
    ``cv2.distanceTransformWithLabels`` and the top-face analysis.
    """
    res = hm.resolution
    valid, h0 = _k.heights_in(np.ascontiguousarray(hm.height))
    r_close = int(min(max(np.ceil(spacing_cells), 1), 6))  # np.clip, without its overhead
    kc = _disk(r_close)
    mask = cv2.morphologyEx(_u8(valid), cv2.MORPH_CLOSE, kc)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _disk(1))
    # Small holes inside a blob are missing data (noise, removed outliers), not free space:
    # left open they ring themselves with false height jumps. Holes as large as a blob can
    # be real gaps enclosed by several objects and stay.
    min_cells = params.min_blob_area / res**2
    _k.fill_small_holes(mask, min_cells)
    # Heights for the filled holes, grown in from their rims (a hole of the allowed area is at
    # most 7 cells deep at 1 mm); a 0 there would read as a deep pit ringed by height jumps.
    hfill = _k.hole_heights(valid, h0, cv2.morphologyEx(h0, cv2.MORPH_CLOSE, kc), mask)
    n_dropped, n_left = _k.drop_small_blobs(mask, min_cells)
    if not n_left:
        return np.zeros(mask.shape, np.int32), hfill, n_dropped, {}
    # Height jumps: local max - local min within the blob (a 5x5 median first: single noisy
    # cells must not cut holes into a flat top). The median leaves about a quarter of the
    # per-cell noise (measured: 99.9 % of the 3x3 ranges on flat tops below 3.6 mm at
    # sigma = 2 mm), so 2.5 sigma still clears it; 6 sigma (12 mm) merged touching objects
    # with an 8.8 mm step. Steps between touching objects lie inside the blob and run in
    # lines; the ring of side points along a blob's rim and lone noisy cells are neither, and
    # would only thin the blob (making false necks): jumps are kept away from the rim and in
    # components of 4+ cells.
    hmed = cv2.medianBlur(hfill, 5)
    inside = mask.view(bool)
    jump_thr = max(params.height_jump, _JUMP_SIGMAS * noise_sigma)
    rim = cv2.erode(mask, _disk(2))
    core, _n_jump = _k.jump_core_fused(hmed, mask, np.float32(jump_thr), rim, 4)
    dt = cv2.distanceTransform(core, cv2.DIST_L2, 5)
    markers = _split_markers(dt, params.split_ratio, params.min_core_radius / res)
    n_mark = int(markers.max())
    if n_mark == 0:
        lab = cv2.connectedComponents(core, connectivity=8)[1]
        n_mark = int(lab.max())  # every component is a region
    else:
        # OpenCV's watershed floods by the colour difference between neighbours: on the height
        # map that puts borders on height steps, and on a flat top it is a geodesic split.
        hmax_all = max(float(hfill.max()), 1e-6)
        img, wm = _k.watershed_inputs(hfill, hmax_all, markers, inside, n_mark + 1)
        lab = cv2.watershed(img, wm)
    # Every remaining blob cell (jumps, watershed lines, thin parts) takes the nearest region.
    regions = _nearest_regions(lab, n_mark, inside)
    regions, faces, all_counts = _top_faces_fast(
        regions, hfill, valid, min_cells, max(params.top_band, 6 * noise_sigma)
    )
    lut, n_small, faces = _relabelling(regions, faces, all_counts, min_cells)
    return _k.relabel(regions, lut), hfill, n_dropped + n_small, faces


_REACH = 4  # cells: the free cells' neighbourhood the nearest-region fill looks at first


def _nearest_regions(lab, n_mark, inside):
    """Regions grown over the free blob cells: :func:`perception._segment_kernels.nearest_regions`
    (OpenCV's nearest-zero labelling), on the free cells' neighbourhood when that is provably
    enough (:func:`perception._segment_kernels.nearest_regions_near`), else on the whole map."""
    free, n_free, any_region, regions, free_idx = _k.free_cells(lab, n_mark, inside)
    if not (n_free and any_region):
        return regions
    side = 2 * _REACH + 1
    near_free = cv2.dilate(free, np.ones((side, side), np.uint8))
    if _k.nearest_regions_near(lab, n_mark, regions, free_idx, near_free, _REACH):
        return regions
    return _k.nearest_regions(lab, n_mark, inside)


def _top_faces_fast(regions, hfill, valid, min_cells, band):
    """:func:`_split_top_faces` by the compiled :func:`perception._segment_kernels.top_faces`;
    when a segment splits, :func:`_split_top_faces` itself."""
    sizes, boxes = _k.label_boxes(regions, int(regions.max()))
    status, h_top, lab_buf, lab_off, stats_buf, st_off = _k.top_faces(
        regions, hfill, valid, sizes, boxes, float(min_cells), float(band)
    )
    if (status == 2).any():
        return _split_top_faces(regions, hfill, valid, min_cells, band)
    faces = {}
    for k in np.flatnonzero(status == 1).tolist():
        r0, r1, c0, c1 = boxes[k].tolist()
        lab = lab_buf[lab_off[k] : lab_off[k + 1]].reshape(r1 - r0, c1 - c0)
        box = (slice(r0, r1, None), slice(c0, c1, None))
        faces[k] = (box, float(h_top[k]), lab, stats_buf[st_off[k] : st_off[k + 1]])
    return regions, faces, sizes


def _relabelling(regions, faces, all_counts, min_cells):
    """The look-up table that relabels the segments 1..K, dropping those below
    ``min_cells``; the number dropped; the faces under their new labels.

    ``all_counts``: cells per label of ``regions`` when known (else counted here).
    """
    # Label counts by bincount (np.unique sorts every labelled cell).
    if all_counts is None:
        all_counts = np.bincount(regions.ravel())
    ids = np.flatnonzero(all_counts)
    ids = ids[ids > 0]
    counts = all_counts[ids]
    keep = ids[counts >= min_cells]
    lut = np.zeros(all_counts.size, np.int32)  # the counts run to the largest label
    lut[keep] = np.arange(1, keep.size + 1, dtype=np.int32)
    faces = {int(lut[k]): f for k, f in faces.items() if lut[k] > 0}
    return lut, int(np.sum(counts < min_cells)), faces
