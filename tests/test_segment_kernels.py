"""The compiled segmentation kernels give, cell for cell, what the OpenCV calls and array
expressions they replace give (the references are written here), and the stage's output keeps
its invariants on synthetic height maps."""

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")


def _blobby_mask(rng, h, w):
    """Random discs and rectangles with random pin holes: blobs, holes, specks, border
    contacts."""
    img = np.zeros((h, w), np.uint8)
    for _ in range(int(rng.integers(2, 10))):
        c = (int(rng.integers(-5, w + 5)), int(rng.integers(-5, h + 5)))
        if rng.random() < 0.5:
            cv2.circle(img, c, int(rng.integers(1, 25)), 1, -1)
        else:
            d = rng.integers(1, 30, 2)
            cv2.rectangle(img, c, (c[0] + int(d[0]), c[1] + int(d[1])), 1, -1)
    img[rng.random((h, w)) < rng.uniform(0.0, 0.08)] ^= 1
    return img


def _heightmap(seed):
    """A synthetic shelf height map: touching boxes and cylinders of close and distinct
    heights, noise, missing cells and stray points."""
    from perception._types import HeightMap

    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(60, 140)), int(rng.integers(60, 160))
    height = np.full((h, w), np.nan, np.float32)
    for _ in range(int(rng.integers(1, 8))):
        top = np.float32(rng.uniform(0.012, 0.08))
        obj = np.zeros((h, w), np.uint8)
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        if rng.random() < 0.5:
            cv2.circle(obj, c, int(rng.integers(3, 30)), 1, -1)
        else:
            d = rng.integers(4, 45, 2)
            cv2.rectangle(obj, c, (c[0] + int(d[0]), c[1] + int(d[1])), 1, -1)
        cells = obj > 0
        height[cells] = np.fmax(height[cells], top)
    noise = float(rng.choice([0.0, 0.0005, 0.002]))
    obj = np.isfinite(height)
    height[obj] += rng.normal(0.0, noise, int(obj.sum())).astype(np.float32)
    height[rng.random((h, w)) < rng.uniform(0.0, 0.25)] = np.nan
    stray = rng.random((h, w)) < 0.002
    height[stray] = rng.uniform(0.01, 0.05, int(stray.sum())).astype(np.float32)
    hm = HeightMap(
        height=height, count=np.isfinite(height).astype(np.int32), u0=0.0, v0=0.0, resolution=0.001
    )
    return hm, float(rng.uniform(0.5, 3.5)), noise


@pytest.mark.parametrize("seed", range(40))
def test_segmentation_output_invariants(seed):
    """Segments lie on the occupied cells closed by the point spacing, are numbered 1..K,
    each at least ``min_blob_area``; the hole-filled heights keep every observed height
    and fill only cells inside a blob; the top faces handed on belong to kept segments."""
    from perception._segment import _disk, _segment_faces
    from perception._types import PerceptionParams

    hm, spacing, noise = _heightmap(seed)
    params = PerceptionParams()
    labels, hfill, n_dropped, faces = _segment_faces(hm, params, spacing, noise)
    assert labels.dtype == np.int32 and labels.shape == hm.shape and n_dropped >= 0
    valid = np.isfinite(hm.height)
    r = int(min(max(np.ceil(spacing), 1), 6))
    closed = cv2.morphologyEx(valid.astype(np.uint8), cv2.MORPH_CLOSE, _disk(r)) > 0
    filled = closed | valid
    # Holes up to min_blob_area are filled too: a segment cell is in the closed mask or in
    # such a hole, never in open background far from the data.
    near = cv2.dilate(filled.astype(np.uint8), np.ones((15, 15), np.uint8)) > 0
    assert not (labels > 0)[~near].any()
    k = int(labels.max())
    counts = np.bincount(labels.ravel(), minlength=k + 1)
    assert (counts[1:] >= params.min_blob_area / hm.resolution**2).all()
    np.testing.assert_array_equal(hfill[valid & (labels > 0)], hm.height[valid & (labels > 0)])
    assert set(faces) <= set(range(1, k + 1))
    for box, h_top, _lab, _stats in faces.values():
        assert 0.0 < h_top <= float(np.nanmax(hm.height)) + 1e-6
        assert box[0].stop <= hm.shape[0] and box[1].stop <= hm.shape[1]


def test_synthetic_maps_reach_every_branch():
    """The maps above hold several segments, top faces and dropped blobs (else the
    comparison would prove little)."""
    from perception._segment import _segment_faces
    from perception._types import PerceptionParams

    n_seg = n_faces = n_drop = 0
    for seed in range(40):
        hm, spacing, noise = _heightmap(seed)
        labels, _, dropped, faces = _segment_faces(hm, PerceptionParams(), spacing, noise)
        n_seg += int(labels.max())
        n_faces += len(faces)
        n_drop += dropped
    assert n_seg > 80 and n_faces > 60 and n_drop > 10


def test_run_labelling_fills_holes_and_drops_blobs_as_opencv():
    from perception import _segment_kernels as kj

    rng = np.random.default_rng(3)
    for _ in range(60):
        h, w = int(rng.integers(1, 90)), int(rng.integers(1, 90))
        mask = _blobby_mask(rng, h, w)
        max_area = float(rng.choice([3.0, 20.0, 150.00000000000003]))
        ref = mask.copy()
        n_h, hl, hs, _ = cv2.connectedComponentsWithStats((ref == 0).view(np.uint8), connectivity=4)
        small = np.flatnonzero(hs[:, cv2.CC_STAT_AREA] < max_area)
        border = np.unique(np.concatenate([hl[0], hl[-1], hl[:, 0], hl[:, -1]]))
        small = small[~np.isin(small, border)]
        ref[np.isin(hl, small)] = 1
        got = mask.copy()
        kj.fill_small_holes(got, max_area)
        np.testing.assert_array_equal(got, ref)
        n_b, bl, bs, _ = cv2.connectedComponentsWithStats(ref, connectivity=8)
        drop = np.flatnonzero(bs[1:, cv2.CC_STAT_AREA] < max_area) + 1
        ref[np.isin(bl, drop)] = 0
        n_drop, n_left = kj.drop_small_blobs(got, max_area)
        np.testing.assert_array_equal(got, ref)
        assert n_drop == drop.size and n_left == np.count_nonzero(ref)


def test_components_number_and_measure_as_opencv():
    from perception import _segment_kernels as kj

    rng = np.random.default_rng(4)
    images = [np.ones((5, 7), np.uint8), np.zeros((4, 3), np.uint8), np.ones((1, 1), np.uint8)]
    for _ in range(200):
        h, w = int(rng.integers(1, 50)), int(rng.integers(1, 50))
        images.append((rng.random((h, w)) < rng.uniform(0.05, 0.95)).astype(np.uint8))
        images.append(_blobby_mask(rng, h, w))
    for img in images:
        n, lab, stats, _ = cv2.connectedComponentsWithStats(img, connectivity=8)
        got_lab, got_stats = kj.components8(img)
        np.testing.assert_array_equal(got_lab, lab)
        np.testing.assert_array_equal(got_stats, stats)
        assert got_lab.dtype == lab.dtype and got_stats.dtype == stats.dtype


def test_height_steps_equal_array_expressions():
    from perception import _segment_kernels as kj
    from perception._segment import _disk

    rng = np.random.default_rng(5)
    for _ in range(40):
        h, w = int(rng.integers(3, 80)), int(rng.integers(3, 80))
        raw = np.where(rng.random((h, w)) < 0.3, np.nan, rng.random((h, w)) * 0.05)
        raw = raw.astype(np.float32)
        valid, h0 = kj.heights_in(raw)
        np.testing.assert_array_equal(valid, np.isfinite(raw))
        ref_h0 = np.where(np.isfinite(raw), raw, np.float32(0.0)).astype(np.float32)
        np.testing.assert_array_equal(h0, ref_h0)
        # Hole heights grown in from the rims.
        mask = _blobby_mask(rng, h, w) | valid.view(np.uint8)
        kc = _disk(int(rng.integers(1, 4)))
        closed = cv2.morphologyEx(h0, cv2.MORPH_CLOSE, kc)
        ref = np.where(valid, h0, closed)
        ref *= mask.view(bool)
        need = (mask > 0) & (ref <= 0)
        for _ in range(8):
            if not need.any():
                break
            ref = np.where(need, cv2.dilate(ref, np.ones((3, 3), np.uint8)), ref)
            need &= ref <= 0
        np.testing.assert_array_equal(kj.hole_heights(valid, h0, closed, mask), ref)
        # The jump cut: range over the cross, rim-free cells, components of 4+ cells.
        hmed = cv2.medianBlur(ref, 5)
        thr = np.float32(rng.uniform(0.001, 0.03))
        inside = mask.view(bool)
        # Local max and min over the cross within the blob (outside cells in neither).
        big = np.float32(1e6)
        hi = np.where(inside, hmed, -big).astype(np.float32)
        lo = np.where(inside, hmed, big).astype(np.float32)
        rim = cv2.erode(mask, _disk(2))
        hmax, hmin = cv2.dilate(hi, _disk(1)), cv2.erode(lo, _disk(1))
        jump = (((hmax - hmin) > thr) & (rim > 0)).astype(np.uint8)
        n_j, jl, js, _ = cv2.connectedComponentsWithStats(jump, connectivity=8)
        keep = np.zeros(n_j, bool)
        keep[np.flatnonzero(js[:, cv2.CC_STAT_AREA] >= 4)[1:]] = True
        ref_core = (inside & ~(jump.view(bool) & keep[jl])).astype(np.uint8)
        core, n_jump = kj.jump_core_fused(hmed, mask, thr, rim, 4)
        np.testing.assert_array_equal(core, ref_core)
        assert n_jump == np.count_nonzero(jump)


def _watershed_like(rng, h, w):
    """A label map as the watershed leaves it: touching regions 1..n split by lines (-1)
    where equidistant cells are common, stray free cells, blobs left unflooded."""
    mask = _blobby_mask(rng, h, w)
    n_mark = int(rng.integers(1, 12))
    seeds = np.ones((h, w), np.uint8)
    seeds.ravel()[rng.choice(h * w, size=min(n_mark, h * w), replace=False)] = 0
    _, cells = cv2.distanceTransformWithLabels(seeds, cv2.DIST_L2, 5, labelType=1)
    lab = cells.astype(np.int32)  # Voronoi cells of the seeds, labels 1..n
    n_mark = int(lab.max())
    line = np.zeros((h, w), bool)
    line[:, :-1] |= lab[:, :-1] != lab[:, 1:]
    line[:-1, :] |= lab[:-1, :] != lab[1:, :]
    lab[line & (rng.random((h, w)) < 0.8)] = -1
    lab[rng.random((h, w)) < rng.uniform(0.0, 0.2)] = -1
    _, comp = cv2.connectedComponents(mask, connectivity=8)
    gone = rng.random(int(comp.max()) + 1) < 0.2  # blobs without a marker: all free
    lab[gone[comp] & (comp > 0)] = n_mark + 1
    lab[mask == 0] = n_mark + 1
    return lab, n_mark, mask.view(bool)


def test_nearest_region_fill_equals_opencv_labelling():
    """Both the neighbourhood pass (where its bound proves it) and the whole-map pass give
    the nearest region of ``cv2.distanceTransformWithLabels``; both paths are taken."""
    from perception import _segment_kernels as kj
    from perception._segment import _nearest_regions

    rng = np.random.default_rng(6)
    n_proven = n_unproven = 0
    for _ in range(80):
        h, w = int(rng.integers(2, 100)), int(rng.integers(2, 100))
        lab, n_mark, inside = _watershed_like(rng, h, w)
        regions = np.where((lab > 0) & (lab <= n_mark), lab, 0)
        free = (regions == 0).astype(np.uint8)
        n_free = int(np.count_nonzero(inside & (regions == 0)))
        any_region = bool((regions > 0).any())
        if n_free and any_region:
            _, near = cv2.distanceTransformWithLabels(free, cv2.DIST_L2, 5, labelType=1)
            lut = np.zeros(int(near.max()) + 1, np.int64)
            lut[near[regions > 0]] = regions[regions > 0]
            ref = np.where(inside, np.where(regions == 0, lut[near], regions), 0)
            side = 2 * 4 + 1
            f, n_f, any_r, got, f_idx = kj.free_cells(lab, n_mark, inside)
            np.testing.assert_array_equal(f_idx, np.flatnonzero(f))
            assert (n_f, any_r) == (n_free, any_region)
            np.testing.assert_array_equal(f, free & inside)
            np.testing.assert_array_equal(got, np.where(inside, regions, 0))
            near_free = cv2.dilate(f, np.ones((side, side), np.uint8))
            ok = kj.nearest_regions_near(lab, n_mark, got, f_idx, near_free, 4)
            if ok:
                np.testing.assert_array_equal(got, ref)
                n_proven += 1
            else:
                n_unproven += 1
        else:
            ref = np.where(inside, regions, 0)
        np.testing.assert_array_equal(kj.nearest_regions(lab, n_mark, inside), ref)
        np.testing.assert_array_equal(_nearest_regions(lab, n_mark, inside), ref)
    assert n_proven > 15 and n_unproven > 5


def test_top_face_analysis_equals_reference():
    """Including segments that split (the reference is then used) and NumPy's float32
    percentile arithmetic."""
    from perception._segment import _split_top_faces, _top_faces_fast

    rng = np.random.default_rng(7)
    n_split = n_faces = 0
    for _ in range(60):
        h, w = int(rng.integers(10, 90)), int(rng.integers(10, 90))
        mask = _blobby_mask(rng, h, w)
        _, regions = cv2.connectedComponents(mask, connectivity=8)
        regions = regions.astype(rng.choice([np.int32, np.int64]))
        hfill = (rng.random((h, w)) * rng.uniform(0.005, 0.05)).astype(np.float32)
        hfill[rng.random((h, w)) < 0.3] += np.float32(0.02)
        valid = rng.random((h, w)) < 0.9
        min_cells, band = float(rng.choice([5.0, 20.0, 150.0])), float(rng.uniform(0.002, 0.03))
        ref = _split_top_faces(regions, hfill, valid, min_cells, band)
        got = _top_faces_fast(regions, hfill, valid, min_cells, band)
        np.testing.assert_array_equal(got[0], ref[0])
        if ref[2] is None:
            n_split += 1
            assert got[2] is None
        else:
            np.testing.assert_array_equal(got[2], ref[2])
        assert got[1].keys() == ref[1].keys()
        for k, (box, h_top, lab, stats) in ref[1].items():
            assert got[1][k][0] == box and got[1][k][1] == h_top
            np.testing.assert_array_equal(got[1][k][2], lab)
            np.testing.assert_array_equal(got[1][k][3], stats)
            n_faces += 1
    assert n_split > 5 and n_faces > 40


def test_selection_equals_partition_with_ties():
    from perception._segment_kernels import _select

    rng = np.random.default_rng(12)
    for n in (1, 2, 3, 10, 101, 1000):
        for ties in (False, True):
            x = rng.normal(size=n).astype(np.float32)
            if ties:
                x = np.round(x * 2).astype(np.float32)  # a handful of distinct values
            for k in {0, n // 2, (95 * (n - 1)) // 100, n - 1}:
                y = x.copy()
                v = _select(y, k)
                assert v == np.partition(x, k)[k]
                assert (y[:k] <= v).all() and (y[k + 1 :] >= v).all()
                np.testing.assert_array_equal(np.sort(y), np.sort(x))  # a permutation
