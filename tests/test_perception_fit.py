"""Superellipse fitting on outline points: accuracy, symmetries, robustness (no rendering)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception import (
    canonical_params,
    eps_from_area_ratio,
    fit_superellipse,
    fit_superellipses,
    footprint_iou,
)
from perception._metrics import angle_error
from retrieval.geometry import Superellipse


def _truth(eps, aspect, theta=0.3, a=0.04):
    return Superellipse(a, a / aspect, eps, (0.012, -0.007), theta)


@pytest.mark.parametrize("eps", [0.1, 0.5, 1.0, 1.5, 1.9])
@pytest.mark.parametrize("aspect", [1.0, 2.0, 5.0])
def test_fit_recovers_parameters_from_noisy_outline(eps, aspect):
    truth = _truth(eps, aspect)
    rng = np.random.default_rng(int(eps * 10 + aspect))
    pts = truth.sample_boundary(160) + rng.normal(0, 0.0003, (160, 2))
    fit = fit_superellipse(pts).sq
    assert np.linalg.norm(np.subtract(fit.center, truth.center)) < 0.5e-3
    assert footprint_iou(fit, truth) > 0.97
    if aspect >= 1.3:
        assert abs(fit.a - truth.a) < 0.5e-3 and abs(fit.b - truth.b) < 0.5e-3
        assert np.degrees(angle_error(fit.theta, truth.theta)) < 1.0
        assert abs(fit.eps - truth.eps) < 0.1


def test_fit_result_is_canonical():
    truth = Superellipse(0.01, 0.03, 0.7, (0.0, 0.0), 2.9)  # a < b and theta beyond pi/2
    fit = fit_superellipse(truth.sample_boundary(120)).sq
    assert fit.a >= fit.b
    assert -np.pi / 2 <= fit.theta < np.pi / 2
    assert abs(fit.a - 0.03) < 1e-4 and abs(fit.b - 0.01) < 1e-4
    # The same shape: b along x rotated by 2.9 rad == a along x rotated by 2.9 + pi/2 (mod pi).
    assert np.degrees(angle_error(fit.theta, 2.9 + np.pi / 2)) < 0.2


def test_robust_loss_ignores_outliers():
    truth = _truth(0.4, 2.5)
    rng = np.random.default_rng(3)
    pts = truth.sample_boundary(150)
    bad = rng.choice(150, 15, replace=False)
    pts[bad] += rng.normal(0, 0.01, (15, 2))  # 10 % of the points centimetres off
    fit = fit_superellipse(pts).sq
    assert np.linalg.norm(np.subtract(fit.center, truth.center)) < 0.5e-3
    assert footprint_iou(fit, truth) > 0.97


def test_low_weight_points_barely_count():
    truth = _truth(1.0, 2.0)
    pts = truth.sample_boundary(120)
    w = np.ones(120)
    # A straight cut through one side (an occlusion edge), marked with a low weight.
    cut = pts[:, 0] > truth.center[0] + 0.02
    pts[cut, 0] = truth.center[0] + 0.02
    w[cut] = 0.05
    good = fit_superellipse(pts, w).sq
    naive = fit_superellipse(pts).sq
    assert footprint_iou(good, truth) > footprint_iou(naive, truth)
    assert footprint_iou(good, truth) > 0.9


@settings(max_examples=40, deadline=None)
@given(
    a=st.floats(0.005, 0.1),
    b=st.floats(0.005, 0.1),
    theta=st.floats(-10, 10),
)
def test_canonical_params_same_shape(a, b, theta):
    a2, b2, t2 = canonical_params(a, b, theta)
    assert a2 >= b2 and -np.pi / 2 <= t2 < np.pi / 2
    s1 = Superellipse(a, b, 0.6, (0, 0), theta)
    s2 = Superellipse(a2, b2, 0.6, (0, 0), t2)
    pts = s1.sample_boundary(64)
    np.testing.assert_allclose(s2.gauge(pts), 1.0, atol=1e-9)


@pytest.mark.parametrize("eps", [0.1, 0.7, 1.3, 1.9])
def test_eps_from_area_ratio_inverts_the_area_formula(eps):
    s = Superellipse(0.03, 0.02, eps)
    assert abs(eps_from_area_ratio(s.area() / (4 * 0.03 * 0.02)) - eps) < 0.01


def test_degenerate_sliver_outline_does_not_raise_regression():
    """A wall edge seen outside the shelf gave a one-pixel-thin blob: its start had
    b = 1e-4 m with an outline point exactly at the start's centre (0/0 in the gauge), and
    least_squares raised "Residuals are not finite in the initial point"."""
    from perception import fit_superellipse

    x = np.linspace(0.60, 0.66, 41)
    pts = np.column_stack([x, np.full_like(x, -0.12)])
    res = fit_superellipse(pts)
    assert np.all(np.isfinite(res.sq.axes))


def _outline_set(seed=0):
    """Noisy outlines over eps in [0.1, 1.9] and aspects 1..5, with a few low-weight points."""
    rng = np.random.default_rng(seed)
    pts, wts, truths = [], [], []
    for eps in (0.1, 0.5, 1.0, 1.5, 1.9):
        for aspect in (1.0, 2.0, 5.0):
            t = Superellipse(
                0.04, 0.04 / aspect, eps, tuple(rng.uniform(-0.2, 0.2, 2)), rng.uniform(-3, 3)
            )
            n = int(rng.integers(60, 161))
            p = t.sample_boundary(n) + rng.normal(0, 0.0003, (n, 2))
            w = np.where(rng.random(n) < 0.1, 0.05, 1.0)
            pts.append(p)
            wts.append(w)
            truths.append(t)
    return pts, wts, truths


def test_batched_fit_equals_per_object_fits():
    pts, wts, _ = _outline_set()
    batched = fit_superellipses(pts, wts)
    for p, w, b in zip(pts, wts, batched, strict=True):
        one = fit_superellipse(p, w)
        # Same problem, same iteration: only the batched linear algebra's round-off differs.
        np.testing.assert_allclose(b.sq.center, one.sq.center, atol=1e-7)
        np.testing.assert_allclose(b.sq.axes, one.sq.axes, atol=1e-7)
        assert abs(b.sq.eps - one.sq.eps) < 1e-5
        assert np.degrees(angle_error(b.sq.theta, one.sq.theta)) < 1e-3 or b.sq.a - b.sq.b < 1e-4
        assert b.success == one.success
        np.testing.assert_allclose(b.residuals, one.residuals, atol=1e-8)


def test_jacobian_matches_finite_difference():
    """The compiled residuals' analytic Jacobian is Gauss-Newton (``h = 1 / |grad N|`` held
    fixed): exact on the curve, so compared with central differences at points on it."""
    from perception._fit_kernels import _se_terms

    rng = np.random.default_rng(4)
    x = np.array([0.01, -0.02, 0.4, np.log(0.03), np.log(0.012), 0.3])
    eps = 0.05 + 1.9 / (1 + np.exp(-0.3))
    pts = Superellipse(0.03, 0.012, eps, (0.01, -0.02), 0.4).sample_boundary(40)
    sw = rng.uniform(0.2, 1.0, 40)

    def terms(x):
        r, J, W = np.empty(40), np.empty((6, 40)), np.empty((8, 40))
        _se_terms(x, pts, sw, 40, r, J, W)
        return r, J

    r, J = terms(x)
    assert np.abs(r).max() < 1e-6  # on the curve
    fd = np.empty((6, 40))
    for k in range(6):
        d = np.zeros(6)
        d[k] = 1e-7
        fd[k] = (terms(x + d)[0] - terms(x - d)[0]) / 2e-7
    np.testing.assert_allclose(J, fd, rtol=1e-4, atol=1e-7)


def test_fit_superellipses_empty_and_mismatched_input():
    assert fit_superellipses([]) == []
    with pytest.raises(ValueError):
        fit_superellipses([np.zeros((10, 2))], [np.ones(10), np.ones(10)])
    with pytest.raises(ValueError, match="loss"):
        fit_superellipse(np.zeros((10, 2)), loss="nope")


@pytest.mark.parametrize("loss", ["linear", "huber", "soft_l1", "cauchy", "arctan"])
def test_robust_rho_derivative_matches_finite_difference(loss):
    from perception._fit_kernels import LOSS_CODES, _rho_drho

    z = np.linspace(0.01, 9.0, 50)
    code = LOSS_CODES[loss]
    rho, drho = np.array([_rho_drho(v, code) for v in z]).T
    h = 1e-6
    fd = np.array([(_rho_drho(v + h, code)[0] - _rho_drho(v - h, code)[0]) / (2 * h) for v in z])
    np.testing.assert_allclose(drho, fd, rtol=1e-5, atol=1e-8)
    assert np.all(rho >= 0) and np.all(np.diff(rho) > 0)


def test_box_eps_at_bound_converges_regression():
    """With the exponent parameter unbounded, box outlines crept towards eps -> 0.05 for the
    whole iteration budget (reported as not converged); it is held at its bound now."""
    t = Superellipse(0.04, 0.025, 0.05, (0.1, 0.0), 0.2)
    res = fit_superellipse(t.sample_boundary(160))
    assert res.success
    assert abs(res.sq.eps - 0.05) < 1e-3 and footprint_iou(res.sq, t) > 0.995
