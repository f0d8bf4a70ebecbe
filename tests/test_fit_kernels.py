"""The compiled fit (``perception._fit_kernels``) and fit-quality kernels (``perception._quality``)
against brute-force references written here: true point-to-curve distances from dense boundary
samples and a KD-tree, the generating shapes, the moments by ``eigh``, the
quality numbers by sorting and full distance matrices, the footprint raster by the plain cell
test at every cell.
"""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from perception._fit import _EPS_GRID, _NEG_RATIO_GRID, fit_superellipses
from perception._quality import _boundaries, _quality
from perception._types import HeightMap, PerceptionParams
from retrieval.geometry import Superellipse


def _outlines(seed, n_obj=12):
    """Noisy partial or full outlines of random superellipses (near-circles and squares
    included, which take the isotropic two-reading start), some points low-weight, a few
    non-finite."""
    rng = np.random.default_rng(seed)
    pts, wts, truths = [], [], []
    for k in range(n_obj):
        b = float(rng.uniform(0.01, 0.04))
        aspect = 1.0 if k % 4 == 0 else float(rng.uniform(1.0, 4.0))
        sq = Superellipse(
            b * aspect,
            b,
            float(rng.choice([0.05, 0.2, 0.6, 1.0, 1.4, 1.9])),
            tuple(rng.uniform(-0.2, 0.2, 2)),
            float(rng.uniform(-np.pi, np.pi)),
        )
        n = int(rng.integers(20, 161))
        p = sq.sample_boundary(n) + rng.normal(0, float(rng.choice([1e-4, 5e-4, 2e-3])), (n, 2))
        if k % 3 == 1:
            p = p[: n // 2 + 5]  # a partial arc
        w = np.where(rng.random(len(p)) < 0.15, 0.05, 1.0)
        if k % 5 == 2:
            p[3] = np.nan
            w[5] = np.inf
        pts.append(p)
        wts.append(w)
        truths.append(sq)
    return pts, wts, truths


def _true_distances(sq, pts, n=20000):
    """Euclidean distance of each point to the curve, by a KD-tree on dense boundary samples
    (spacing below 20 um for centimetre shapes)."""
    return cKDTree(sq.sample_boundary(n)).query(pts)[0]


def _clean(p, w):
    ok = np.isfinite(p).all(axis=1) & np.isfinite(w)
    return p[ok], np.clip(w[ok], 0.0, 1.0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_fit_residuals_are_distances_and_cost_is_near_optimal(seed):
    """The fit's residuals are the points' distances to the fitted curve (first order:
    within 10 % and 20 um of the dense-sampling distance for points within 0.5 mm), and its
    robust cost of the true distances is near the generating shape's or below."""
    pts, wts, truths = _outlines(seed)
    fits = fit_superellipses(pts, wts)
    n_ok = 0
    for p, w, fit, truth in zip(pts, wts, fits, truths, strict=True):
        p, w = _clean(p, w)
        if not fit.success:
            continue
        n_ok += 1
        d = _true_distances(fit.sq, p)
        r = np.abs(fit.residuals)
        assert r.shape == d.shape
        near = d < 5e-4
        assert near.sum() >= 3
        np.testing.assert_allclose(r[near], d[near], rtol=0.1, atol=2e-5)

        # The generating shape is one candidate: the fit's robust cost of the true distances
        # is close to its cost or lower (the fit minimizes the first-order distances, which
        # differ by up to some 20 % at 2 mm noise on centimetre shapes; a wrong minimum
        # costs several times more).
        rho = lambda r: 2.0 * (np.sqrt(1.0 + (r / 0.0015) ** 2) - 1.0)  # noqa: E731
        c_fit = (w * rho(d)).sum()
        c_truth = (w * rho(_true_distances(truth, p))).sum()
        assert c_fit <= 1.25 * c_truth, (c_fit, c_truth)
    assert n_ok >= 8


def test_starts_follow_the_moments_and_extents():
    """The first start of each outline: centre of its extents along the principal axes
    (``eigh`` of the scatter), the principal angle, log half extents."""
    import cv2

    from perception._fit_kernels import _object_starts

    pts, wts, _ = _outlines(5, n_obj=24)
    n_iso = 0
    for p, w in zip(pts, wts, strict=True):
        p, _ = _clean(p, w)
        p32 = p.astype(np.float32)
        out = np.empty((4, 6))
        n, iso = _object_starts(
            p,
            math.radians(cv2.minAreaRect(p32)[2]),
            abs(cv2.contourArea(cv2.convexHull(p32))),
            _EPS_GRID,
            _NEG_RATIO_GRID,
            math.radians(3.0),
            out,
        )
        d = p - p.mean(axis=0)
        evals, evecs = np.linalg.eigh(d.T @ d)
        axis = evecs[:, 1]
        th = out[0, 2]
        assert abs(math.sin(th - math.atan2(axis[1], axis[0]))) < 1e-6 or iso
        rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        loc = d @ rot
        half = 0.5 * (loc.max(axis=0) - loc.min(axis=0))
        np.testing.assert_allclose(np.exp(out[0, 3:5]), np.maximum(half, 1e-4), rtol=1e-9)
        mid = p.mean(axis=0) + rot @ (0.5 * (loc.max(axis=0) + loc.min(axis=0)))
        np.testing.assert_allclose(out[0, :2], mid, rtol=0, atol=1e-12)
        assert n in ((1, 2) if not iso else (2, 4))
        assert iso == (evals[0] > 0.7 * evals[1])
        n_iso += iso
    assert 0 < n_iso < len(pts)


@pytest.mark.parametrize(
    "odd",
    [
        np.array([[0.0, 0.0], [0.01, 0.0], [np.nan, 1.0]]),  # two clean points
        np.array([[0.0, 0.0], [0.01, 0.0], [0.0, 0.01], [0.01, 0.012]]),  # too few
        np.tile([[0.1, 0.2]], (10, 1)),  # one point repeated
        np.stack([np.linspace(0, 0.05, 20), np.linspace(0, 0.02, 20)], 1),  # on a line
        np.zeros((0, 2)),  # nothing
    ],
)
def test_degenerate_outlines_are_reported_not_fitted(odd):
    """Outlines without a unique fit (on the line, an iteration went to a = 5.9 km) come
    back failed with a small finite shape; the other outlines of the call are unaffected."""
    rng = np.random.default_rng(0)
    good = Superellipse(0.03, 0.02, 1.0, (0.1, 0.0), 0.3)
    pts = [good.sample_boundary(60) + rng.normal(0, 1e-4, (60, 2)), odd]
    got = fit_superellipses(pts)
    assert got[0].success and got[0].sq.a == pytest.approx(0.03, abs=5e-4)
    assert not got[1].success and np.isinf(got[1].cost)
    assert np.all(np.isfinite(got[1].sq.axes)) and got[1].sq.a < 0.1
    assert len(got[1].residuals) == int(np.isfinite(odd).all(axis=1).sum())


def test_fit_input_errors():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="weight"):
        fit_superellipses([np.zeros((10, 2))], [np.ones(9)])
    with pytest.raises(ValueError, match="weight_sets"):
        fit_superellipses([np.zeros((10, 2))], [np.ones(10), np.ones(10)])
    with pytest.raises(ValueError, match="loss"):
        fit_superellipses([rng.normal(0, 0.01, (40, 2))], loss="nope")


def _shapes(seed, n=20):
    rng = np.random.default_rng(seed)
    return [
        Superellipse(
            float(rng.uniform(0.01, 0.06)),
            float(rng.uniform(0.005, 0.03)),
            float(rng.uniform(0.05, 1.95)),
            tuple(rng.uniform(-0.3, 0.3, 2)),
            float(rng.uniform(-np.pi, np.pi)),
        )
        for _ in range(n)
    ]


@pytest.mark.parametrize("n", [64, 7])
def test_boundaries_lie_on_the_curve_evenly_spaced(n):
    """Boundary samples on the curve (within 20 um of dense samples) and near-uniform in arc
    length, including a box-like exponent whose sides the parametrization leaves sparse."""
    shapes = _shapes(1) + [Superellipse(0.03, 0.03, 0.05, (0.0, 0.0), 0.0)]
    for sq, g in zip(shapes, _boundaries(shapes, n), strict=True):
        assert g.shape == (n, 2)
        assert _true_distances(sq, g).max() < 2e-5
        if n >= 64:
            step = np.linalg.norm(np.diff(np.vstack([g, g[:1]]), axis=0), axis=1)
            assert step.max() < 1.3 * step.mean()


def _quality_case(rng, sq, res):
    """A fitted shape's outline with noise and a top-face mask of its cells, with holes."""
    n = int(rng.integers(10, 161))
    uv = sq.sample_boundary(n) + rng.normal(0, 0.002, (n, 2))
    reliable = rng.random(n) < (0.0 if rng.random() < 0.1 else 0.8)
    lo, hi = sq.bounds()
    hm = HeightMap(np.zeros((1, 1), np.float32), np.zeros((1, 1), np.int32), -0.4, -0.4, res)
    origin = (int((lo[1] + 0.4) / res) - 3, int((lo[0] + 0.4) / res) - 5)
    shape = (int((hi[1] - lo[1]) / res) + 6, int((hi[0] - lo[0]) / res) + 4)
    rows, cols = np.mgrid[: shape[0], : shape[1]]
    cells = np.stack(
        [hm.u0 + (cols + origin[1] + 0.5) * res, hm.v0 + (rows + origin[0] + 0.5) * res], -1
    )
    grown = Superellipse(sq.a * 1.05, sq.b * 0.97, sq.eps, sq.center, sq.theta + 0.05)
    mask = (grown.gauge(cells.reshape(-1, 2)) <= 1.0).reshape(shape)
    mask &= rng.random(shape) < 0.95
    return uv, reliable, mask, origin, hm


class _Fit:
    def __init__(self, sq, residuals, success):
        self.sq, self.residuals, self.success = sq, residuals, success


class _Fit:
    def __init__(self, sq, residuals, success):
        self.sq, self.residuals, self.success = sq, residuals, success


def _quality_reference(fit, uv, reliable, mask, origin, hm, bnd):
    """Trimmed RMS by sorting, coverage by the full distance matrix, IoU by the cell test."""
    r = fit.residuals[reliable] if reliable.any() else fit.residuals
    r2 = np.sort(r**2)
    rms = math.sqrt(np.mean(r2[: max(1, math.ceil(0.95 * r2.size))]))
    tol = max(0.003, 3.0 * hm.resolution)
    q = uv[reliable]
    if len(q):
        d = np.linalg.norm(bnd[:, None, :] - q[None, :, :], axis=2).min(axis=1)
        coverage = float(np.mean(d <= tol))
    else:
        coverage = 0.0
    rows, cols = np.mgrid[: mask.shape[0], : mask.shape[1]]
    cells = np.stack(
        [
            hm.u0 + (cols + origin[1] + 0.5) * hm.resolution,
            hm.v0 + (rows + origin[0] + 0.5) * hm.resolution,
        ],
        -1,
    ).reshape(-1, 2)
    loc = (cells - fit.sq.position) @ fit.sq.rotation
    p = 2.0 / fit.sq.eps
    inside = (
        (np.abs(loc[:, 0]) / fit.sq.a) ** p + (np.abs(loc[:, 1]) / fit.sq.b) ** p <= 1.0
    ).reshape(mask.shape)
    inter = np.count_nonzero(inside & mask)
    iou = inter / (np.count_nonzero(inside) + np.count_nonzero(mask) - inter)
    return rms, coverage, iou


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_quality_numbers_equal_brute_force(seed):
    """Including outlines without a reliable point, and shapes reaching beyond the crop."""
    rng = np.random.default_rng(seed)
    params = PerceptionParams()
    n_flagged = 0
    for sq in _shapes(seed + 10, n=15):
        res = float(rng.choice([0.001, 0.002]))
        uv, reliable, mask, origin, hm = _quality_case(rng, sq, res)
        fit = _Fit(sq, np.abs(rng.normal(0, 0.002, len(uv))), bool(rng.random() < 0.9))
        bnd = _boundaries([sq], 64)[0]
        got = _quality(fit, uv, reliable, mask, origin, hm, params, 1e-3, bnd)
        rms, coverage, iou = _quality_reference(fit, uv, reliable, mask, origin, hm, bnd)
        assert got.rms == pytest.approx(rms, rel=1e-12)
        # Distances within 1e-15 m of the tolerance could round either way: none here.
        assert got.coverage == pytest.approx(coverage, abs=1e-12)
        assert got.mask_iou == pytest.approx(iou, abs=1e-12) and 0.0 < iou < 1.0
        assert got.n_points == len(uv) and got.n_reliable == int(reliable.sum())
        want = [] if fit.success else ["not_converged"]
        want += ["rms"] if rms > max(params.rms_max, 2e-3) else []
        want += ["coverage"] if coverage < params.coverage_min else []
        want += ["shape_mismatch"] if iou < params.mask_iou_min else []
        assert got.reason == ";".join(want) and got.flagged == bool(want)
        n_flagged += got.flagged
    assert n_flagged > 0


def test_quality_of_mismatched_residuals_raises():
    rng = np.random.default_rng(0)
    sq = _shapes(0, n=1)[0]
    uv, reliable, mask, origin, hm = _quality_case(rng, sq, 0.001)
    fit = _Fit(sq, np.zeros(len(uv) + 1), True)
    with pytest.raises(ValueError, match="residuals"):
        _quality(fit, uv, reliable, mask, origin, hm, PerceptionParams())


@pytest.mark.parametrize("n", [*range(0, 40), 127, 128, 129, 136, 255, 256, 1000, 4097])
def test_pairwise_sum_equals_numpy_sum(n):
    from perception._quality import _pairwise_sum

    x = np.random.default_rng(n).normal(size=n + 3) ** 2
    assert _pairwise_sum(x, 3, n) == np.sum(x[3:])


def _footprint_counts_reference(
    top_mask, r_lo, r_hi, c_lo, c_hi, orow, ocol, u0, v0, res, cx, cy, c, s, a, b, p
):
    """The plain cell test ``|u/a|^p + |v/b|^p <= 1`` at every cell centre of the box."""
    u = u0 + (np.arange(c_lo, c_hi) + ocol + 0.5) * res - cx
    v = v0 + (np.arange(r_lo, r_hi) + orow + 0.5) * res - cy
    lu = np.abs(c * u[None, :] + s * v[:, None]) / a
    lv = np.abs(c * v[:, None] - s * u[None, :]) / b
    inside = lu**p + lv**p <= 1.0
    n_in = int(np.count_nonzero(inside))
    return n_in, int(np.count_nonzero(inside & top_mask[r_lo:r_hi, c_lo:c_hi]))


@pytest.mark.parametrize("eps", [0.05, 0.1, 0.3, 0.7, 0.96, 1.0, 1.04, 1.5, 1.95])
def test_footprint_raster_equals_array_cell_test(eps):
    """The quality kernel's footprint raster (row ranges, a second disk and a
    single-precision pre-test of the powers before the exact test) counts the same cells as
    the plain cell test."""
    from perception._quality import _footprint_counts

    rng = np.random.default_rng(int(eps * 100))
    for _ in range(6):
        b = float(rng.uniform(0.005, 0.04))
        a = b * float(rng.uniform(1.0, 4.0))
        th = float(rng.uniform(-np.pi, np.pi))
        mask = rng.random((2 * int(a / 0.0005) + 8, 2 * int(a / 0.0005) + 8)) < 0.7
        h, w = mask.shape
        args = (mask, 0, h, 0, w, 3, -2, -h * 0.00025, -w * 0.00025, 0.0005)
        shape = (*rng.uniform(-0.002, 0.002, 2), math.cos(th), math.sin(th), a, b, 2.0 / eps)
        got = _footprint_counts(*args, *shape)
        assert got == _footprint_counts_reference(*args, *shape)
        assert 0 < got[1] < got[0] < h * w


def test_min_area_rect_of_hull_equals_of_points():
    """fit_superellipses passes cv2.minAreaRect the convex hull it computes anyway: the
    rectangle is the same as from all points (random, and grid-snapped with ties and
    collinear points)."""
    import cv2

    rng = np.random.default_rng(3)
    for k in range(300):
        n = int(rng.integers(8, 200))
        t = rng.uniform(0, 2 * np.pi, n)
        r = rng.uniform(0.5, 1.0, n) if k % 2 else 1.0
        p = np.stack([0.03 * r * np.cos(t), 0.01 * r * np.sin(t)], 1) @ np.array(
            [[math.cos(k), -math.sin(k)], [math.sin(k), math.cos(k)]]
        )
        p = p + rng.uniform(-0.3, 0.3, 2)
        if k % 3 == 0:
            p = np.round(p / 0.001) * 0.001
        p = p.astype(np.float32)
        assert cv2.minAreaRect(cv2.convexHull(p)) == cv2.minAreaRect(p)
