"""The compiled fit driver and fit-quality kernels against their NumPy references.

``perception._lm_jit.fit_batch`` (starts, start selection, both LM rounds, residuals) is
compared with ``perception._fit._fit_superellipses_numpy``, the boundary and quality kernels of
``perception._fit_jit`` with ``_boundaries_numpy`` and ``_quality_numpy``. Transcendental
functions differ in the last bit between NumPy's vectorized loops and the C library the
compiled code calls, so floats agree to round-off (tolerances below); flags, reasons, counts,
coverage and IoU must be equal.
"""

import math

import numpy as np
import pytest

from perception._fit import (
    _EPS_GRID,
    _NEG_RATIO_GRID,
    _clean,
    _fit_superellipses_numpy,
    _starts,
    fit_superellipses,
)
from perception._quality import _boundaries, _boundaries_numpy, _quality, _quality_numpy
from perception._types import HeightMap, PerceptionParams
from retrieval.geometry import Superellipse


def _outlines(seed, n_obj=12):
    """Noisy partial or full outlines of random superellipses (near-circles and squares
    included, which take the isotropic two-reading start), some points low-weight, a few
    non-finite."""
    rng = np.random.default_rng(seed)
    pts, wts = [], []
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
    return pts, wts


def _assert_fits_equal(got, ref):
    assert len(got) == len(ref)
    for g, r in zip(got, ref, strict=True):
        assert g.success == r.success
        for k in ("a", "b", "eps"):
            assert abs(getattr(g.sq, k) - getattr(r.sq, k)) <= 1e-12, k
        np.testing.assert_allclose(g.sq.center, r.sq.center, rtol=0, atol=1e-12)
        # The angle of a near-circle is weakly determined: round-off moves it more.
        assert abs(g.sq.theta - r.sq.theta) <= (1e-9 if g.sq.a - g.sq.b < 1e-3 else 1e-11)
        assert abs(g.cost - r.cost) <= 1e-10 * abs(r.cost)
        assert g.residuals.shape == r.residuals.shape
        np.testing.assert_allclose(g.residuals, r.residuals, rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("loss", ["soft_l1", "huber", "cauchy"])
def test_compiled_fit_equals_numpy_reference(seed, loss, monkeypatch):
    import perception._fit as fit_module

    pts, wts = _outlines(seed)
    kw = dict(loss=loss, f_scale=0.0015)
    with np.errstate(all="ignore"):
        ref = _fit_superellipses_numpy(pts, wts, **kw)

    def no_reference(*args, **kwargs):
        raise AssertionError("the compiled path fell back to the reference")

    monkeypatch.setattr(fit_module, "_fit_superellipses_numpy", no_reference)
    _assert_fits_equal(fit_superellipses(pts, wts, **kw), ref)


def test_compiled_fit_second_round_equals_reference():
    """A strict ``accept_rms`` sends every non-isotropic object to its second start, a loose
    one none: both selections as in the reference (on outlines where the second start wins
    for some)."""
    pts, wts = _outlines(11, n_obj=16)
    fits = {}
    for accept in (1e-6, 1.0):
        kw = dict(accept_rms=accept, max_nfev=30)
        with np.errstate(all="ignore"):
            fits[accept] = _fit_superellipses_numpy(pts, wts, **kw)
        _assert_fits_equal(fit_superellipses(pts, wts, **kw), fits[accept])
    changed = [abs(x.cost - y.cost) > 1e-6 * y.cost for x, y in zip(*fits.values(), strict=True)]
    assert sum(changed) >= 2


def test_compiled_starts_equal_reference():
    import cv2

    from perception._lm_jit import _object_starts

    pts, wts = _outlines(5, n_obj=24)
    n_iso = 0
    for p, w in zip(pts, wts, strict=True):
        p, _ = _clean(p, w)
        ref, iso = _starts(p)
        p32 = p.astype(np.float32)
        out = np.empty((4, 6))
        n, got_iso = _object_starts(
            p,
            math.radians(cv2.minAreaRect(p32)[2]),
            abs(cv2.contourArea(cv2.convexHull(p32))),
            _EPS_GRID,
            _NEG_RATIO_GRID,
            math.radians(3.0),
            out,
        )
        assert (n, got_iso) == (len(ref), iso)
        # The moments' cross term is a BLAS dot product in the reference (another rounding):
        # 1e-16 there moves the principal angle of a near-circle, and so its extents and
        # exponent, by up to ~1e-13.
        np.testing.assert_allclose(out[:n], np.array(ref), rtol=0, atol=1e-11)
        n_iso += iso
    assert 0 < n_iso < len(pts)


@pytest.mark.parametrize(
    "odd",
    [
        np.array([[0.0, 0.0], [0.01, 0.0], [np.nan, 1.0]]),  # two clean points
        np.array([[0.0, 0.0], [0.01, 0.0], [0.0, 0.01], [0.01, 0.012]]),  # too few
        np.tile([[0.1, 0.2]], (10, 1)),  # one point repeated
        np.stack([np.linspace(0, 0.05, 20), np.linspace(0, 0.02, 20)], 1),  # on a line
    ],
)
def test_degenerate_outlines_take_reference_path(odd):
    """Outlines without a unique fit (round-off decides where the iteration ends; on the
    line the compiled path ended at a = 1 cm, the reference at a = 5.9 km) are fitted by the
    reference path: the same numbers bit for bit, for the whole call."""
    rng = np.random.default_rng(0)
    pts = [rng.normal(0, 0.01, (40, 2)), odd]
    with np.errstate(all="ignore"):
        ref = _fit_superellipses_numpy(pts)
        got = fit_superellipses(pts)
    for g, r in zip(got, ref, strict=True):
        assert (g.success, g.cost) == (r.success, r.cost)
        assert g.sq == r.sq
        np.testing.assert_array_equal(g.residuals, r.residuals)


def test_fit_input_errors_as_reference():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError):
        fit_superellipses([np.zeros((10, 2))], [np.ones(9)])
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
def test_compiled_boundaries_equal_numpy(n):
    shapes = _shapes(1) + [Superellipse(0.03, 0.03, 0.05, (0.0, 0.0), 0.0)]
    got, ref = _boundaries(shapes, n), _boundaries_numpy(shapes, n)
    for g, r in zip(got, ref, strict=True):
        assert g.shape == (n, 2)
        np.testing.assert_allclose(g, r, rtol=0, atol=1e-15)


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


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_quality_equals_numpy(seed):
    rng = np.random.default_rng(seed)
    params = PerceptionParams()
    n_flagged = 0
    for sq in _shapes(seed + 10, n=15):
        res = float(rng.choice([0.001, 0.002]))
        uv, reliable, mask, origin, hm = _quality_case(rng, sq, res)
        fit = _Fit(sq, np.abs(rng.normal(0, 0.002, len(uv))), bool(rng.random() < 0.9))
        bnd = _boundaries([sq], 64)[0]
        for b in (bnd, None):
            got = _quality(fit, uv, reliable, mask, origin, hm, params, 1e-3, b)
            ref = _quality_numpy(fit, uv, reliable, mask, origin, hm, params, 1e-3, b)
            assert abs(got.rms - ref.rms) <= 1e-15 * ref.rms
            assert (got.coverage, got.mask_iou) == (ref.coverage, ref.mask_iou)
            assert (got.flagged, got.reason) == (ref.flagged, ref.reason)
            assert (got.n_points, got.n_reliable) == (ref.n_points, ref.n_reliable)
            assert 0.0 < got.mask_iou < 1.0
        n_flagged += got.flagged
    assert n_flagged > 0


def test_quality_of_mismatched_residuals_raises_as_reference():
    rng = np.random.default_rng(0)
    sq = _shapes(0, n=1)[0]
    uv, reliable, mask, origin, hm = _quality_case(rng, sq, 0.001)
    fit = _Fit(sq, np.zeros(len(uv) + 1), True)
    with pytest.raises(IndexError):
        _quality(fit, uv, reliable, mask, origin, hm, PerceptionParams())


@pytest.mark.parametrize("n", [*range(0, 40), 127, 128, 129, 136, 255, 256, 1000, 4097])
def test_pairwise_sum_equals_numpy_sum(n):
    from perception._fit_jit import _pairwise_sum

    x = np.random.default_rng(n).normal(size=n + 3) ** 2
    assert _pairwise_sum(x, 3, n) == np.sum(x[3:])


def _footprint_counts_numpy(
    top_mask, r_lo, r_hi, c_lo, c_hi, orow, ocol, u0, v0, res, cx, cy, c, s, a, b, p
):
    """The cell test of ``_region_iou_numpy`` on the same arguments as the kernel."""
    u = u0 + (np.arange(c_lo, c_hi) + ocol + 0.5) * res - cx
    v = v0 + (np.arange(r_lo, r_hi) + orow + 0.5) * res - cy
    lu = np.abs(c * u[None, :] + s * v[:, None]) / a
    lv = np.abs(c * v[:, None] - s * u[None, :]) / b
    big = np.maximum(lu, lv)
    inside = (big <= 2.0 ** (-1.0 / p)) | (lu + lv <= 1.0)
    band = (big <= 1.0) & ~inside
    inside[band] = lu[band] ** p + lv[band] ** p <= 1.0
    n_in = int(np.count_nonzero(inside))
    return n_in, int(np.count_nonzero(inside & top_mask[r_lo:r_hi, c_lo:c_hi]))


@pytest.mark.parametrize("eps", [0.05, 0.1, 0.3, 0.7, 0.96, 1.0, 1.04, 1.5, 1.95])
def test_footprint_raster_equals_array_cell_test(eps):
    """The quality kernel's footprint raster (row ranges, a second disk and a
    single-precision pre-test of the powers before the exact test) counts the same cells as
    the plain cell test."""
    from perception._fit_jit import _footprint_counts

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
        assert got == _footprint_counts_numpy(*args, *shape)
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
