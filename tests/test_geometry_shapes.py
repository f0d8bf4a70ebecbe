"""Superquadric value types: validation, the inside-outside function, sampling, normals, growth."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from retrieval.errors import ValidationError
from retrieval.geometry import (
    Offset,
    Superellipse,
    Superquadric,
    exp_so3,
    grow,
    log_so3,
    point_distances,
    sq_from_dict,
)
from tests._fixtures_geometry import random_superellipse, random_superquadric, ref_F_world

eps_st = st.floats(0.05, 1.9)
axis_st = st.floats(0.01, 2.0)
angle_st = st.floats(-np.pi, np.pi)
coord_st = st.floats(-3.0, 3.0)


@st.composite
def superellipses(draw):
    return Superellipse(
        draw(axis_st), draw(axis_st), draw(eps_st), (draw(coord_st), draw(coord_st)), draw(angle_st)
    )


@st.composite
def superquadrics(draw):
    q = np.array([draw(st.floats(-1, 1)) for _ in range(4)])
    if np.linalg.norm(q) < 1e-3:
        q = np.array([0.0, 0.0, 0.0, 1.0])
    return Superquadric(
        (draw(axis_st), draw(axis_st), draw(axis_st)),
        draw(eps_st),
        draw(eps_st),
        (draw(coord_st), draw(coord_st), draw(coord_st)),
        tuple(q),
    )


@settings(max_examples=60, deadline=None)
@given(st.one_of(superellipses(), superquadrics()))
def test_F_negative_at_centre_zero_on_boundary(sq):
    assert sq.inside_outside(sq.position) == pytest.approx(-1.0)
    pts = sq.sample_boundary(200)
    assert np.max(np.abs(sq.inside_outside(pts))) < 1e-9
    # The same points under an independent implementation of the paper's F.
    assert np.max(np.abs(ref_F_world(sq, pts))) < 1e-7


@settings(max_examples=40, deadline=None)
@given(st.one_of(superellipses(), superquadrics()))
def test_normals_are_outward_and_orthogonal_to_the_surface(sq):
    pts = sq.sample_boundary(100)
    n = sq.normals(pts)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    h = 1e-6 * np.min(sq.axes)
    assert np.all(sq.inside_outside(pts + h * n) > 0)
    # The point attains the support value along its normal (convexity). The support *point* is
    # not compared: on the near-flat faces of box-like shapes it is ill-conditioned.
    h, _ = sq.support(n)
    assert np.allclose(h, np.einsum("ij,ij->i", n, pts), atol=1e-9 * np.max(sq.axes))


def test_F_does_not_overflow_for_tiny_eps_far_away():
    sq = Superellipse(0.01, 0.02, 0.05)
    with np.errstate(all="raise"):
        F = sq.inside_outside(np.array([[1e6, -1e7], [1e3, 0.0]]))
    assert np.all(np.isfinite(F)) and np.all(F > 0)
    assert F[0] >= F[1]  # order survives the saturation


def test_arc_sampling_is_near_uniform_where_param_sampling_bunches():
    box = Superellipse(1.0, 0.5, 0.1)
    arc = box.sample_boundary(400)
    par = box.sample_boundary(400, method="param")
    gaps_arc = np.linalg.norm(np.diff(np.vstack([arc, arc[:1]]), axis=0), axis=1)
    gaps_par = np.linalg.norm(np.diff(np.vstack([par, par[:1]]), axis=0), axis=1)
    assert gaps_arc.max() / gaps_arc.min() < 1.05
    assert gaps_par.max() / gaps_par.min() > 50


def test_bounds_are_tight():
    rng = np.random.default_rng(3)
    for sq in [random_superellipse(rng) for _ in range(10)] + [
        random_superquadric(rng) for _ in range(10)
    ]:
        lo, hi = sq.bounds()
        pts = sq.sample_boundary(20000)
        assert np.all(pts >= lo - 1e-9) and np.all(pts <= hi + 1e-9)
        assert np.allclose(pts.min(0), lo, atol=0.02 * np.max(sq.axes))
        assert np.allclose(pts.max(0), hi, atol=0.02 * np.max(sq.axes))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(a=-1, b=1, eps=1), "axes"),
        (dict(a=1, b=float("nan"), eps=1), "axes"),
        (dict(a=1, b=1, eps=2.0 + 1e-9), "eps"),
        (dict(a=1, b=1, eps=0.0), "eps"),
        (dict(a=1, b=1, eps=1, center=(0, 0, 0)), "center"),
    ],
)
def test_bad_parameters_name_the_field(kwargs, field):
    with pytest.raises(ValidationError) as e:
        Superellipse(**kwargs)
    assert e.value.field == field


def test_superquadric_validation_and_dict_round_trip():
    with pytest.raises(ValidationError, match="eps2"):
        Superquadric((1, 1, 1), 1.0, 2.5)
    with pytest.raises(ValidationError, match="axes"):
        Superquadric((1, 1), 1.0, 1.0)
    sq = Superquadric((1, 2, 3), 0.3, 1.2, (1, 2, 3), (0.1, 0.2, 0.3, 0.9))
    assert sq_from_dict(sq.to_dict()) == sq
    with pytest.raises(ValidationError) as e:
        sq_from_dict({"shape": "superellipse", "a": 1, "b": 1}, where="obstacles[4]")
    assert e.value.field == "obstacles[4].eps"


def test_paper_growth_does_not_contain_exact_offset():
    """The documented counterexample: ellipse a = (2, 1), r = 0.3."""
    ell = Superellipse(2.0, 1.0, 1.0)
    exact = Offset(ell, 0.3)
    paper = grow(ell, 0.3, method="paper")
    pts = exact.sample_boundary(2000)
    F = paper.inside_outside(pts)
    assert np.any(F > 1e-4), "a + r was expected to miss some offset points"
    # ...while the exact offset points are at distance r from the ellipse, to round-off.
    d = point_distances(ell, pts)[:, 0]
    assert np.allclose(d, 0.3, atol=1e-6)


def test_offset_contains_and_bounds():
    sq = Superquadric((0.5, 0.2, 0.1), 0.3, 0.8)
    off = Offset(sq, 0.05)
    pts = off.sample_boundary(300)
    assert np.all(off.contains(pts, tol=1e-6))
    assert not np.any(off.contains(pts * 1.05 + 1e-3, tol=0.0) & (sq.gauge(pts * 1.05) > 1.2))
    lo, hi = off.bounds()
    assert np.allclose(hi - lo, 2 * (np.array([0.5, 0.2, 0.1]) + 0.05))
    with pytest.raises(ValidationError):
        Offset(sq, -1.0)


def test_log_exp_so3_round_trip():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(50, 3))
    w *= (rng.uniform(0, np.pi - 1e-3, 50) / np.linalg.norm(w, axis=1))[:, None]
    assert np.allclose(log_so3(exp_so3(w)), w, atol=1e-9)
