"""The elastic-band tightening: shorter paths, never less clear (retrieval/planning/_tighten.py)."""

from __future__ import annotations

import numpy as np
import pytest

from retrieval.benchmark import get_planner
from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse, Superquadric
from retrieval.planning import builtin_scenario, plan
from retrieval.planning._tighten import tighten_path
from retrieval.validation import check_path, path_metrics
from tests._fixtures_planning import (
    _box,
    independent_check_2d,
    independent_check_3d,
    random_scene_2d,
    random_scene_3d,
    scene_2d,
)

PAPER_SCENES = [
    "paper-narrow-2d",
    "t-block-2d",
    "u-block-2d",
    "pillars-3d",
    "trap-3d",
    "complex-3d",
    "common-3d",
]


def _grown(scn, delta):
    """The scenario with the robot's semi-axes grown by ``delta``: a body keeping clearance
    >= delta keeps this grown body (which lies inside its delta-offset) off every obstacle. The
    walls move out by ``delta`` too (the clearance floor is the obstacles'; the walls only
    bound the body)."""
    r = scn.robot
    if scn.dim == 2:
        robot = Superellipse(r.a + delta, r.b + delta, r.eps, r.center, r.theta)
    else:
        robot = Superquadric(tuple(np.add(r.axes, delta)), r.eps1, r.eps2, r.center, r.quaternion)
    return scn.replace(
        robot=robot,
        workspace_lower=tuple(scn.lower - delta),
        workspace_upper=tuple(scn.upper + delta),
    )


def _independent(scn, poses):
    return independent_check_2d(scn, poses) if scn.dim == 2 else independent_check_3d(scn, poses)


@pytest.mark.parametrize("dim,seed", [(2, s) for s in range(4)] + [(3, s) for s in range(4)])
def test_tightened_path_is_shorter_and_keeps_the_floor(dim, seed):
    scn = random_scene_2d(seed, 8) if dim == 2 else random_scene_3d(seed, 10)
    base = plan(scn, tighten=False, escalate=False)
    if not base.ok:
        pytest.skip("the roadmap alone finds no route here")
    c0 = base.check.min_body_clearance
    tight, info = tighten_path(scn, base.poses, c0)
    assert np.allclose(tight[0], base.poses[0]) and np.allclose(tight[-1], base.poses[-1])
    arc0 = path_metrics(base.poses, dim)["arc_length"]
    assert path_metrics(tight, dim)["arc_length"] <= arc0 + 1e-12
    chk = check_path(scn, tight)
    assert chk.ok, chk.reason
    assert chk.min_body_clearance >= c0 - 2.0 * chk.certified_tol
    # Independently of the bubbles and of the exact distance: the robot grown by 90% of the
    # floor still collides with nothing along the tightened path.
    ok, why = _independent(_grown(scn, 0.9 * c0), tight)
    assert ok, why
    assert info["evaluations"] > 0


def thin_wall_scene():
    """A 4 mm wall from the floor to 0.8 m between start and goal: the route runs over its top,
    the straight line (what an unchecked pull would converge to) cuts through it."""
    wall = _box(0.5, 0.4, 0.002, 0.4)
    return scene_2d([wall], (0.2, 0.2, 0.0), (0.8, 0.2), robot=(0.03, 0.01, 1.0), name="wall")


def test_tightening_does_not_cut_through_a_thin_wall():
    scn = thin_wall_scene()
    base = plan(scn, tighten=False, escalate=False)
    assert base.ok
    c0 = base.check.min_body_clearance
    tight, _ = tighten_path(scn, base.poses, c0)
    # It did pull: the path is shorter, still going over the wall's top at y >= 0.8 m.
    assert path_metrics(tight, 2)["arc_length"] < 0.95 * base.arc_length
    over = tight[np.argmin(np.abs(tight[:, 0] - 0.5)), 1]
    assert over > 0.8
    ok, why = independent_check_2d(_grown(scn, 0.9 * c0), tight)
    assert ok, why


def test_plan_reports_the_tightening_and_it_shortens():
    on = plan("t-block-2d")
    off = plan("t-block-2d", tighten=False)
    assert on.ok and off.ok
    t = on.details["tightened"]
    assert t["arc_after"] == pytest.approx(on.arc_length, rel=1e-12)
    assert on.arc_length < t["arc_before"]
    assert on.arc_length < off.arc_length
    assert on.min_distance >= off.min_distance - 2.0 * off.check.certified_tol
    assert off.details["tightened"] is None


@pytest.mark.parametrize("bad", ["yes", 1, None])
def test_tighten_option_is_a_named_error(bad):
    with pytest.raises(ValidationError) as e:
        plan("t-block-2d", tighten=bad)
    assert "tighten" in str(e.value)


@pytest.mark.parametrize("name", PAPER_SCENES)
def test_paper_scene_arc_within_1_3_of_astar_and_clearance_not_below(name):
    # Issue 16's target on each scene's own start and goal (the benchmark adds random trials).
    scn = builtin_scenario(name)
    ours = plan(scn)
    astar = get_planner("astar")(scn, time_limit=60.0)
    assert ours.ok and astar.status == "success"
    a = check_path(scn, astar.poses)
    assert a.ok
    assert ours.arc_length <= 1.3 * path_metrics(astar.poses, scn.dim)["arc_length"]
    assert ours.min_distance >= a.min_body_clearance - 1e-3


@pytest.mark.parametrize("dim", [2, 3])
def test_displacement_bound_covers_every_body_point_along_the_move(dim):
    # The bubble certificate's premise: along the interpolated move A -> B, the pose at
    # fraction t displaces no body point by more than t * bound from A (and (1 - t) * bound
    # from B). Brute force over boundary samples of a 1:10 body at 41 fractions.
    from retrieval.planning._tighten import _displacement, _interpolate
    from retrieval.validation import pose_rotations

    rng = np.random.default_rng(7)
    if dim == 2:
        body = Superellipse(0.1, 0.01, 0.5)
        pts = body.sample_boundary(400)
        A = np.c_[rng.uniform(0, 1, (30, 2)), rng.uniform(-np.pi, np.pi, 30)]
        B = A + np.c_[rng.normal(0, 0.05, (30, 2)), rng.normal(0, 1.0, 30)]
    else:
        body = Superquadric((0.6, 0.1, 0.05), 0.5, 1.0)
        pts = body.sample_boundary(800)
        q = rng.normal(size=(60, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        A = np.c_[rng.uniform(0, 10, (30, 3)), q[:30]]
        B = np.c_[A[:, :3] + rng.normal(0, 0.3, (30, 3)), q[30:]]
    rho = body.bounding_radius
    bound = _displacement(A, B, dim, rho)
    local = pts - np.asarray(body.center)
    RA = pose_rotations(A, dim)
    xa = np.einsum("nij,kj->nki", RA, local) + A[:, None, :dim]
    for t in np.linspace(0, 1, 41):
        Pt = _interpolate(A, B, np.full(len(A), t), dim)
        xt = np.einsum("nij,kj->nki", pose_rotations(Pt, dim), local) + Pt[:, None, :dim]
        moved = np.linalg.norm(xt - xa, axis=2).max(axis=1)
        assert np.all(moved <= t * bound * (1 + 1e-9) + 1e-12)
