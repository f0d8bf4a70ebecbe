"""Internal helpers and compiled loops of the perception pipeline against brute-force
references written here (plain loops, full-image computations, per-level labellings)."""

import numpy as np
import pytest

from perception._edges import top_edge_points
from perception._pipeline import _label_boxes, _object_mask
from perception._quality import _boundaries, _boundary
from perception._types import PlaneModel
from retrieval.geometry import Superellipse
from tests._fixtures_perception import scene54_noisy_frames


def _shapes():
    rng = np.random.default_rng(3)
    return [
        Superellipse(
            float(rng.uniform(0.01, 0.06)),
            float(rng.uniform(0.005, 0.03)),
            float(eps),
            (float(rng.uniform(-0.3, 0.3)), float(rng.uniform(-0.3, 0.3))),
            float(rng.uniform(-np.pi, np.pi)),
        )
        for eps in (0.05, 0.1, 0.5, 1.0, 1.5, 1.9)
    ]


def test_batched_boundaries_equal_one_at_a_time():
    shapes = _shapes()
    batched = _boundaries(shapes, 64)
    assert len(batched) == len(shapes)
    for sq, pts in zip(shapes, batched, strict=True):
        assert pts.shape == (64, 2)
        np.testing.assert_allclose(pts, _boundary(sq, 64), rtol=0, atol=1e-15)
        np.testing.assert_allclose(pts, sq.sample_boundary(64), atol=2e-5)
    assert _boundaries([], 64) == []


def test_cropped_object_masks_equal_full_image_compare():
    from scipy.ndimage import find_objects

    rng = np.random.default_rng(0)
    lab = rng.integers(-1, 6, size=(60, 80)).astype(np.int32)
    lab[lab == 4] = 0  # label 4 absent: no box, empty mask
    flat = np.flatnonzero(lab >= 0)
    boxes = _label_boxes(flat, lab.ravel()[flat], 6, lab.shape[1])
    assert len(boxes) == 6 and boxes[3] is None
    assert [b for b in boxes if b is not None] == [
        b for b in find_objects(np.maximum(lab, 0), max_label=6) if b is not None
    ]
    for k in range(1, 7):
        np.testing.assert_array_equal(_object_mask(lab, boxes[k - 1], k), lab == k)
    assert _label_boxes(flat, lab.ravel()[flat], 0, lab.shape[1]) == []


def _down_camera():
    K = np.array([[500.0, 0.0, 20.0], [0.0, 500.0, 15.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down from z = 1
    T[2, 3] = 1.0
    plane = PlaneModel(
        normal=np.array([0.0, 0.0, 1.0]),
        offset=0.0,
        origin=np.zeros(3),
        e1=np.array([1.0, 0.0, 0.0]),
        e2=np.array([0.0, 1.0, 0.0]),
        n_inliers=0,
        noise_sigma=0.0,
        tilt_deg=0.0,
    )
    return K, T, plane


def _edge_pairs_brute_force(member, own_depth_ok, r0, c0, shape):
    """(inside, outside) pixel pairs by explicit loops: in the crop, outside the face, finite."""
    h, w = member.shape
    n = 0
    for i in range(h):
        for j in range(w):
            if not member[i, j]:
                continue
            for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
                ii, jj = i + dr, j + dc
                if 0 <= ii < h and 0 <= jj < w and not member[ii, jj] and own_depth_ok[ii, jj]:
                    n += 1
    return n


@pytest.mark.parametrize("offset", [(0, 0), (5, 7)])
def test_top_edge_pairs_match_brute_force_regression(offset):
    """The padded neighbour views must find exactly the pairs of the per-direction copies:
    neighbours beyond the crop or with missing depth give no pair."""
    K, T, plane = _down_camera()
    H, W = 30, 40
    rng = np.random.default_rng(1)
    heights = np.full((H, W), 0.0)
    depth = np.full((H, W), 1.0, np.float32)
    r0, c0 = offset
    h, w = 14, 18
    member = np.zeros((h, w), bool)
    member[2:11, 3:15] = True
    member[0, 5:9] = True  # touches the crop's border
    member[6, 8] = False  # a hole
    heights[r0 : r0 + h, c0 : c0 + w][member] = 0.05
    depth[r0 : r0 + h, c0 : c0 + w][member] = 0.95
    depth[rng.random((H, W)) < 0.1] = np.nan  # dropout
    depth[r0 : r0 + h, c0 : c0 + w][member] = 0.95  # the face itself stays valid
    own = member.copy()
    uv, occluded = top_edge_points(
        member, own, (r0, c0), depth, heights, K, T, plane, occlusion_tol=0.004
    )
    crop_ok = np.isfinite(depth[r0 : r0 + h, c0 : c0 + w])
    assert len(uv) == _edge_pairs_brute_force(member, crop_ok, r0, c0, (H, W))
    assert uv.shape[1] == 2 and np.all(np.isfinite(uv))
    # The outside pixels are the shelf, farther than the face: no occlusion edge.
    assert not occluded.any()


def _disc_fields(seed, n):
    """Distance transforms of random overlapping discs: touching objects with necks."""
    import cv2

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        img = np.zeros((120, 160), np.uint8)
        for _ in range(int(rng.integers(2, 9))):
            centre = (int(rng.integers(10, 150)), int(rng.integers(10, 110)))
            cv2.circle(img, centre, int(rng.integers(5, 30)), 1, -1)
        dt = cv2.distanceTransform(img, cv2.DIST_L2, 5)
        out.append((dt, float(rng.uniform(0.4, 0.8)), float(rng.uniform(2.0, 6.0))))
    return out


def test_compiled_component_tree_equals_levelled_labelling():
    """The union-find tree gives the per-level labelling's markers, number for number (the
    numbers order the segments); transposed and flipped fields change the scan order."""
    from perception._segment import _split_markers
    from tests._fixtures_perception import split_markers_by_levels

    n_split = 0
    for dt, ratio, min_peak in _disc_fields(0, 40):
        for field in (dt, np.ascontiguousarray(dt.T), np.ascontiguousarray(dt[::-1])):
            ref = split_markers_by_levels(field, ratio, min_peak)
            np.testing.assert_array_equal(_split_markers(field, ratio, min_peak), ref)
            n_split += ref.max() > 1
    assert n_split > 60  # most fields hold several objects
    flat = np.zeros((30, 30), np.float32)
    assert not _split_markers(flat, 0.6, 4.0).any()


def _neighbour_means_brute_force(p, pix, w, m):
    """Mean distance of each point to its ``m`` nearest 8-neighbour points, by loops over a
    pixel -> point table (inf with fewer than two neighbours)."""
    where = {int(q): i for i, q in enumerate(pix)}
    out = np.empty(len(p))
    for i, q in enumerate(pix.tolist()):
        r, c = divmod(q, w)
        d = sorted(
            float(np.linalg.norm(p[where[(r + dr) * w + c + dc]].astype(float) - p[i]))
            for dr in (-1, 0, 1)
            for dc in (-1, 0, 1)
            if (dr or dc) and 0 <= c + dc < w and (r + dr) * w + c + dc in where
        )[:m]
        out[i] = np.mean(d) if len(d) >= 2 else np.inf
    return out


def test_compiled_point_loops_equal_brute_force():
    """Back-projection and the outlier neighbour means, compiled, against the pinhole
    formula and plain loops (missing pixels, edges of the grid, isolated points)."""
    from perception._points import _NEIGHBOURS, _normalized_grid, depth_to_points, neighbour_means

    rng = np.random.default_rng(3)
    depth = rng.uniform(0.4, 0.9, (48, 64)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = np.nan
    K = np.array([[300.0, 0.5, 31.0], [0.0, 310.0, 23.5], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T[:3, 3] = (0.1, -0.2, 0.7)
    pts, pix = depth_to_points(depth, K, T)
    xn, yn = _normalized_grid(depth.shape, K)
    want_pix = np.flatnonzero(np.isfinite(depth))
    z = depth.ravel()[want_pix].astype(float)
    want = np.stack(
        [
            z * (T[i, 0] * xn[want_pix] + T[i, 1] * yn[want_pix] + T[i, 2]) + T[i, 3]
            for i in range(3)
        ],
        axis=1,
    )
    np.testing.assert_array_equal(pix, want_pix)
    np.testing.assert_array_equal(pts, want)

    h, w = depth.shape
    gw, gh = w + 2, h + 2
    rows, cols = np.divmod(pix, w)
    flat = (rows + 1) * gw + (cols + 1)
    p = (pts - T[:3, 3]).astype(np.float32)
    offsets = np.array([dr * gw + dc for dr, dc in _NEIGHBOURS], np.int64)
    for m in (1, 4, 8):
        got = neighbour_means(p, flat, gh * gw, offsets, m)
        ref = _neighbour_means_brute_force(p, pix, w, m)
        # float32 distances (micrometres at shelf range) against float64 ones.
        np.testing.assert_array_equal(np.isinf(got), np.isinf(ref))
        fin = np.isfinite(ref)
        np.testing.assert_allclose(got[fin], ref[fin], rtol=1e-5, atol=1e-9)
        # One neighbour is never enough (inf); with more, isolated points are inf.
        assert np.isinf(got).all() if m == 1 else np.isinf(got).any() and np.isfinite(got).any()


def _edge_points_brute_force(member, own, offset, depth, heights, K, T, plane, tol):
    """Outline points of a top face by a loop over its (inside, outside) 4-neighbour pairs:
    both pixels' rays met with the plane at the inside height, the midpoint; the outside
    pixel's own point where it is on the object's side wall; occluded where the outside
    pixel is closer by more than ``tol`` (and not on the wall)."""
    r0, c0 = offset
    h, w = member.shape
    o, n = T[:3, 3], plane.normal
    base = plane.offset + n @ o
    H, W = depth.shape

    def ray(r, c):
        yn = (r - K[1, 2]) / K[1, 1]
        xn = (c - K[0, 2] - K[0, 1] * yn) / K[0, 0]
        return T[:3, :3] @ np.array([xn, yn, 1.0])

    pts, occ = [], []
    for i in range(h):
        for j in range(w):
            if not member[i, j]:
                continue
            for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
                ii, jj = i + dr, j + dc
                ri, ci, ro, co = r0 + i, c0 + j, r0 + ii, c0 + jj
                if not (0 <= ro < H and 0 <= co < W) or not np.isfinite(depth[ro, co]):
                    continue
                if 0 <= ii < h and 0 <= jj < w and member[ii, jj]:
                    continue
                hp = float(heights[ri, ci])
                ends = []
                for r, c in ((ri, ci), (ro, co)):
                    v = ray(r, c)
                    ends.append(o + (hp - base) / (v @ n) * v)
                edge = 0.5 * (ends[0] + ends[1])
                wall = 0 <= ii < h and 0 <= jj < w and bool(own[ii, jj])
                if wall:
                    edge = o + float(depth[ro, co]) * ray(ro, co)
                pts.append(edge)
                occ.append(not wall and depth[ro, co] < depth[ri, ci] - np.float32(tol))
    if not pts:
        return np.zeros((0, 2)), np.zeros(0, bool)
    return plane.to_plane(np.array(pts)), np.array(occ)


def test_compiled_edge_pairs_equal_brute_force(monkeypatch):
    """The compiled outline pairs against a loop over the pixel pairs, on a cluttered frame
    with occlusions, side walls, noise and dropout (as sets: the order may differ)."""
    import perception._pipeline as pl
    from perception import perceive

    calls = []
    real = pl.top_edge_points
    monkeypatch.setattr(pl, "top_edge_points", lambda *a: (calls.append(a), real(*a))[1])
    depths, K, T, params = scene54_noisy_frames()
    perceive(depths[1], K, T, params=params)
    assert len(calls) >= 8
    n_occ = 0
    for args in calls[:8]:
        uv, occ = top_edge_points(*args)
        uv_ref, occ_ref = _edge_points_brute_force(*args)
        assert uv.shape == uv_ref.shape and len(uv) > 0
        a = np.lexsort((uv[:, 1], uv[:, 0]))
        b = np.lexsort((uv_ref[:, 1], uv_ref[:, 0]))
        np.testing.assert_allclose(uv[a], uv_ref[b], rtol=0, atol=1e-9)
        assert occ.sum() == occ_ref.sum()
        n_occ += int(occ.sum())
    assert n_occ > 0  # the frame has occlusion edges, so that branch is compared too


def test_compiled_footprint_raster_equals_cell_test():
    """The footprint cells the quality kernel counts (most decided by row ranges) against
    the plain cell test ``|u/a|^(2/eps) + |v/b|^(2/eps) <= 1`` at every cell centre, across
    exponents, aspects up to 5, angles and crop offsets."""
    from perception._quality import _footprint_counts

    rng = np.random.default_rng(11)
    u0, v0, res = -0.07, -0.05, 0.001
    for eps in (0.05, 0.1, 0.4, 1.0, 1.5, 1.9):
        for _ in range(4):
            b = float(rng.uniform(0.006, 0.03))
            sq = Superellipse(
                b * float(rng.uniform(1.0, 5.0)),
                b,
                eps,
                tuple(rng.uniform(-0.01, 0.01, 2)),
                float(rng.uniform(-np.pi, np.pi)),
            )
            orow, ocol = int(rng.integers(0, 20)), int(rng.integers(0, 20))
            mask = rng.random((120, 140)) < 0.6
            c, s_ = np.cos(sq.theta), np.sin(sq.theta)
            args = (u0, v0, res, *sq.center, c, s_, sq.a, sq.b, 2.0 / eps)
            n_in, inter = _footprint_counts(mask, 0, 120, 0, 140, orow, ocol, *args)
            u = u0 + (np.arange(140) + ocol + 0.5) * res - sq.center[0]
            v = v0 + (np.arange(120) + orow + 0.5) * res - sq.center[1]
            lu = np.abs(c * u[None, :] + s_ * v[:, None]) / sq.a
            lv = np.abs(c * v[:, None] - s_ * u[None, :]) / sq.b
            inside = lu ** (2.0 / eps) + lv ** (2.0 / eps) <= 1.0
            assert n_in == np.count_nonzero(inside) > 0
            assert inter == np.count_nonzero(inside & mask) > 0


def test_top_faces_reused_from_segmentation_equal_fresh_analysis(monkeypatch):
    """The fit reuses the segmentation's top-band analysis of unsplit segments: it must be
    the analysis the fit would have made (height, band and hole-filled face mask)."""
    import perception._pipeline as pl
    from perception import perceive
    from tests._fixtures_perception import cached_render

    real = pl._top_face
    n_known = 0

    def checked(reg, crop, hm, hfill, params, noise, known=None):
        nonlocal n_known
        got = real(reg, crop, hm, hfill, params, noise, known)
        fresh = real(reg, crop, hm, hfill, params, noise)
        if known is not None:
            n_known += 1
        assert (got is None) == (fresh is None)
        if got is not None:
            assert got[0] == fresh[0] and got[1] == fresh[1] and got[3] == fresh[3]
            np.testing.assert_array_equal(got[2], fresh[2])
        return got

    monkeypatch.setattr(pl, "_top_face", checked)
    depths, K, T, params = scene54_noisy_frames()
    for depth in depths:
        perceive(depth, K, T, params=params)
    from tests._fixtures_perception import K as K0
    from tests._fixtures_perception import T as T0

    for key in ("touching_same_height", "touching_box_cylinder", "aspect5"):
        perceive(cached_render(key), K0, T0)
    assert n_known >= 20


def test_compiled_segmentation_steps_equal_array_expressions():
    """The watershed inputs and the reach box of the split analysis against their array
    expressions, including NumPy's float32 arithmetic of float32 maps with Python floats."""
    import cv2

    from perception import _segment_kernels as kj

    rng = np.random.default_rng(8)
    for _ in range(6):
        h, w = int(rng.integers(20, 90)), int(rng.integers(20, 90))
        inside = rng.random((h, w)) < 0.7
        hmed = (rng.random((h, w)) * 0.05).astype(np.float32)
        markers = rng.integers(0, 5, (h, w)).astype(np.int32)
        scale = float(hmed.max()) * 1.0000001
        img, wm = kj.watershed_inputs(hmed, scale, markers, inside, 5)
        ref = np.clip(hmed / scale * 255.0, 0, 255).astype(np.uint8)
        np.testing.assert_array_equal(img, cv2.merge([ref, ref, ref]))
        np.testing.assert_array_equal(wm, np.where(inside, markers, 5))
        dt = cv2.distanceTransform(inside.astype(np.uint8), cv2.DIST_L2, 5)
        peak = float(np.sort(dt.ravel())[-20]) + 1e-9  # a level between float32 values
        top, r0, r1, c0, c1 = kj.reach_box(dt, np.float32(peak))
        rows, cols = np.nonzero(dt >= peak)
        assert top == float(dt.max())
        assert (r0, r1, c0, c1) == (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1)


def test_compiled_object_point_selection_equals_masks():
    from perception._points import above_in_roi

    rng = np.random.default_rng(4)
    pts = rng.uniform(-0.5, 0.5, (5000, 3))
    hts = rng.uniform(-0.02, 0.4, 5000)
    ref = (hts > 0.004) & (hts < 0.35)
    np.testing.assert_array_equal(above_in_roi(pts, hts, 0.004, 0.35, 0, 0, 0, 0, False), ref)
    ref &= (pts[:, 0] >= -0.2) & (pts[:, 0] <= 0.3) & (pts[:, 1] >= -0.1) & (pts[:, 1] <= 0.25)
    got = above_in_roi(pts, hts, 0.004, 0.35, -0.2, -0.1, 0.3, 0.25, True)
    np.testing.assert_array_equal(got, ref)


def test_compiled_plane_pool_and_inlier_rows_equal_array_expressions():
    """The shelf-plane helpers give what the histogram / mask expressions gave: the pool of
    points near the fullest height bin, and the rows within the plane threshold."""
    from perception._plane import height_peak_pool, rows_within

    rng = np.random.default_rng(2)
    for spread in (0.3, 0.05):
        z = np.concatenate([rng.normal(0.12, 0.002, 3000), rng.uniform(0, spread, 2000)])
        z_lo = float(z.min())
        hist = np.bincount(((z - z_lo) / 0.005).astype(np.int64))
        z0 = z_lo + 0.005 * (int(np.argmax(hist)) + 0.5)
        ref = np.flatnonzero(np.abs(z - z0) < 0.02)
        np.testing.assert_array_equal(height_peak_pool(z, 0.005, 0.02), ref)
    assert height_peak_pool(np.full(100, 0.3), 0.005, 0.02).size == 0  # spans < 1 cm
    pts = rng.normal(size=(4000, 3))
    r = rng.normal(0, 0.01, 4000)
    np.testing.assert_array_equal(rows_within(pts, r, 0.004), pts[np.abs(r) < 0.004])


def test_compiled_missing_pixel_marking_equals_masks():
    """Missing pixels (NaN, 0, +inf) become NaN; a negative value (or -inf) is reported as
    the smallest one, as the mask expressions did."""
    from perception._points import validate_inputs
    from retrieval.errors import ValidationError

    rng = np.random.default_rng(6)
    d = rng.uniform(0.3, 1.5, (40, 50)).astype(np.float32)
    d[rng.random(d.shape) < 0.1] = 0.0
    d[rng.random(d.shape) < 0.1] = np.nan
    d[rng.random(d.shape) < 0.05] = np.inf
    K = np.array([[100.0, 0, 25], [0, 100.0, 20], [0, 0, 1]])
    got = validate_inputs(d, K, np.eye(4))[0]
    ok = (d > 0) & (d < np.inf)
    np.testing.assert_array_equal(np.isnan(got), ~ok)
    np.testing.assert_array_equal(got[ok], d[ok])
    for bad in (-0.25, -np.inf):
        e = d.copy()
        e[3, 4], e[7, 8] = -0.125, bad
        with pytest.raises(ValidationError) as info:
            validate_inputs(e, K, np.eye(4))
        assert info.value.field == "depth" and info.value.value == min(bad, -0.125)


def test_compiled_scatter_equals_fancy_assignment():
    from perception._points import scatter

    rng = np.random.default_rng(9)
    idx = rng.choice(5000, 3000, replace=False)
    vals = rng.random(3000)
    a, b = np.full(5000, np.nan), np.full(5000, np.nan)
    scatter(a, idx, vals)
    b[idx] = vals
    np.testing.assert_array_equal(a, b)
    la, lb = np.full(5000, -1, np.int32), np.full(5000, -1, np.int32)
    scatter(la, idx, np.zeros((), np.int32))
    lb[idx] = 0
    np.testing.assert_array_equal(la, lb)
