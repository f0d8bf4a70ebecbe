"""Compiled loops of the height-map, plane and per-object stages of perception against
brute-force references written here (array expressions, scipy), value for value."""

import numpy as np

from perception._heightmap import _build_heightmap_cells, points_to_cells


def _heightmap_reference(uv, heights, hm):
    """Maximum height and count per cell of ``hm``'s grid by ``np.maximum.at``/``bincount``."""
    h, w = hm.shape
    cols = np.floor((uv[:, 0] - hm.u0) / hm.resolution).astype(np.int64)
    rows = np.floor((uv[:, 1] - hm.v0) / hm.resolution).astype(np.int64)
    ok = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    flat = rows[ok] * w + cols[ok]
    hmax = np.full(h * w, -np.inf)
    np.maximum.at(hmax, flat, heights[ok])
    hmax[~np.isfinite(hmax)] = np.nan
    count = np.bincount(flat, minlength=h * w)
    return hmax.reshape(h, w).astype(np.float32), count.reshape(h, w)


def _clustered_uv(rng, n=6000):
    """Plane points in clusters with exact duplicates and points on cell borders."""
    centres = rng.uniform(-0.2, 0.2, (8, 2))
    uv = centres[rng.integers(0, 8, n)] + rng.normal(0, 0.02, (n, 2))
    uv[: n // 10] = uv[n // 10 : 2 * (n // 10)]  # duplicates: the higher one must win
    uv[-50:] = np.round(uv[-50:], 3)  # multiples of the cell size
    return uv


def test_compiled_heightmap_equals_maximum_at_and_bincount():
    rng = np.random.default_rng(11)
    for res in (0.001, 0.0025):
        uv = _clustered_uv(rng)
        h = rng.uniform(0.005, 0.3, len(uv))
        hm, cell = _build_heightmap_cells(uv, h, res)
        ref_h, ref_c = _heightmap_reference(uv, h, hm)
        # The grid holds every point with its margin of cells.
        assert hm.u0 < uv[:, 0].min() and hm.v0 < uv[:, 1].min()
        assert hm.u0 + hm.shape[1] * res > uv[:, 0].max() and hm.resolution == res
        assert hm.height.dtype == np.float32 and hm.count.dtype == np.int32
        np.testing.assert_array_equal(hm.height, ref_h)  # NaN where empty, in both
        np.testing.assert_array_equal(hm.count, ref_c)
        assert hm.count.sum() == len(uv)
        assert np.isnan(hm.height).any() and (hm.count > 1).any()
        rows, cols, inside = points_to_cells(hm, uv)
        np.testing.assert_array_equal(cell, np.where(inside, rows * hm.shape[1] + cols, -1))


def test_compiled_spacing_equals_array_expression():
    from perception._heightmap import median_spacing

    rng = np.random.default_rng(12)
    origin = np.array([0.1, -0.3, 0.9])
    normal = np.array([0.05, -0.02, 1.0]) / np.linalg.norm([0.05, -0.02, 1.0])
    for n in (4001, 4000):  # odd and even counts: the median's middle pair
        pts = rng.uniform(-0.3, 0.3, (n, 3))
        pts[:5] = origin  # zero range: the 1e-12 guard
        rays = pts - origin
        rng_ = np.sqrt(np.einsum("ij,ij->i", rays, rays))
        cos_inc = np.abs(rays @ normal) / np.maximum(rng_, 1e-12)
        want = float(np.median(rng_ / (520.0 * np.maximum(cos_inc, 0.2))))
        assert abs(median_spacing(pts, origin, normal, 520.0) - want) <= 1e-15 * want


def test_compiled_cell_labels_equal_where_and_gather():
    from perception._heightmap import cell_labels

    rng = np.random.default_rng(13)
    labels = rng.integers(0, 7, (40, 50)).astype(np.int32)
    labels[rng.random(labels.shape) < 0.5] = 0
    grown = rng.integers(0, 7, labels.shape).astype(np.float32)
    cell = rng.integers(-1, labels.size, 3000)
    lookup = np.where(labels > 0, labels.astype(np.float32), grown).astype(np.int32)
    want = np.where(cell >= 0, lookup.ravel()[np.maximum(cell, 0)], 0)
    got = cell_labels(labels, grown, cell)
    assert got.dtype == np.int32
    np.testing.assert_array_equal(got, want)


def test_plane_fit_heights_equal_plane_height_for_axis_and_tilted_up():
    """The plane fit hands its last residuals on as the point heights: they must be
    ``plane.height(points)`` exactly, whatever the ``up`` hint."""
    from perception import PerceptionParams
    from perception._plane import _fit_shelf_plane, fit_shelf_plane
    from perception._points import depth_to_points, validate_inputs
    from perception._synthetic import add_depth_noise
    from tests._fixtures_perception import SCENE54_K, SCENE54_T, scene54_render

    _, clean = scene54_render()
    depth = add_depth_noise(clean, 0.002, 0.05, np.random.default_rng(8))
    pts = np.asarray(depth_to_points(*validate_inputs(depth, SCENE54_K, SCENE54_T))[0])
    normals = []
    for up in ((0.0, 0.0, 1.0), (0.0, 0.0, 2.0), (0.02, -0.01, 1.0)):
        params = PerceptionParams(up=up)
        plane, heights = _fit_shelf_plane(pts, SCENE54_T[:3, 3], params, np.random.default_rng(0))
        np.testing.assert_array_equal(heights, plane.height(pts))
        again = fit_shelf_plane(pts, SCENE54_T[:3, 3], params, np.random.default_rng(0))
        assert np.array_equal(again.normal, plane.normal) and again.offset == plane.offset
        normals.append(plane.normal)
    # The same board whatever the up hint: within 0.1 degree.
    assert all(float(n @ normals[0]) > np.cos(np.radians(0.1)) for n in normals)


def test_compiled_label_boxes_equal_find_objects_and_bincount():
    from scipy.ndimage import find_objects

    from perception._segment_kernels import label_boxes

    rng = np.random.default_rng(14)
    lab = np.zeros((70, 90), np.int32)
    for k in range(1, 9):
        if k == 5:
            continue  # absent label: no box
        r, c = rng.integers(0, 60), rng.integers(0, 80)
        lab[r : r + rng.integers(1, 10), c : c + rng.integers(1, 10)] = k
    lab[rng.random(lab.shape) < 0.01] = 3  # scattered pixels stretch one box
    lab[0, 0], lab[-1, -1] = 9, 9  # corner to corner
    sizes, boxes = label_boxes(lab, 12)  # rows up to the largest label present
    np.testing.assert_array_equal(sizes, np.bincount(lab.ravel()))
    got = [None if r1 == 0 else (slice(r0, r1), slice(c0, c1)) for r0, r1, c0, c1 in boxes[1:]]
    assert got == find_objects(lab) and got[4] is None and len(got) == 9


def test_compiled_face_pixels_and_median_equal_masks_and_nanmedian():
    from perception._edges import face_median, face_pixels

    rng = np.random.default_rng(15)
    plab = rng.integers(0, 4, (50, 60)).astype(np.int32)
    hts = rng.uniform(0.0, 0.1, plab.shape)
    hts[rng.random(plab.shape) < 0.1] = np.nan
    r0, r1, c0, c1 = 5, 41, 7, 52
    for k, thr in ((1, 0.03), (2, 0.0), (3, 0.2)):
        own, high = face_pixels(plab, hts, r0, r1, c0, c1, k, thr)
        want_own = plab[r0:r1, c0:c1] == k
        np.testing.assert_array_equal(own, want_own)
        assert high.dtype == np.uint8
        np.testing.assert_array_equal(high, want_own & (hts[r0:r1, c0:c1] >= thr))
        member = rng.random(own.shape) < 0.6
        sel = hts[r0:r1, c0:c1][member & own]
        got = face_median(member, own, hts, r0, c0)
        if np.isfinite(sel).any():
            assert got == np.nanmedian(sel)
        else:
            assert np.isnan(got)
    for n in (7, 8):  # odd and even counts
        member = np.zeros((r1 - r0, c1 - c0), bool)
        member.ravel()[:n] = True
        own = np.ones_like(member)
        vals = np.arange(n, dtype=float) ** 2
        crop = np.full(member.size, np.nan)
        crop[:n] = vals[::-1]
        h = np.full(plab.shape, np.nan)
        h[r0:r1, c0:c1] = crop.reshape(member.shape)
        assert face_median(member, own, h, r0, c0) == np.median(vals)


def _even_subsample_reference(uv, weights, n_max):
    """At most ``n_max`` points, evenly spread in angle about the centroid, by a stable sort."""
    c = uv.mean(axis=0)
    order = np.argsort(np.arctan2(uv[:, 1] - c[1], uv[:, 0] - c[0]), kind="stable")
    if len(order) > n_max:
        order = order[np.linspace(0, len(order), int(n_max), endpoint=False).astype(int)]
    return uv[order], weights[order]


def test_compiled_even_subsample_equals_stable_angle_sort():
    from perception._edges import even_subsample

    rng = np.random.default_rng(16)
    for n, n_max in ((50, 160), (400, 160), (161, 160), (1000, 37)):
        t = rng.uniform(-np.pi, np.pi, n)
        uv = np.stack([0.3 + 0.04 * np.cos(t), -0.1 + 0.02 * np.sin(t)], 1)
        uv += rng.normal(0, 1e-4, uv.shape)
        uv[: n // 8] = uv[n // 8 : 2 * (n // 8)]  # duplicated pixels give equal angles
        occ = rng.random(n) < 0.3
        got_uv, got_w = even_subsample(uv, occ, 0.05, n_max)
        want_uv, want_w = _even_subsample_reference(uv, np.where(occ, 0.05, 1.0), n_max)
        np.testing.assert_array_equal(got_uv, want_uv)
        np.testing.assert_array_equal(got_w, want_w)
        assert len(got_uv) == min(n, n_max)


def test_compiled_count_within_equals_count_nonzero():
    from perception._plane import count_within

    r = np.random.default_rng(17).normal(0, 0.01, 5000)
    r[:3] = (0.004, -0.004, np.nan)  # on the threshold (outside) and not a number (outside)
    assert count_within(r, 0.004) == np.count_nonzero(np.abs(r) < 0.004) > 0


def test_warm_up_readies_the_kernels_of_the_default_path():
    """``python -m perception._warmup`` (run by scripts/setup.sh) must reach the kernels an
    episode uses, or the first episode would report their compilation as perception time.
    Checked in a fresh process: here the other tests have loaded them already."""
    import subprocess
    import sys

    check = """
from perception import _edges, _fit_kernels, _heightmap, _plane, _points
from retrieval.geometry import _enclose_kernels
from perception import _quality, _segment_kernels
from perception._warmup import warm_up

kernels = [
    _points.backproject, _points.neighbour_means, _plane.ransac_plane, _heightmap.cell_maxima,
    _segment_kernels.jump_core_fused, _segment_kernels.top_faces,
    _segment_kernels.nearest_regions_near, _segment_kernels._tree_kernel, _edges.edge_pairs,
    _edges.even_subsample, _fit_kernels.fit_batch, _quality.quality_terms,
    _enclose_kernels.enclose_sets,
]
assert not any(k.signatures for k in kernels)
assert warm_up() > 0.0
missing = [k.py_func.__name__ for k in kernels if not k.signatures]
assert not missing, missing
"""
    out = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]


def test_fit_objects_without_precomputed_boxes_and_faces_gives_the_same_fits(monkeypatch):
    """``fit_objects`` called as a user would, without the image boxes and top faces that
    ``perceive`` hands over, finds them itself: same objects, same numbers."""
    import perception._pipeline as pl
    from perception import perceive
    from tests._fixtures_perception import scene54_noisy_frames

    calls = []
    real = pl.fit_objects
    monkeypatch.setattr(pl, "fit_objects", lambda *a: (calls.append(a), real(*a))[1])
    depths, K, T, params = scene54_noisy_frames()
    for depth in depths:
        perceive(depth, K, T, params=params)
    assert len(calls) == 2
    for args in calls:
        assert args[-1] and args[-2]  # perceive passed faces and boxes
        want = real(*args)
        got = real(*args[:-2])
        assert len(got) == len(want) >= 8
        for g, w in zip(got, want, strict=True):
            assert g[0] == w[0] and g[1] == w[1] and g[2] == w[2] and g[3] == w[3]
            np.testing.assert_array_equal(g[4], w[4])
            np.testing.assert_array_equal(g[5], w[5])
