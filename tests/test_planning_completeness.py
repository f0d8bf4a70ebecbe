"""The complete stage behind the roadmap: escalation, certified moves, endpoint rules.

Each test pins one failure of the roadmap-only planner: it fails (or names a cause it did not
prove) if the escalation, the certified lattice or the endpoint rule is reverted.
"""

from __future__ import annotations

import numpy as np
import pytest

from retrieval.planning import REASONS, builtin_scenario, plan
from retrieval.planning._cspace import _exact_clearance, lower_bound_clearance
from retrieval.planning._lattice import lattice_search
from retrieval.validation import check_path
from tests._fixtures_planning import (
    goal_touching_scene,
    independent_check_2d,
    independent_check_3d,
    random_scene_2d,
    random_scene_3d,
    side_gap_pocket,
    wall_touching_start_scene,
)


def test_robot_must_turn_through_a_low_window_the_roadmap_alone_fails():
    scn = side_gap_pocket(0.14)
    p = plan(scn)
    assert p.ok, p.message
    assert p.details["stage"] == "lattice"
    assert p.details["roadmap_failure"]["reason"] in ("no_path", "validation_failed")
    ok, why = independent_check_2d(scn, p.poses, n_boundary=300, step=1e-3)
    assert ok, why
    dense = check_path(scn, p.poses)
    assert dense.ok and dense.min_body_clearance > 0.0
    # It really turned: start and goal are upright, and it left the pocket tilted by > 20 deg.
    assert np.ptp(p.poses[:, 2]) > np.deg2rad(20.0)


def test_window_lower_than_anything_that_fits_is_no_path_with_the_bound_not_a_cause():
    # 100 mm window, 40 mm robot: the inscribed disk passes, so no certificate can exist; the
    # lattice finds nothing at its finest level. The failure names the bound, not a cause.
    p = plan(side_gap_pocket(0.10))
    assert p.status == "failure"
    assert p.reason == "no_path"
    assert "lattice searched to" in p.message and "mm" in p.message


def test_goal_touching_an_obstacle_is_goal_in_collision():
    p = plan(goal_touching_scene())
    assert p.reason == "goal_in_collision"


def test_start_touching_the_workspace_wall_plans_off_the_wall():
    scn = wall_touching_start_scene()
    lo, _ = scn.robot_at(scn.start).bounds()
    assert abs(lo[0]) < 1e-12  # touching, not inside with a gap
    p = plan(scn)
    assert p.ok, p.message
    assert check_path(scn, p.poses).ok


@pytest.mark.parametrize("seed", range(12))
def test_straight_free_move_is_never_a_failure(seed):
    """Whenever the straight move from start to goal passes the exact check, the plan
    succeeds (whichever stage finds it)."""
    scn = random_scene_2d(500 + seed, n_obstacles=8)
    if not check_path(scn, np.array([scn.start, list(scn.goal[:2]) + [scn.start[2]]])).ok:
        scn = scn.replace(goal=tuple(scn.start[:2] + 0.02 * np.array([1.0, 0.0])))
        if not check_path(scn, np.array([scn.start, list(scn.goal) + [scn.start[2]]])).ok:
            pytest.skip("no straight free move in this scene")
    p = plan(scn)
    assert p.ok, p.message


@pytest.mark.parametrize("seed", range(6))
def test_lattice_paths_are_collision_free_by_the_independent_check(seed):
    scn = random_scene_2d(700 + seed, n_obstacles=10)
    res = lattice_search(scn, max_cells=4_000_000)
    if res.poses is None:
        assert res.exhausted in ("resolution", "cells", "time")
        return
    ok, why = independent_check_2d(scn, res.poses, n_boundary=300, step=1e-3)
    assert ok, why


def test_lattice_path_3d_is_collision_free_by_the_independent_check():
    scn = builtin_scenario("trap-3d")
    res = lattice_search(scn)
    assert res.poses is not None
    ok, why = independent_check_3d(scn, res.poses)
    assert ok, why


@pytest.mark.parametrize("dim", [2, 3])
def test_lower_bound_never_exceeds_the_exact_clearance(dim):
    rng = np.random.default_rng(dim)
    for seed in range(4):
        scn = random_scene_2d(seed, 12) if dim == 2 else random_scene_3d(seed, 12)
        n = 150
        pos = scn.lower + rng.random((n, dim)) * (scn.upper - scn.lower)
        if dim == 2:
            P = np.column_stack([pos, rng.uniform(-4, 4, n)])
        else:
            q = rng.normal(size=(n, 4))
            P = np.column_stack([pos, q / np.linalg.norm(q, axis=1, keepdims=True)])
        lb = lower_bound_clearance(scn, P)
        ex = _exact_clearance(scn, P)
        # GJK's own bracket is 1e-8 relative; the bound must never be above the exact value.
        assert np.all(lb <= ex + 1e-8 * float(np.max(scn.upper - scn.lower)))
        # ... and tight near contact, where it decides: within 0.05 mm of exact for the 10 mm
        # shelf object, 5 mm for the 0.2 m drone (sparser directions in 3D).
        close = (ex > 0) & (ex < 5 * float(np.min(scn.robot.axes)))
        tol = 5e-5 if dim == 2 else 5e-3
        assert np.all(ex[close] - lb[close] < tol)


def test_every_failure_reason_is_typed():
    p = plan(side_gap_pocket(0.10), time_limit=0.05)
    assert p.reason in REASONS


def test_regression_goal_heading_met_modulo_pi_is_not_a_half_turn():
    # The lattice meets a given goal heading modulo pi (the body is symmetric); it once added
    # the half turn to the last move instead of removing it, rotating the body by pi in a
    # 2 mm move next to a wall (the exact check caught it: "leaves the workspace").
    from tests._fixtures_planning import scene_2d

    scn = scene_2d([], [0.5, 0.5, 0.3], [0.52, 0.501, 0.3 + np.pi], robot=(0.1, 0.02, 1.0))
    res = lattice_search(scn)
    assert res.poses is not None
    assert np.ptp(res.poses[:, 2]) < 1e-9
    assert check_path(scn, res.poses).ok


def test_escalate_false_is_the_roadmap_alone():
    scn = side_gap_pocket(0.14)
    p = plan(scn, escalate=False)
    assert p.status == "failure" and p.reason in ("no_path", "validation_failed")
    assert "stage" not in p.details or p.details["stage"] == "roadmap"


def test_diamond_obstacles_eps_2_plan_and_validate():
    # eps = 2 (the convex diamond, used in published demo scenes) is accepted end to end: a
    # row of diamonds whose tips leave 60 mm gaps for the 40 mm wide robot.
    from tests._fixtures_planning import scene_2d

    diamonds = [
        {"shape": "superellipse", "a": 0.07, "b": 0.07, "eps": 2.0, "center": [0.5, y]}
        for y in (0.1, 0.3, 0.5, 0.7, 0.9)
    ]
    scn = scene_2d(diamonds, [0.2, 0.4, 0.0], [0.8, 0.6, 0.0], robot=(0.1, 0.02, 1.0))
    p = plan(scn)
    assert p.ok, p.message
    ok, why = independent_check_2d(scn, p.poses, n_boundary=300, step=1e-3)
    assert ok, why
    # It crosses the row at x = 0.5 through a gap between two tips (y = 0.2, 0.4, 0.6, 0.8).
    from retrieval.validation import densify

    D = densify(p.poses, 2, 1e-3)
    cross = D[np.abs(D[:, 0] - 0.5) < 2e-3, 1]
    assert len(cross) and np.all(np.min(np.abs(cross[:, None] - [0.2, 0.4, 0.6, 0.8]), 1) < 0.01)
