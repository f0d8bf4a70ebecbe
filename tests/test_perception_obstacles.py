"""Obstacles handed to the planner contain the true footprints (perception._obstacles)."""

import numpy as np
import pytest

from perception import add_depth_noise, perceive
from perception._containment import stick_out
from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse
from retrieval.geometry._enclose import enclose, enclose_batch, hull_points
from tests._fixtures_perception import SCENES, K, T, cached_render

# Analytic prisms: vertical walls, no hidden back, so everything seen is the footprint and
# the bound is one raster step of the measure (0.25 mm) plus the superellipse sampling.
PRISM_BOUND = 0.0005


def _truth_polygons(prism, n=256):
    return [prism.footprint.sample_boundary(n)]


def _worst(prisms, obstacles):
    return max(stick_out(_truth_polygons(p), obstacles)[0] for p in prisms)


@pytest.mark.parametrize("key", ["aspect1", "aspect2.5", "aspect5", "occluded"])
@pytest.mark.parametrize("noise", [0.0, 0.002])
def test_obstacles_contain_every_true_footprint(key, noise):
    prisms = SCENES[key]()
    depth = add_depth_noise(cached_render(key), noise, 0.0, np.random.default_rng(3))
    res = perceive(depth, K, T)
    assert len(res.obstacles) >= len(prisms)
    assert len(res.obstacle_owner) == len(res.obstacles)
    bound = PRISM_BOUND if key != "occluded" else 0.003  # a neighbour hides part of it
    assert _worst(prisms, res.obstacles) <= bound
    # Every object hands over at least one part, and its parts contain its observed outline.
    for o in res.objects:
        assert o.parts
        if len(o.contour):
            inside = np.zeros(len(o.contour), bool)
            for s in o.parts:
                inside |= s.gauge(o.contour) <= 1.0 + 1e-9
            assert inside.all()


def test_containment_check_fails_on_obstacles_that_let_a_footprint_stick_out():
    """The measure the containment tests rely on: shrink the obstacles by 6 mm and it must
    report a stick-out above the bound (else a broken obstacle set would pass)."""
    prisms = SCENES["aspect2.5"]()
    res = perceive(cached_render("aspect2.5"), K, T)
    ok = _worst(prisms, res.obstacles)
    assert ok <= PRISM_BOUND
    shrunk = [
        Superellipse(max(s.a - 0.006, 1e-3), max(s.b - 0.006, 1e-3), s.eps, s.center, s.theta)
        for s in res.obstacles
    ]
    assert _worst(prisms, shrunk) > 0.002
    # The fitted top-face superellipses alone (the old hand-over) are not safe either: a
    # least-squares fit leaves part of the outline outside.
    assert _worst(prisms, res.superellipses) > ok
    # Dropping an object's obstacle leaves its whole footprint out.
    assert _worst(prisms, res.obstacles[1:]) > 0.01


def test_stick_out_measure_is_exact_to_a_raster_step():
    box = Superellipse(0.03, 0.02, 0.1, (0.0, 0.0), 0.0)
    poly = [np.array([[-0.03, -0.02], [0.03, -0.02], [0.03, 0.02], [-0.03, 0.02]])]
    big = Superellipse(0.05, 0.04, 0.1, (0.0, 0.0), 0.0)
    assert stick_out(poly, [big])[0] == 0.0
    # A box shifted 4 mm to the right leaves 4 mm of the footprint out on the left.
    shifted = Superellipse(0.035, 0.025, 0.1, (0.009, 0.0), 0.0)
    assert abs(stick_out(poly, [shifted])[0] - 0.004) < 0.0005
    assert stick_out(poly, [box])[0] < 0.0015  # eps = 0.1 rounds the corners by 1.25 mm


def test_enclose_contains_its_points_and_is_tight():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = rng.uniform(0.01, 0.05, 2)
        sq = Superellipse(
            a, b, rng.uniform(0.1, 1.5), tuple(rng.uniform(-0.1, 0.1, 2)), rng.uniform(-3, 3)
        )
        pts = sq.sample_boundary(150) + rng.normal(0, 3e-4, (150, 2))
        e = enclose(hull_points(pts), [sq])
        assert np.all(e.gauge(pts) <= 1.0 + 1e-9)
        assert e.area() < 1.25 * sq.area()
    # Several sets in one call give what each alone gives.
    sets = [hull_points(rng.normal(0, 0.02, (40, 2))) for _ in range(3)]
    together = enclose_batch(sets)
    for s, e in zip(sets, together, strict=True):
        alone = enclose(s)
        assert abs(alone.area() - e.area()) < 1e-12
        assert np.all(e.gauge(s) <= 1 + 1e-9)
    with pytest.raises(ValidationError, match=r"point_sets\[0\]"):
        enclose_batch([np.zeros((0, 2))])


def test_mug_with_handle_is_split_into_parts():
    """One superellipse is a poor model of a disk with a handle: the object hands over a small
    union of parts that contains it, with less area than one enclosing superellipse."""
    from perception._obstacles import object_obstacles

    rng = np.random.default_rng(1)
    body = Superellipse(0.03, 0.03, 1.0, (0.0, 0.0), 0.0)
    inside = rng.uniform(-0.03, 0.03, (6000, 2))
    disk = inside[body.gauge(inside) <= 1]
    handle = np.c_[rng.uniform(0.03, 0.055, 600), rng.uniform(-0.004, 0.004, 600)]
    pts = np.concatenate([disk, handle])
    area = np.pi * 0.03**2 + 0.025 * 0.008
    obj = {"uv": pts, "dir": np.array([1.0, 0.0]), "ext": 0.0, "delta": 0.002, "start": None}
    parts = object_obstacles([obj], [area])[0]
    assert len(parts) >= 2
    covered = np.zeros(len(pts), bool)
    for s in parts:
        covered |= s.gauge(pts) <= 1 + 1e-9
    assert covered.all()
    one = enclose(hull_points(pts))
    assert sum(s.area() for s in parts) < one.area()


def test_flagged_fit_is_replaced_by_the_fallback():
    """A segment whose top-face fit is flagged for its shape is not handed over as that fit:
    its quality says ``fallback`` and its parts still contain its outline."""
    res = perceive(
        add_depth_noise(cached_render("occluded"), 0.002, 0.0, np.random.default_rng(2)), K, T
    )
    for o in res.objects:
        reasons = o.quality.reason.split(";")
        if {"shape_mismatch", "rms", "not_converged"} & set(reasons):
            assert "fallback" in reasons and o.quality.flagged


def _dome(rng, r=0.03, h=0.04, n=3000):
    """Points of a dome (highest at its middle) standing on the plane at the origin."""
    p = rng.uniform(-r, r, (n, 2))
    p = p[np.hypot(*p.T) <= r]
    return p, h * np.sqrt(np.clip(1.0 - (np.hypot(*p.T) / r) ** 2, 0.0, 1.0))


def test_shadow_reach_equals_ray_casting():
    """How far the object's own shadow reaches beyond its far side: each point's camera ray
    met with the plane by explicit 3-D intersection, the farthest along the view."""
    from perception._obstacles import _shadow_reach

    rng = np.random.default_rng(3)
    uv, h = _dome(rng)
    cam_uv, cam_h = np.array([0.0, -0.35]), 0.5
    d = np.array([0.0, 1.0])
    t_far = float((uv @ d).max())
    cam = np.r_[cam_uv, cam_h]
    ground = []
    for p, z in zip(uv, h, strict=True):
        ray = np.r_[p, z] - cam
        ground.append((cam + (-cam_h / ray[2]) * ray)[:2])
    want = float((np.array(ground) @ d).max()) - t_far
    assert _shadow_reach(uv, h, cam_uv, cam_h, d, t_far) == pytest.approx(want, abs=1e-12)
    # A dome hides less than a box of its height would (its top is at its middle).
    box_shadow = 0.04 * 0.35 / (0.5 - 0.02)
    assert 0.0 < want < 0.5 * box_shadow
