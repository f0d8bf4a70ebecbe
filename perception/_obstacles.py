"""Obstacles for the planner that contain what was seen of each object, by construction.

The fitted top-face superellipse (:mod:`perception._fit`) is the best *estimate* of a prism's
footprint, but a least-squares fit leaves half its outline outside, and a real object (a mug,
a duck, a blob) is not a prism: its footprint is the projection of all of it, not of its top.
So the obstacles handed to the planner are built from every point of the segment (top and
sides, projected onto the shelf plane), in four steps:

1. **Observed set**: the convex hull of each part's points (a superellipse contains a point
   set exactly when it contains its hull).
2. **Unseen back.** The wrist camera looks down at elevation ``alpha`` (57-83 degrees over the
   shelf) from above the open front, so only the far side of an object (along the horizontal
   viewing direction ``d``) can hide part of its own footprint, and only inside its shadow:
   a hidden point lies behind a seen one by at most ``h_top / tan alpha``. A *prism* (its
   top face covers at least :data:`PRISM_COVER` of the hull of all its points, and the
   points well inside the top face, :data:`FILL_MARGIN`, are top points in at least
   :data:`PRISM_FILL`) at least :data:`LOW_OBJECT` tall shows its whole footprint as its top
   and gets no extension. Any other object is extended on its far half along ``d`` by
   ``max(r_d (1 - sin alpha), min(BACK_PRIOR r_d, h_top / tan alpha))``, ``r_d`` its hull's
   half extent along ``d``: the first term is exact for a sphere (the band a round body
   hides behind its silhouette), the second is a stated prior that a low object (a cup, a
   toy) may hide a protrusion (a handle) up to half its seen size, never beyond its shadow.
3. **Sampling bound.** The true outline lies at most one pixel footprint beyond the
   outermost observed point: the hull is grown by ``delta = rho / (f sin alpha)`` (range
   ``rho`` to the object, focal length ``f``: the footprint of a pixel along ``d``, the
   larger of its two sides), as the Minkowski sum with a polygon circumscribing the disk of
   that radius. Depth noise needs no term of its own: it scatters the outline points both
   ways, and the hull of a few dozen noisy edge points lies outside the true edge (measured:
   the prism-like objects of ``benchmarks/bench_real_objects.py`` stick out by 0-0.2 mm at
   sigma = 2 mm).
4. **Conservative fit.** The smallest candidate superellipse containing the grown hull
   (:func:`perception._enclose.enclose_batch`; the top-face fit, scaled to contain it, is a
   candidate unless its quality is flagged). Where one superellipse is a poor model (its
   area exceeds :data:`SPLIT_RATIO` times the grown observed area, e.g. a mug with its
   handle, an L-shaped blob), the points are split in two by the line, across one of the
   principal axes, that gives the smallest total area, while that saves at least
   :data:`SPLIT_GAIN`; each part is an obstacle (two levels: at most :data:`MAX_PARTS`).

A segment whose top-face fit failed or is flagged (``shape_mismatch``, ``rms``,
``not_converged``, or no fit at all) is not passed on as that fit: its obstacles come from the
bounding candidates alone (the ``fallback`` reason of its quality).

Occlusion by a neighbour in front: the outline points the fit marked as on an occlusion edge
(:mod:`perception._edges`) are added again moved towards the camera by
:data:`OCCLUDED_PRIOR` times the seen half extent along ``d`` (a stated prior: at least a
third of an object's depth is seen); the part hidden behind the neighbour is then inside.

What no single view can bound: parts lower than the height threshold of the object points
(about 1 cm at 2 mm depth noise), and protrusions hidden behind or in front of an object
beyond these priors.
"""

from __future__ import annotations

import math

import numpy as np

from perception._enclose import enclose_batch

__all__ = ["object_obstacles", "PRISM_COVER", "SPLIT_RATIO", "SPLIT_GAIN", "MAX_PARTS"]

PRISM_COVER = 0.9
PRISM_FILL = 0.85
FILL_MARGIN = 0.005
SPLIT_RATIO = 1.35
SPLIT_GAIN = 0.85
MAX_PARTS = 4
SPLIT_STRIDE = 4
LOW_OBJECT = 0.12
OCCLUDED_PRIOR = 1.0
BACK_PRIOR = 0.5
# Split positions tried along each principal axis (fractions of the points' extent).
_SPLIT_Q = np.array([0.2, 0.35, 0.5, 0.65, 0.8])
_N_POLY = 12  # sides of the polygon circumscribing the growth disk
_POLY = np.stack(
    [
        np.cos(np.arange(_N_POLY) * 2 * np.pi / _N_POLY),
        np.sin(np.arange(_N_POLY) * 2 * np.pi / _N_POLY),
    ],
    -1,
) / math.cos(math.pi / _N_POLY)
# Flags of the top-face fit that make it unusable as the obstacle's start.
_BAD_FIT = ("shape_mismatch", "rms", "not_converged")


def _hull(points):
    import cv2

    h = cv2.convexHull(np.ascontiguousarray(points, np.float32))
    return h.reshape(-1, 2).astype(float)


def _hull_area(h):
    if len(h) < 3:
        return 0.0
    x, y = h[:, 0], h[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _inside_convex(hull, pts, margin):
    """Points at least ``margin`` inside a convex polygon (counter-clockwise or clockwise)."""
    if len(hull) < 3:
        return np.zeros(len(pts), bool)
    e = np.roll(hull, -1, axis=0) - hull
    n = np.stack([e[:, 1], -e[:, 0]], -1) / np.maximum(np.linalg.norm(e, axis=1), 1e-12)[:, None]
    d = np.einsum("pk,ek->pe", pts, n) - np.einsum("ek,ek->e", hull, n)[None]
    # Orientation: the centroid has the sign of the inside.
    c = hull.mean(axis=0)
    sgn = np.sign(c @ n.T - np.einsum("ek,ek->e", hull, n))
    return np.all(d * sgn[None] >= margin, axis=1)


def _grown(hull, far_dir, ext, delta):
    """The hull extended on its far side by ``ext`` along ``far_dir`` and grown by
    ``delta`` (Minkowski sum with a circumscribing polygon), as hull vertices."""
    pts = hull
    if ext > 0:
        c = hull.mean(axis=0)
        far = hull[(hull - c) @ far_dir > 0]
        pts = np.concatenate([hull, far + ext * far_dir])
    pts = (pts[:, None, :] + delta * _POLY[None]).reshape(-1, 2)
    return _hull(pts)


class _Obj:
    """Working data of one segment: points, camera geometry, bounds."""

    __slots__ = ("uv", "dir", "ext", "delta", "start", "fallback", "parts", "area_obs")

    def __init__(self, uv, d, ext, delta, start, fallback, area_obs):
        self.uv, self.dir, self.ext, self.delta = uv, d, ext, delta
        self.start, self.fallback, self.area_obs = start, fallback, area_obs
        self.parts = None


def _enclose_sets(objs, sets, coarse=False):
    """Enclosing superellipses of point subsets ``sets``: (object index, point mask)."""
    grown = []
    starts = []
    for i, sel in sets:
        o = objs[i]
        g = _grown(_hull(o.uv[sel]), o.dir, o.ext, o.delta)
        grown.append(g)
        # The top-face fit is a candidate for the whole segment only.
        whole = sel is None or bool(sel.all())
        starts.append([o.start] if o.start is not None and whole else [])
    return enclose_batch(grown, starts, coarse=coarse), grown


def _poor(sq, area_obs, grown_hull, delta):
    """Whether one superellipse models a part poorly: its area against the observed area
    grown by ``delta`` (Steiner's formula with the hull's perimeter)."""
    per = float(np.sum(np.linalg.norm(np.diff(grown_hull, axis=0, append=grown_hull[:1]), axis=1)))
    need = area_obs + per * delta + math.pi * delta * delta
    return sq.area() > SPLIT_RATIO * max(need, 1e-12)


def _splits(uv):
    """Candidate two-way splits of a point set: boolean masks (k, n)."""
    c = uv.mean(axis=0)
    d = uv - c
    cov = d.T @ d
    w, v = np.linalg.eigh(cov)
    masks = []
    for axis in (v[:, 1], v[:, 0]):
        t = d @ axis
        # Positions spread over the extent (not the quantiles: a handle holds few points).
        for q in t.min() + (t.max() - t.min()) * _SPLIT_Q:
            masks.append(t <= q)
    return np.array(masks)


def object_obstacles(objs_in, area_cells):
    """Obstacles (plane frame) of every segment.

    Parameters
    ----------
    objs_in : list of dict
        Per segment: ``uv`` (n, 2) plane points; ``dir`` (2,) unit horizontal viewing
        direction; ``ext`` (m) far-side extension; ``delta`` (m) growth; ``start``
        (Superellipse in the plane frame or None); ``fallback`` (bool).
    area_cells : list of float
        Observed footprint area of each segment (m^2): its height-map cells.

    Returns
    -------
    list of list of Superellipse
        The parts of each segment (plane frame), each containing its points grown.
    """
    objs = [
        _Obj(o["uv"], o["dir"], o["ext"], o["delta"], o["start"], o["start"] is None, a)
        for o, a in zip(objs_in, area_cells, strict=True)
    ]
    if not objs:
        return []
    whole, grown = _enclose_sets(objs, [(i, None) for i in range(len(objs))])
    # Work list of parts to examine: (object, point mask, sq, grown hull, area_obs, depth).
    todo = []
    for i, (o, sq, g) in enumerate(zip(objs, whole, grown, strict=True)):
        o.parts = []
        todo.append((i, np.ones(len(o.uv), bool), sq, g, o.area_obs, 0))
    while todo:
        nxt, cand = [], []
        for i, sel, sq, g, a_obs, depth in todo:
            o = objs[i]
            # Two levels of two-way splits: at most MAX_PARTS parts.
            if depth >= 2 or sel.sum() < 16 or not _poor(sq, a_obs, g, o.delta):
                o.parts.append(sq)
                continue
            idx = np.flatnonzero(sel)
            masks = _splits(o.uv[idx])
            ok = (masks.sum(1) >= 8) & ((~masks).sum(1) >= 8)
            sub = masks[:, ::SPLIT_STRIDE]  # the points the split is scored on
            ok &= (sub.sum(1) >= 3) & ((~sub).sum(1) >= 3)
            if not ok.any():
                o.parts.append(sq)
                continue
            cand.append((i, sel, sq, g, a_obs, depth, idx, masks[ok]))
        if not cand:
            break
        # Which split: scored on every SPLIT_STRIDE-th point (a choice, not a bound); the
        # chosen parts are then enclosed on all their points.
        sets = []
        for i, _sel, _sq, _g, _a, _d, idx, masks in cand:
            sub = idx[::SPLIT_STRIDE]
            for m in masks[:, ::SPLIT_STRIDE]:
                for side in (m, ~m):
                    full = np.zeros(len(objs[i].uv), bool)
                    full[sub[side]] = True
                    sets.append((i, full))
        sqs, _gs = _enclose_sets(objs, sets, coarse=True)
        k = 0
        chosen = []
        for i, sel, sq, _g, a_obs, depth, idx, masks in cand:
            n = len(masks)
            areas = np.array([sqs[k + 2 * j].area() + sqs[k + 2 * j + 1].area() for j in range(n)])
            j = int(np.argmin(areas))
            k += 2 * n
            if areas[j] > SPLIT_GAIN * sq.area():
                objs[i].parts.append(sq)
                continue
            for side in (masks[j], ~masks[j]):
                full = np.zeros(len(objs[i].uv), bool)
                full[idx[side]] = True
                # Observed area split in proportion to the points (the cells are not
                # split): enough for the poor-model test of the part.
                chosen.append((i, full, a_obs * side.sum() / max(sel.sum(), 1), depth + 1))
        if chosen:
            part_sqs, part_gs = _enclose_sets(objs, [(i, m) for i, m, _a, _d in chosen])
            for (i, m, a, d), psq, pg in zip(chosen, part_sqs, part_gs, strict=True):
                nxt.append((i, m, psq, pg, a, d))
        todo = nxt
    return [o.parts for o in objs]


def obstacle_geometry(uv, heights, cam_uv, cam_h, f, h_top, band):
    """Far-side direction, extension and growth of one segment (see the module text).

    Parameters
    ----------
    uv : ndarray, shape (n, 2)
        The segment's points in the plane frame.
    heights : ndarray, shape (n,)
        Their heights above the plane.
    cam_uv : ndarray, shape (2,)
        The camera centre in the plane frame; ``cam_h`` its height above the plane.
    f : float
        Focal length (px).
    h_top : float
        The segment's top height; ``band`` the top-face band (m).

    Returns
    -------
    dir : ndarray, shape (2,)
    ext, delta : float
    """
    c = uv.mean(axis=0)
    d = c - cam_uv
    dist = float(np.hypot(*d))
    d = d / max(dist, 1e-9)
    h_mid = 0.5 * float(h_top)
    sin_a = (cam_h - h_mid) / math.hypot(cam_h - h_mid, dist)
    tan_a = (cam_h - h_mid) / max(dist, 1e-9)
    rho = math.hypot(cam_h - h_mid, dist)
    delta = rho / (f * max(sin_a, 0.2))
    hull_all = _hull(uv)
    top = heights >= h_top - band
    prism = False
    if top.sum() >= 3:
        hull_top = _hull(uv[top])
        cover = _hull_area(hull_top) / max(_hull_area(hull_all), 1e-12)
        # A prism's top face is filled: the points well inside its outline are top points
        # (a cup shows its lower inside there, a rounded body its lower flanks).
        # Every 4th point: the fraction is a statistic, the test is O(points x edges).
        inner = _inside_convex(hull_top, uv[::4], FILL_MARGIN)
        filled = float(top[::4][inner].mean()) if inner.sum() >= 8 else 1.0
        prism = cover >= PRISM_COVER and filled >= PRISM_FILL
    ext = 0.0
    if not prism or h_top < LOW_OBJECT:
        t = (hull_all - c) @ d
        r_d = 0.5 * float(t.max() - t.min())
        shadow = float(h_top) / max(tan_a, 1e-9)
        ext = max(r_d * (1.0 - sin_a), min(BACK_PRIOR * r_d, shadow))
    return d, ext, delta
