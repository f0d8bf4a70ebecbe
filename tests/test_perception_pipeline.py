"""End-to-end perception on analytic depth renders of known prisms (no simulator)."""

import numpy as np
import pytest

from perception import (
    STATUS_NOTHING_SEEN,
    STATUS_OK,
    PerceptionParams,
    Prism,
    add_depth_noise,
    match_objects,
    object_errors,
    perceive,
)
from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse
from tests._fixtures_perception import (
    SCENE54_K,
    SCENE54_T,
    SCENES,
    K,
    T,
    cached_render,
    render,
    scene54_render,
)


def _errors(key, depth, params=None):
    prisms = SCENES[key]()
    res = perceive(depth, K, T, params=params)
    truths = [p.footprint for p in prisms]
    pairs = match_objects(truths, res.superellipses)
    errs = {
        ti: (object_errors(truths[ti], res.objects[fi].sq), res.objects[fi]) for ti, fi in pairs
    }
    return res, prisms, errs


@pytest.mark.parametrize("key", ["aspect1", "aspect2.5", "aspect5"])
def test_clean_render_recovered_across_eps_and_aspect(key):
    # eps in {0.1, 0.6, 1.0, 1.5, 1.9}, one row per aspect (1, 2.5, 5).
    res, prisms, errs = _errors(key, cached_render(key))
    assert res.status == STATUS_OK
    assert len(res.objects) == len(prisms) and len(errs) == len(prisms)
    for ti, (e, obj) in errs.items():
        assert e["center"] < 0.5e-3, (ti, e)
        assert e["axis"] < 1.0e-3, (ti, e)
        assert e["iou"] > 0.975, (ti, e)
        assert abs(obj.height - prisms[ti].height) < 1e-3
        assert not obj.quality.flagged, (ti, obj.quality)
        if e["aspect"] >= 1.3:
            assert np.degrees(e["angle"]) < 1.0, (ti, e)
            assert e["eps"] < 0.1, (ti, e)


@pytest.mark.parametrize("key", ["aspect1", "aspect2.5", "aspect5"])
def test_noise_2mm_and_5pct_dropout_tolerated(key):
    rng = np.random.default_rng(7)
    depth = add_depth_noise(cached_render(key), 0.002, 0.05, rng)
    res, prisms, errs = _errors(key, depth)
    assert len(errs) == len(prisms) and len(res.objects) == len(prisms)
    for ti, (e, obj) in errs.items():
        assert e["center"] < 2.0e-3, (ti, e)
        assert e["iou"] > 0.85, (ti, e)
        assert abs(obj.height - prisms[ti].height) < 3e-3
    assert np.median([e["iou"] for e, _ in errs.values()]) > 0.92
    assert np.median([e["center"] for e, _ in errs.values()]) < 1.5e-3


@pytest.mark.parametrize("key", ["touching_same_height", "touching_box_cylinder"])
@pytest.mark.parametrize("noise", [0.0, 0.002])
def test_touching_objects_are_split(key, noise):
    depth = add_depth_noise(cached_render(key), noise, 0.0, np.random.default_rng(1))
    res, prisms, errs = _errors(key, depth)
    assert len(res.objects) == 2 and len(errs) == 2
    for e, _obj in errs.values():
        assert e["center"] < 2e-3 and e["iou"] > 0.9


def test_partial_occlusion_is_flagged_or_accurate():
    res, prisms, errs = _errors("occluded", cached_render("occluded"))
    assert len(errs) == 2
    e_front, front = errs[0]
    assert e_front["iou"] > 0.97 and not front.quality.flagged
    e_back, back = errs[1]
    # The hidden third of the cylinder's outline is no evidence: the fit is either good or
    # flagged, never a silently wrong footprint.
    assert back.quality.flagged or (e_back["center"] < 2e-3 and e_back["iou"] > 0.93)
    assert back.quality.coverage < 0.9


def test_empty_shelf_reports_nothing_seen():
    res = perceive(cached_render("empty"), K, T)
    assert res.status == STATUS_NOTHING_SEEN and res.nothing_seen
    assert res.objects == () and res.plane is not None
    assert abs(res.plane.normal[2]) > 0.999 and abs(res.plane.offset) < 1e-3


def test_plane_is_fitted_not_assumed():
    # The same scene seen from 12 cm lower is the scene on a board at z = +0.12.
    prisms = SCENES["touching_box_cylinder"]()
    T_low = T.copy()
    T_low[2, 3] -= 0.12
    res = perceive(render(prisms, camera_pose=T_low), K, T)
    assert abs(res.plane.offset + 0.12) < 1e-3  # normal . x + offset = 0 at z = 0.12
    heights = sorted(o.height for o in res.objects)
    np.testing.assert_allclose(heights, [0.06, 0.10], atol=1e-3)


def test_tiny_blobs_dropped_and_counted():
    prisms = SCENES["touching_box_cylinder"]() + [
        Prism(Superellipse(0.004, 0.004, 1.0, (0.12, 0.05), 0.0), 0.03)
    ]
    res = perceive(render(prisms), K, T)
    assert len(res.objects) == 2
    assert res.n_dropped_blobs == 1


def test_result_is_deterministic():
    d = add_depth_noise(
        cached_render("touching_box_cylinder"), 0.002, 0.05, np.random.default_rng(0)
    )
    a, b = perceive(d, K, T), perceive(d, K, T)
    assert [o.sq for o in a.objects] == [o.sq for o in b.objects]


def test_result_fields_for_plotting():
    res = perceive(cached_render("touching_box_cylinder"), K, T)
    assert res.label_image.shape == (480, 640)
    for i, o in enumerate(res.objects):
        assert o.mask.shape == (480, 640) and o.mask.sum() > 100
        assert np.array_equal(o.mask, res.label_image == i + 1)
        assert o.contour.shape[1] == 2 and o.reliable.shape == (len(o.contour),)
        assert o.sq.a >= o.sq.b and -np.pi / 2 <= o.sq.theta < np.pi / 2
    for stage in ("backproject", "plane", "filter", "heightmap", "segment", "fit", "total"):
        assert res.timings[stage] >= 0
    d = res.to_dict()
    assert d["status"] == "ok" and len(d["objects"]) == 2


@pytest.mark.parametrize(
    "depth, field",
    [
        (np.zeros((480, 640, 3), np.float32), "depth"),  # wrong shape
        (np.zeros(640, np.float32), "depth"),
        (np.full((480, 640), np.nan, np.float32), "depth"),  # all missing
        (np.zeros((480, 640), np.float32), "depth"),  # all zero = all missing
        (np.full((480, 640), -0.5, np.float32), "depth"),  # negative
        (np.full((480, 640), "a"), "depth"),  # not numbers
    ],
)
def test_bad_depth_raises_named_error(depth, field):
    with pytest.raises(ValidationError) as ei:
        perceive(depth, K, T)
    assert ei.value.field == field


def test_negative_pixels_among_valid_raise():
    d = cached_render("empty").copy()
    d[10, 10] = -0.01
    with pytest.raises(ValidationError, match="negative"):
        perceive(d, K, T)


@pytest.mark.parametrize(
    "K_bad, T_bad, field",
    [
        (np.eye(2), T, "intrinsics"),
        (np.diag([-500.0, 500.0, 1.0]), T, "intrinsics"),
        (K, np.eye(3), "camera_pose"),
        (K, np.diag([2.0, 1.0, 1.0, 1.0]), "camera_pose"),  # not a rotation
    ],
)
def test_bad_camera_raises_named_error(K_bad, T_bad, field):
    with pytest.raises(ValidationError) as ei:
        perceive(cached_render("empty"), K_bad, T_bad)
    assert ei.value.field == field


def test_bad_params_raise_named_error():
    with pytest.raises(ValidationError) as ei:
        PerceptionParams(resolution=0.0)
    assert ei.value.field == "params.resolution"
    with pytest.raises(ValidationError) as ei:
        PerceptionParams(roi=((0, 0), (-1, 1)))
    assert ei.value.field == "params.roi"


def test_no_plane_in_view_is_a_typed_result():
    # A camera looking at the horizon sees nothing of the board: every pixel misses.
    d = np.full((48, 64), np.nan, np.float32)
    d[0, 0] = 1.0  # one valid pixel: not "all missing", but far too little for a plane
    res = perceive(d, K, T)
    assert res.status == "no_plane" and res.objects == ()


def test_touching_objects_with_8mm_height_step_not_merged_regression():
    """Bench scene 54 at sigma = 2 mm: two objects 3.9 mm apart whose tops differ by 8.8 mm
    merged into one blob (flagged shape_mismatch, one object lost): the height-jump
    threshold was 6 sigma = 12 mm. Steps are now cut at 2.5 sigma of the median-filtered map.
    """
    prisms, clean = scene54_render()
    truths = [p.footprint for p in prisms]
    depth = add_depth_noise(clean, 0.002, 0.0, np.random.default_rng(3))
    res = perceive(depth, SCENE54_K, SCENE54_T)
    pairs = dict(match_objects(truths, res.superellipses))
    assert 2 in pairs and 3 in pairs and pairs[2] != pairs[3]
    assert len(res.objects) == len(truths)
    # The board of this replica ends behind the tall objects (the simulator has a back wall):
    # half of each far outline has no outside pixel, so a fit is accurate or flagged.
    for ti in (2, 3):
        obj = res.objects[pairs[ti]]
        e = object_errors(truths[ti], obj.sq)
        assert obj.quality.flagged or (e["center"] < 2e-3 and e["iou"] > 0.9), (ti, e)
    e2 = object_errors(truths[2], res.objects[pairs[2]].sq)
    assert e2["center"] < 1e-3 and e2["iou"] > 0.95


def test_sorting_network_sorts_every_binary_input():
    # 0-1 principle: a comparator network sorting all 2^8 binary inputs sorts every input.
    from perception._points import _sort8

    bits = ((np.arange(256)[:, None] >> np.arange(8)[None, :]) & 1).astype(np.float32)
    for row in bits:
        d = row.copy()
        _sort8(d)
        np.testing.assert_array_equal(d, np.sort(row))
    rng = np.random.default_rng(0)
    for _ in range(50):
        row = rng.random(8).astype(np.float32)
        row[rng.random(8) < 0.3] = np.inf
        d = row.copy()
        _sort8(d)
        np.testing.assert_array_equal(d, np.sort(row))


@pytest.mark.parametrize("eps", [0.05, 0.1, 0.7, 1.0, 1.9])
def test_quality_boundary_samples_match_sample_boundary_regression(eps):
    """sin(pi) = 1e-16 raised to a box's eps is 0.16, not 0: the fast boundary sampler
    started 6 mm off the axis and flipped a coverage flag."""
    from perception._quality import _boundary

    sq = Superellipse(0.048, 0.037, eps, (0.15, -0.21), -0.085)
    np.testing.assert_allclose(_boundary(sq, 64), sq.sample_boundary(64), atol=2e-5)


@pytest.mark.parametrize("eps", [0.1, 0.8, 1.9])
def test_quality_iou_equals_gauge_raster(eps):
    from perception import PerceptionParams
    from perception._fit import SEResult
    from perception._quality import _quality
    from perception._types import HeightMap

    sq = Superellipse(0.03, 0.011, eps, (0.012, -0.004), 0.7)
    hm = HeightMap(np.zeros((1, 1), np.float32), np.zeros((1, 1), np.int32), -0.05, -0.04, 0.001)
    rows, cols = np.mgrid[0:80, 0:100]
    inside = (sq.gauge(hm.cell_to_plane(cols.ravel(), rows.ravel())) <= 1).reshape(80, 100)
    uv = sq.sample_boundary(32)
    fit = SEResult(sq, np.zeros(32), True, 0.0)

    def iou(mask, origin):
        return _quality(fit, uv, np.ones(32, bool), mask, origin, hm, PerceptionParams()).mask_iou

    assert iou(inside, (0, 0)) == 1.0
    shifted = np.roll(inside, 3, axis=1)
    expected = np.sum(inside & shifted) / np.sum(inside | shifted)
    assert abs(iou(shifted, (0, 0)) - expected) < 1e-12
    # A crop offset is honoured: the same mask seen from a crop origin 5 rows down.
    assert iou(inside[5:], (5, 0)) == 1.0


def test_ransac_trial_equals_brute_force_inlier_count():
    """The compiled RANSAC keeps the trial plane with most points within the threshold
    (first on ties), skipping collinear triples: against NumPy counts of every trial."""
    from perception._plane import plane_inliers, ransac_plane

    rng = np.random.default_rng(5)
    board = np.c_[rng.uniform(-0.3, 0.3, (3000, 2)), rng.normal(0.0, 0.002, 3000)]
    clutter = rng.uniform([-0.3, -0.3, 0.0], [0.3, 0.3, 0.2], (2000, 3))
    pts = np.vstack([board, clutter])
    triples = rng.integers(0, len(pts), (40, 3))
    triples[0] = (0, 0, 1)  # degenerate: skipped
    model, n_in = ransac_plane(pts, triples, 0.005)
    counts = []
    for i, j, k in triples:
        n = np.cross(pts[j] - pts[i], pts[k] - pts[i])
        if np.linalg.norm(n) <= 1e-12:
            counts.append(-1)
            continue
        n /= np.linalg.norm(n)
        counts.append(int(np.count_nonzero(np.abs((pts - pts[i]) @ n) < 0.005)))
    best = int(np.argmax(counts))
    assert n_in == counts[best] > 1500
    i, j, k = triples[best]
    n = np.cross(pts[j] - pts[i], pts[k] - pts[i])
    n /= np.linalg.norm(n)
    assert abs(abs(model[:3] @ n) - 1.0) < 1e-12
    idx = plane_inliers(pts, model, 0.005)
    np.testing.assert_array_equal(idx, np.flatnonzero(np.abs(pts @ model[:3] + model[3]) < 0.005))


def test_shelf_plane_repeats_exactly_regression():
    """Open3D's RANSAC stopped early at a moment set by its threads' interleaving, so the same
    points gave one of two shelf planes from call to call (bench scenes 27 and 28 at sigma =
    2 mm: object angles differed by up to 0.07 rad between runs of the same frame). With the
    same generator the plane must repeat exactly."""
    from perception import PerceptionParams
    from perception._plane import fit_shelf_plane
    from perception._points import depth_to_points, validate_inputs

    _, clean = scene54_render()
    depth = add_depth_noise(clean, 0.002, 0.05, np.random.default_rng(27))
    pts = np.asarray(depth_to_points(*validate_inputs(depth, SCENE54_K, SCENE54_T))[0])
    params = PerceptionParams()
    models = [
        fit_shelf_plane(pts, SCENE54_T[:3, 3], params, np.random.default_rng(0)) for _ in range(4)
    ]
    for m in models[1:]:
        assert np.array_equal(m.normal, models[0].normal) and m.offset == models[0].offset
