"""``perceive``: depth image to superellipse footprints in the world frame.

Stages (timed separately): back-projection, shelf plane, object-point filter (height threshold
and organized statistical outlier removal), height map, segmentation, per-object fit.

What is fitted is the *top face* of each object seen from above, as an outline in the shelf
plane: for the prisms on a shelf the top face is exactly the footprint, and unlike the side
walls it is seen without the horizontal smear of depth noise along oblique rays. The outline
points come from the depth image at sub-pixel precision (:mod:`perception._edges`): the
midpoint of each inside/outside pixel pair, or the outside pixel's own point where it lies on
the object's vertical side wall. Occluded sides: where the pixel outside the top face is
markedly closer to the camera, a neighbour in front hides that part of the object and the
edge is an occlusion edge, not the outline; its points get ``occluded_weight`` (0.05) and the
robust loss absorbs what the weights miss. Coverage counts only the reliable points, so a fit
that had to extrapolate over a hidden side is flagged (``coverage``), not passed on silently.
"""

from __future__ import annotations

import time
from dataclasses import replace

import cv2
import numpy as np

from perception._edges import (
    even_subsample,
    face_median,
    face_pixels,
    pixel_boxes,
    top_edge_points,
)
from perception._fit import canonical_params, fit_superellipses
from perception._heightmap import (
    _build_heightmap_cells,
    cell_labels,
    median_spacing,
    percentile_linear,
)
from perception._obstacles import _BAD_FIT, OCCLUDED_PRIOR, object_obstacles, obstacle_geometry
from perception._plane import _fit_shelf_plane
from perception._points import depth_to_points, object_points, scatter, validate_inputs
from perception._quality import _boundaries, _quality
from perception._segment import ATTACH_REACH, _segment_objects, _u8, attach_map
from perception._segment_kernels import label_boxes
from perception._types import (
    STATUS_NO_PLANE,
    STATUS_NOTHING_SEEN,
    STATUS_OK,
    FitQuality,
    FittedObject,
    PerceptionParams,
    PerceptionResult,
)
from perception._unseen import floor_coverage
from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse
from retrieval.geometry._enclose import enclose

__all__ = ["perceive", "fit_objects"]


def _canonical_world(sq_plane, plane):
    c = plane.to_world(np.array([sq_plane.center]), np.zeros(1))[0]
    a, b, th = canonical_params(sq_plane.a, sq_plane.b, sq_plane.theta + plane.yaw)
    return Superellipse(a, b, sq_plane.eps, (float(c[0]), float(c[1])), th)


def _top_face(reg, crop, hm, hfill, params, noise, known=None):
    """Top height and top-face mask (hole-filled, height-map crop) of one segment.

    ``reg`` is the segment's mask on the height-map crop ``crop`` (a pair of slices) that
    holds it with a margin of two cells. ``known``: the segmentation's analysis of the same
    top band, ``(box, h_top, face_labels, stats)`` on the segment's box (see
    :func:`perception._segment._split_top_faces`), used instead of repeating it.
    """
    band = max(params.top_band, 6.0 * noise)
    if known is None:
        hts = hfill[crop]
        valid_h = hts[reg & np.isfinite(hm.height[crop])]
        if valid_h.size == 0:
            valid_h = hts[reg]
        h_top = percentile_linear(valid_h, 95)
        top = _u8(reg & (hts >= h_top - band))
        n_cc, cc, stats, _ = cv2.connectedComponentsWithStats(top, connectivity=8)
        box = crop
    else:
        box, h_top, cc, stats = known
        n_cc = len(stats)
    if n_cc <= 1:
        return None
    big = cc == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    top = np.zeros(reg.shape, np.uint8)
    r, c = box[0].start - crop[0].start, box[1].start - crop[1].start
    top[r : r + big.shape[0], c : c + big.shape[1]] = big
    contours, _ = cv2.findContours(top, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros_like(top)
    cv2.drawContours(filled, contours, -1, 1, thickness=-1)
    return h_top, band, filled > 0, (crop[0].start, crop[1].start)


def _grown(sl, margin, size):
    """A pair of slices grown by ``margin`` cells, clipped to ``size`` (rows, cols)."""
    return tuple(
        slice(max(s.start - margin, 0), min(s.stop + margin, n))
        for s, n in zip(sl, size, strict=True)
    )


def _clean_member(high):
    """Top-face pixels without noise specks and holes (which would make false inner edges).

    ``high``: the candidate pixels, 0/1 ``uint8``; returns a boolean mask.
    """
    k = np.ones((3, 3), np.uint8)
    m = cv2.morphologyEx(high, cv2.MORPH_OPEN, k)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return high.view(bool)
    filled = np.zeros_like(m)
    cv2.drawContours(filled, [max(contours, key=cv2.contourArea)], -1, 1, thickness=-1)
    return filled.view(bool)


def _boxes_as_slices(boxes):
    """Rows ``(r0, r1, c0, c1)`` (``r0 < 0``: none) as pairs of slices or None."""
    return [None if r0 < 0 else (slice(r0, r1), slice(c0, c1)) for r0, r1, c0, c1 in boxes.tolist()]


def fit_objects(
    labels,
    hm,
    hfill,
    plane,
    depth,
    K,
    T,
    params,
    pixel_label,
    heights_img,
    noise=0.0,
    pixel_boxes=None,
    faces=None,
):
    """Fit every labelled segment.

    Parameters
    ----------
    labels : ndarray, shape hm.shape, int32
        Segmentation of the height map (0 background).
    hm : HeightMap
    hfill : ndarray, shape hm.shape
        Hole-filled heights.
    plane : PlaneModel
    depth : ndarray, shape (H, W)
        The validated depth image (NaN missing).
    K, T : ndarray
        Intrinsics and ``world_from_camera``.
    params : PerceptionParams
    pixel_label : ndarray, shape (H, W), int32
        Segment of each depth pixel (0 none).
    heights_img : ndarray, shape (H, W)
        Height above the plane of each valid pixel (NaN missing).
    noise : float
        Height noise of the shelf points (m).
    pixel_boxes : list, optional
        Bounding boxes (pairs of slices, or None) of the segments 1..K in ``pixel_label``,
        when already known.
    faces : dict, optional
        Top-face analyses the segmentation already made (segment -> see :func:`_top_face`).

    Returns
    -------
    list of tuple
        ``(label, sq, height, quality, contour_world, reliable)``; segments without a usable
        outline are left out.
    """
    n_lab = int(labels.max())
    if n_lab == 0:
        return []
    hh, ww = pixel_label.shape
    # Bounding boxes of every segment, in the height map and in the image, in one pass each.
    cell_boxes = label_boxes(np.ascontiguousarray(labels, np.int32), n_lab)[1].tolist()
    if pixel_boxes is None:
        flat = np.flatnonzero(pixel_label > 0)
        pixel_boxes = _label_boxes(flat, pixel_label.ravel()[flat], n_lab, ww)
    tol = max(0.004, 3.0 * noise)
    heights_img = np.asarray(heights_img, float)
    todo = []
    for k in range(1, n_lab + 1):
        cr0, cr1, cc0, cc1 = cell_boxes[k]
        if cr1 == 0 or pixel_boxes[k - 1] is None:  # absent label
            continue
        crop = _grown((slice(cr0, cr1), slice(cc0, cc1)), 2, labels.shape)
        known = None if faces is None else faces.get(k)
        top = _top_face(labels[crop] == k, crop, hm, hfill, params, noise, known)
        if top is None:
            continue
        h_top, band, top_mask, top_origin = top
        pr, pc = _grown(pixel_boxes[k - 1], 1, (hh, ww))
        r0, c0 = pr.start, pc.start
        own, high = face_pixels(
            pixel_label, heights_img, r0, pr.stop, c0, pc.stop, k, float(h_top - band)
        )
        member = _clean_member(high)
        uv, occluded = top_edge_points(member, own, (r0, c0), depth, heights_img, K, T, plane, tol)
        if len(uv) < 8:
            continue
        # The height map keeps the highest point per cell (biased up by noise): the object's
        # height is the median over its top-face pixels instead.
        h_face = face_median(member, own, heights_img, r0, c0)
        if np.isfinite(h_face):
            h_top = float(h_face)
        uv, w = even_subsample(
            uv, occluded, float(params.occluded_weight), int(params.max_fit_points)
        )
        todo.append((k, uv, w, h_top, top_mask, top_origin))
    fits = fit_superellipses(
        [t[1] for t in todo], [t[2] for t in todo], loss=params.fit_loss, f_scale=params.fit_scale
    )
    out = []
    bnds = _boundaries([fit.sq for fit in fits], 64)
    for (k, uv, w, h_top, top_mask, top_origin), fit, bnd in zip(todo, fits, bnds, strict=True):
        reliable = w >= 1.0
        quality = _quality(fit, uv, reliable, top_mask, top_origin, hm, params, noise, bnd)
        contour_world = plane.to_world(uv, np.zeros(len(uv)))[:, :2]
        out.append((k, _canonical_world(fit.sq, plane), h_top, quality, contour_world, reliable))
    return out


def _plane_points(xy, plane):
    """World ``xy`` points on the shelf plane, shape (n, 2), in the plane frame."""
    n = plane.normal
    xy = np.asarray(xy, float).reshape(-1, 2)
    z = -(n[0] * xy[:, 0] + n[1] * xy[:, 1] + plane.offset) / n[2]
    return plane.to_plane(np.c_[xy, z])


def _plane_sq(sq, plane):
    """A world-frame footprint (on the shelf plane) in the plane frame."""
    n = plane.normal
    x, y = sq.center
    z = -(n[0] * x + n[1] * y + plane.offset) / n[2]
    c = plane.to_plane(np.array([[x, y, z]]))[0]
    return Superellipse(sq.a, sq.b, sq.eps, (float(c[0]), float(c[1])), sq.theta - plane.yaw)


def _segment_obstacles(labels, fits, uv, heights, obj_label, plane, origin, f, params):
    """Obstacles of every segment with points (:mod:`perception._obstacles`).

    Returns
    -------
    seg_ids : ndarray of int
        The segments passed on, in label order.
    parts : list of list of Superellipse
        World-frame obstacles of each.
    fits_of : dict
        Segment -> ``(sq, height, quality, contour, reliable)``: its top-face fit, or for a
        segment without one (or whose fit is flagged) the fallback (bounding) obstacle.
    """
    n_lab = int(labels.max())
    counts = np.bincount(obj_label, minlength=n_lab + 1)
    order = np.argsort(obj_label, kind="stable")
    off = np.concatenate([[0], np.cumsum(counts)])
    cells = np.bincount(labels.ravel(), minlength=n_lab + 1) * params.resolution**2
    cam_uv = plane.to_plane(origin[None])[0]
    cam_h = float(plane.height(origin[None])[0])
    noise = plane.noise_sigma
    band = max(params.top_band, 6.0 * noise)
    fitted = {k: rest for k, *rest in fits}
    seg_ids, objs, areas = [], [], []
    for k in range(1, n_lab + 1):
        if counts[k] < 8:
            continue
        idx = order[off[k] : off[k + 1]]
        p, h = uv[idx], heights[idx]
        fit = fitted.get(k)
        h_top = fit[1] if fit is not None else float(np.percentile(h, 95))
        bad = fit is None or any(r in fit[2].reason.split(";") for r in _BAD_FIT)
        d, ext, delta = obstacle_geometry(p, h, cam_uv, cam_h, f, h_top, band)
        if not params.hidden_priors:
            ext = 0.0
        start = None if bad else _plane_sq(fit[0], plane)
        if params.hidden_priors and fit is not None and not fit[4].all():
            # Outline points on an occlusion edge: a neighbour in front hides the object there.
            # Its hidden part lies towards the camera, at most the seen half extent along the
            # view (OCCLUDED_PRIOR): the occluded outline points moved that far stand for it.
            occ = _plane_points(fit[3][~fit[4]], plane)
            t = (p - p.mean(axis=0)) @ d
            reach = OCCLUDED_PRIOR * 0.5 * float(t.max() - t.min())
            p = np.concatenate([p, occ - reach * d])
        seg_ids.append(k)
        objs.append({"uv": p, "dir": d, "ext": ext, "delta": delta, "start": start})
        areas.append(float(cells[k]))
    plane_parts = object_obstacles(objs, areas)
    parts = [[_canonical_world(s, plane) for s in ps] for ps in plane_parts]
    fits_of = {}
    for k, ps in zip(seg_ids, parts, strict=True):
        fit = fitted.get(k)
        if fit is None:
            pts = np.concatenate([s.sample_boundary(64) for s in ps])
            sq = enclose(pts) if len(ps) > 1 else ps[0]
            idx = order[off[k] : off[k + 1]]
            q = FitQuality(
                rms=float("nan"),
                coverage=0.0,
                flagged=True,
                reason="too_few_points;fallback",
                n_points=int(counts[k]),
            )
            h_top = float(np.percentile(heights[idx], 95))
            fits_of[k] = (sq, h_top, q, np.zeros((0, 2)), np.zeros(0, bool))
            continue
        sq, h_top, q, cw, rel = fit
        if any(r in q.reason.split(";") for r in _BAD_FIT):
            q = replace(q, flagged=True, reason=q.reason + ";fallback")
        fits_of[k] = (sq, h_top, q, cw, rel)
    return np.asarray(seg_ids, np.int64), parts, fits_of


def _label_boxes(flat, lab, n, width):
    """Bounding boxes (pairs of slices, or None) of labels 1..n of labelled pixels.

    ``flat`` holds flat pixel indices (row-major, ``width`` columns) and ``lab`` their labels
    (<= 0: none). Only the labelled pixels are visited: ``scipy.ndimage.find_objects`` on the
    full 640x480 label image cost 0.8 ms, for a few thousand object pixels.
    """
    if n == 0:
        return []
    return _boxes_as_slices(
        pixel_boxes(np.asarray(flat, np.int64), np.asarray(lab), int(n), int(width))
    )


def _object_mask(label_image, box, k):
    """``label_image == k`` compared on the label's bounding box only (a full-image compare
    per object cost more than the rest of the output)."""
    mask = np.zeros(label_image.shape, bool)
    if box is not None:
        mask[box] = label_image[box] == k
    return mask


def _empty(
    status, plane, n_dropped, timings, shape, n_points, message, hm=None, lab=None, coverage=None
):
    label_image = np.full(shape, -1, np.int32) if lab is None else lab
    return PerceptionResult(
        status=status,
        objects=(),
        plane=plane,
        n_dropped_blobs=int(n_dropped),
        timings=timings,
        label_image=label_image,
        heightmap=hm,
        n_points=int(n_points),
        message=message,
        coverage=coverage,
    )


def perceive(depth, intrinsics, camera_pose, *, params=None):
    """Superellipse footprints of the objects on a shelf, from one depth image.

    Parameters
    ----------
    depth : array-like, shape (H, W)
        Metric z-depth (float metres); NaN, +inf or 0 mark missing pixels.
    intrinsics : array-like, shape (3, 3)
        Pinhole camera matrix.
    camera_pose : array-like, shape (4, 4)
        ``world_from_camera``, OpenCV convention (x right, y down, z forward).
    params : PerceptionParams, optional

    Returns
    -------
    PerceptionResult
        ``status`` ``"ok"`` with the objects, ``"nothing_seen"`` for an empty shelf, or
        ``"no_plane"`` when no admissible shelf plane is in view.

    Raises
    ------
    retrieval.errors.ValidationError
        Bad input: wrong shape or dtype, negative depth, no valid pixel, bad camera matrices.
    """

    params = PerceptionParams() if params is None else params
    if not isinstance(params, PerceptionParams):
        raise ValidationError("params", type(params).__name__, "expected PerceptionParams")
    t_start = time.perf_counter()
    timings = {}
    depth, K, T = validate_inputs(depth, intrinsics, camera_pose)
    shape = depth.shape

    t = time.perf_counter()
    points, pixel = depth_to_points(depth, K, T)
    timings["backproject"] = time.perf_counter() - t

    t = time.perf_counter()
    origin = T[:3, 3]
    plane, heights = _fit_shelf_plane(points, origin, params, np.random.default_rng(params.seed))
    timings["plane"] = time.perf_counter() - t
    if plane is None:
        timings["total"] = time.perf_counter() - t_start
        return _empty(STATUS_NO_PLANE, None, 0, timings, shape, len(points), "no shelf plane")

    t = time.perf_counter()
    keep, heights, thr = object_points(points, pixel, shape, plane, K, origin, params, heights)
    coverage = None
    if params.roi is not None:
        coverage = floor_coverage(points, heights, params.roi, band=thr)
    label_image = np.full(shape[0] * shape[1], -1, np.int32)
    scatter(label_image, pixel, np.zeros((), np.int32))
    timings["filter"] = time.perf_counter() - t
    if keep.sum() < 8:
        timings["total"] = time.perf_counter() - t_start
        return _empty(
            STATUS_NOTHING_SEEN,
            plane,
            0,
            timings,
            shape,
            len(points),
            "no object points",
            lab=label_image.reshape(shape),
            coverage=coverage,
        )

    t = time.perf_counter()
    # Gathers by index: boolean indexing of the (n, 3) points cost 4x more.
    keep_idx = np.flatnonzero(keep)
    obj_pts = points.take(keep_idx, axis=0)
    uv = plane.to_plane(obj_pts)
    hm, cell = _build_heightmap_cells(uv, heights.take(keep_idx), params.resolution)
    # Point spacing on the top faces (range / f, over the cosine of incidence), in cells.
    f = 0.5 * (K[0, 0] + K[1, 1])
    spacing = median_spacing(obj_pts, origin, plane.normal, f) / params.resolution
    timings["heightmap"] = time.perf_counter() - t

    t = time.perf_counter()
    labels, hfill, n_dropped, faces = _segment_objects(hm, params, spacing, plane.noise_sigma)
    timings["segment"] = time.perf_counter() - t

    t = time.perf_counter()
    # The opening trims a few sparse boundary cells, and small pieces of an object (a mug's
    # handle) fall apart from it; their points still belong to the object next to them
    # (losing them would shrink its obstacle), so look labels up in a map grown into the
    # background by ATTACH_REACH (perception._segment).
    grown = attach_map(labels, max(2.0, ATTACH_REACH / params.resolution))
    obj_label = cell_labels(labels, grown, cell)
    pixel_label = np.zeros(shape[0] * shape[1], np.int32)
    obj_pixel = pixel.take(keep_idx)
    scatter(pixel_label, obj_pixel, obj_label)
    pixel_label = pixel_label.reshape(shape)
    heights_img = np.full(shape[0] * shape[1], np.nan)
    scatter(heights_img, pixel, heights)
    heights_img = heights_img.reshape(shape)
    boxes = _label_boxes(obj_pixel, obj_label, int(labels.max()), shape[1])
    fits = fit_objects(
        labels,
        hm,
        hfill,
        plane,
        depth,
        K,
        T,
        params,
        pixel_label,
        heights_img,
        plane.noise_sigma,
        boxes,
        faces,
    )
    timings["fit"] = time.perf_counter() - t

    t = time.perf_counter()
    seg_ids, parts, fits_of = _segment_obstacles(
        labels, fits, uv, heights.take(keep_idx), obj_label, plane, origin, f, params
    )
    new_id = np.zeros(int(labels.max()) + 1, np.int32)
    new_id[seg_ids] = np.arange(1, len(seg_ids) + 1, dtype=np.int32)
    label_image[obj_pixel] = new_id[obj_label]
    label_image = label_image.reshape(shape)
    objects = []
    for i, k in enumerate(seg_ids.tolist()):
        sq, h, q, cw, rel = fits_of[k]
        objects.append(
            FittedObject(
                sq=sq,
                height=h,
                quality=q,
                # Segment k is renumbered i + 1: same pixels, same box.
                mask=_object_mask(label_image, boxes[k - 1], i + 1),
                contour=cw,
                reliable=rel,
                parts=tuple(parts[i]),
            )
        )
    objects = tuple(objects)
    timings["obstacles"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_start
    status = STATUS_OK if objects else STATUS_NOTHING_SEEN
    return PerceptionResult(
        status=status,
        objects=objects,
        plane=plane,
        n_dropped_blobs=int(n_dropped),
        timings=timings,
        label_image=label_image,
        heightmap=hm,
        n_points=int(len(points)),
        message="" if objects else "no object large enough",
        coverage=coverage,
    )
