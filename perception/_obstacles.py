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
   ``max(r_d (1 - sin alpha), min(BACK_PRIOR r_d, shadow))``, ``r_d`` its hull's half
   extent along ``d``: the first term is exact for a sphere (the band a round body hides
   behind its silhouette), the second is a stated prior that a low rounded object (a cup, a
   toy) may hide a protrusion (a handle) up to half its seen size, never beyond its shadow.
   The shadow is how far the camera rays grazing the object reach beyond it on the shelf:
   each observed point at height ``h`` hides the shelf up to ``D h / (cam_h - h)`` behind it
   (``D`` its horizontal distance from the camera), and the farthest of these ground points
   bounds what the object can hide of itself (at most ``h_top / tan alpha`` for a box, less
   for a body highest at its middle). Measured on ``benchmarks/bench_real_objects.py`` (24
   mesh scenes), against the box bound ``h_top / tan alpha`` alone: area overhead median
   1.70 -> 1.64, containment the same.
3. **Sampling bound.** The true outline lies at most one pixel footprint beyond the
   outermost observed point: the hull is grown by ``delta = rho / (f sin alpha)`` (range
   ``rho`` to the object, focal length ``f``: the footprint of a pixel along ``d``, the
   larger of its two sides), as the Minkowski sum with a polygon circumscribing the disk of
   that radius. Depth noise needs no term of its own: it scatters the outline points both
   ways, and the hull of a few dozen noisy edge points lies outside the true edge (measured:
   the prism-like objects of ``benchmarks/bench_real_objects.py`` stick out by 0-0.2 mm at
   sigma = 2 mm).
4. **Conservative fit.** The smallest candidate superellipse containing the grown hull
   (:func:`retrieval.geometry._enclose.enclose_arrays`; the top-face fit, scaled to contain it, is a
   candidate unless its quality is flagged). Where one superellipse is a poor model (its
   area exceeds :data:`SPLIT_RATIO` times the grown observed area, e.g. a mug with its
   handle, an L-shaped blob), the points are split in two by the line, across one of the
   principal axes, that gives the smallest total area, while the two parts together take
   at most :data:`SPLIT_GAIN` of the one superellipse's area; each part is an obstacle (two
   levels: at most :data:`MAX_PARTS`).

A segment whose top-face fit failed or is flagged (``shape_mismatch``, ``rms``,
``not_converged``, or no fit at all) is not passed on as that fit: its obstacles come from the
bounding candidates alone (the ``fallback`` reason of its quality).

Occlusion by a neighbour in front: the outline points the fit marked as on an occlusion edge
(:mod:`perception._edges`) are added again moved towards the camera by
:data:`OCCLUDED_PRIOR` times the seen half extent along ``d`` (a stated prior: at least a
third of an object's depth is seen); the part hidden behind the neighbour is then inside.

What no single view can bound: parts lower than the height threshold of the object points
(about 1 cm at 2 mm depth noise), and protrusions hidden behind or in front of an object
beyond these priors. A caller that covers the unseen shelf itself
(:func:`perception.unseen_obstacles`, as episodes do) turns both priors off
(``PerceptionParams.hidden_priors``): what an object hides of itself is unseen board, inside
that cover by construction, and the obstacle needs to hold only what was seen.
"""

from __future__ import annotations

import math

import numpy as np

from retrieval.errors import ValidationError
from retrieval.geometry._enclose import as_superellipse, enclose_arrays
from retrieval.geometry._enclose_kernels import convex_hull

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
    """Convex hull vertices (counter-clockwise) of points, shape (n, 2) -> (k, 2)."""
    return convex_hull(np.ascontiguousarray(points, float))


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


class _Obj:
    """Working data of one segment: points, camera geometry, bounds."""

    __slots__ = ("uv", "dir", "ext", "delta", "start", "parts", "area_obs")

    def __init__(self, uv, d, ext, delta, start, area_obs):
        uv = np.ascontiguousarray(uv, float)
        if uv.ndim != 2 or uv.shape[1] != 2 or len(uv) == 0 or not np.isfinite(uv).all():
            raise ValidationError("uv", f"shape {uv.shape}", "expected finite points (n>=1, 2)")
        if not (math.isfinite(ext) and ext >= 0 and math.isfinite(delta) and delta >= 0):
            raise ValidationError("ext, delta", (ext, delta), "expected finite and >= 0")
        self.uv = uv
        self.dir, self.ext, self.delta = d, ext, delta
        self.start, self.area_obs = start, area_obs
        self.parts = None


def _enclose_sets(objs, sets, coarse=False):
    """Enclosing superellipses of the grown hulls of point subsets.

    Parameters
    ----------
    objs : list of _Obj
    sets : list of (int, ndarray of int or None)
        Object index and the indices of its points in the subset (None: all of them).
    coarse : bool
        The coarse candidate family (for ranking splits).

    Returns
    -------
    out : ndarray, shape (S, 7)
        ``(a, b, eps, cx, cy, theta, area)`` per subset.
    perimeter : ndarray, shape (S,)
        Perimeter of each grown hull.
    """
    n = len(sets)
    pts, st, st_off = [], [], np.zeros(n + 1, np.int64)
    off = np.zeros(n + 1, np.int64)
    dirs, exts, deltas = np.empty((n, 2)), np.empty(n), np.empty(n)
    for j, (i, idx) in enumerate(sets):
        o = objs[i]
        p = o.uv if idx is None else o.uv[idx]
        pts.append(p)
        off[j + 1] = off[j] + len(p)
        dirs[j], exts[j], deltas[j] = o.dir, o.ext, o.delta
        # The top-face fit is a candidate for the whole segment only.
        if o.start is not None and len(p) == len(o.uv):
            sq = o.start
            st.append((sq.a, sq.b, sq.eps, sq.center[0], sq.center[1], sq.theta))
        st_off[j + 1] = len(st)
    return enclose_arrays(
        np.concatenate(pts),
        off,
        np.array(st, float).reshape(-1, 6),
        st_off,
        coarse=coarse,
        growth=(dirs, exts, deltas, _POLY),
    )


def _poor(area, area_obs, perimeter, delta):
    """Whether one superellipse (of ``area``) models a part poorly: its area against the
    observed area grown by ``delta`` (Steiner's formula with the grown hull's perimeter)."""
    need = area_obs + perimeter * delta + math.pi * delta * delta
    return area > SPLIT_RATIO * max(need, 1e-12)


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
        (Superellipse in the plane frame or None).
    area_cells : list of float
        Observed footprint area of each segment (m^2): its height-map cells.

    Returns
    -------
    list of list of Superellipse
        The parts of each segment (plane frame), each containing its points grown.
    """
    objs = [
        _Obj(o["uv"], o["dir"], o["ext"], o["delta"], o["start"], a)
        for o, a in zip(objs_in, area_cells, strict=True)
    ]
    if not objs:
        return []
    whole, per = _enclose_sets(objs, [(i, None) for i in range(len(objs))])
    # Work list of parts to examine: (object, point indices, result row, grown perimeter,
    # area_obs, depth).
    todo = []
    for i, o in enumerate(objs):
        o.parts = []
        todo.append((i, np.arange(len(o.uv)), whole[i], per[i], o.area_obs, 0))
    while todo:
        nxt, cand = [], []
        for i, idx, row, p, a_obs, depth in todo:
            o = objs[i]
            # Two levels of two-way splits: at most MAX_PARTS parts.
            if depth >= 2 or len(idx) < 16 or not _poor(row[6], a_obs, p, o.delta):
                o.parts.append(row)
                continue
            masks = _splits(o.uv[idx])
            ok = (masks.sum(1) >= 8) & ((~masks).sum(1) >= 8)
            sub = masks[:, ::SPLIT_STRIDE]  # the points the split is scored on
            ok &= (sub.sum(1) >= 3) & ((~sub).sum(1) >= 3)
            if not ok.any():
                o.parts.append(row)
                continue
            cand.append((i, idx, row, a_obs, depth, masks[ok]))
        if not cand:
            break
        # Which split: scored on every SPLIT_STRIDE-th point (a choice, not a bound); the
        # chosen parts are then enclosed on all their points.
        sets = []
        for i, idx, _row, _a, _d, masks in cand:
            sub = idx[::SPLIT_STRIDE]
            for m in masks[:, ::SPLIT_STRIDE]:
                sets.append((i, sub[m]))
                sets.append((i, sub[~m]))
        scored, _per = _enclose_sets(objs, sets, coarse=True)
        pair = scored[0::2, 6] + scored[1::2, 6]  # total area of each split
        k = 0
        chosen = []
        for i, idx, row, a_obs, depth, masks in cand:
            n = len(masks)
            j = int(np.argmin(pair[k : k + n]))
            best = pair[k + j]
            k += n
            if best > SPLIT_GAIN * row[6]:
                objs[i].parts.append(row)
                continue
            for side in (masks[j], ~masks[j]):
                # Observed area split in proportion to the points (the cells are not
                # split): enough for the poor-model test of the part.
                chosen.append((i, idx[side], a_obs * side.sum() / max(len(idx), 1), depth + 1))
        if chosen:
            rows, pers = _enclose_sets(objs, [(i, ix) for i, ix, _a, _d in chosen])
            for (i, ix, a, d), r, p in zip(chosen, rows, pers, strict=True):
                nxt.append((i, ix, r, p, a, d))
        todo = nxt
    return [[as_superellipse(r) for r in o.parts] for o in objs]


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
        # The object's own shadow, from its observed points: no farther than its top seen
        # from its centre (a box), often much less (a rounded body, highest at its middle).
        t_far = float(t.max()) + float(c @ d)
        shadow = min(shadow, _shadow_reach(uv, heights, cam_uv, cam_h, d, t_far))
        ext = max(r_d * (1.0 - sin_a), min(BACK_PRIOR * r_d, shadow))
    return d, ext, delta


def _shadow_reach(uv, heights, cam_uv, cam_h, d, t_far):
    """How far beyond ``t_far`` (along ``d``) the object's own shadow reaches on the shelf.

    Each observed point hides the shelf along its camera ray down to where the ray meets the
    shelf: ``D h / (cam_h - h)`` beyond it (``D`` its horizontal distance from the camera).
    The farthest of these ground points, along ``d``, bounds what the object can hide of
    itself; its highest point need not stand at its far edge (a rounded body).
    """
    rel = uv - cam_uv
    dist = np.sqrt(np.einsum("ij,ij->i", rel, rel))
    run = dist * heights / np.maximum(cam_h - heights, 1e-9)
    far = rel @ d + run * (rel @ d) / np.maximum(dist, 1e-12)
    return float(far.max() + cam_uv @ d - t_far)
