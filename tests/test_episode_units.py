"""Pure parts of the episode runner: matching, footprint errors, grasp following, report."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from retrieval.episode import (
    FAILURE_REASONS,
    EpisodeReport,
    build_planning_scenario,
    format_summary,
    match_objects,
    report_from_dict,
)
from retrieval.episode._runner import follow_grasp, footprint_errors
from retrieval.geometry import Superellipse, rot2
from retrieval.scenario import Scenario


def _shapes(rng, n):
    return [
        Superellipse(
            rng.uniform(0.02, 0.05),
            rng.uniform(0.01, 0.02),
            rng.uniform(0.2, 1.5),
            (0.1 * i, rng.uniform(-0.1, 0.1)),
            rng.uniform(-3, 3),
        )
        for i in range(n)
    ]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_match_objects_recovers_a_shuffled_noisy_assignment(seed):
    rng = np.random.default_rng(seed)
    true = _shapes(rng, 6)
    perm = rng.permutation(6)
    fitted = [
        true[k].with_pose(np.add(true[k].center, rng.normal(0, 0.003, 2)), true[k].theta)
        for k in perm
    ]
    pairs = match_objects(true, fitted)
    assert sorted(pairs) == sorted((int(perm[j]), j) for j in range(6))


def test_match_objects_gates_far_fits_and_handles_missing_objects():
    true = [Superellipse(0.03, 0.01, 1.0, (0, 0)), Superellipse(0.03, 0.01, 1.0, (0.2, 0))]
    fitted = [Superellipse(0.03, 0.01, 1.0, (0.2, 0.004)), Superellipse(0.03, 0.01, 1.0, (0.5, 0))]
    assert match_objects(true, fitted) == [(1, 0)]
    assert match_objects(true, []) == []


def test_footprint_errors_respect_superellipse_symmetries():
    s = Superellipse(0.04, 0.015, 0.6, (0.1, 0.2), 0.3)
    # a <-> b with theta + pi/2, and theta + pi, describe the same footprint.
    same = [
        Superellipse(0.015, 0.04, 0.6, (0.1, 0.2), 0.3 + math.pi / 2),
        Superellipse(0.04, 0.015, 0.6, (0.1, 0.2), 0.3 + math.pi),
    ]
    for f in same:
        e = footprint_errors(s, f)
        assert e["center"] < 1e-12 and e["angle"] < 1e-9 and e["axes"] < 1e-12
        assert e["outward"] < 1e-6 and e["iou"] > 0.98


def test_footprint_outward_error_is_the_uncovered_depth():
    true = Superellipse(0.04, 0.02, 1.0, (0, 0))
    small = Superellipse(0.035, 0.02, 1.0, (0, 0))
    e = footprint_errors(true, small)
    assert e["outward"] == pytest.approx(0.005, abs=2e-4)  # true tip 5 mm beyond the fit
    assert e["inward"] < 1e-6  # the fit lies inside the truth
    assert e["axes"] == pytest.approx(0.005)


@pytest.mark.parametrize("seed", [0, 1])
def test_follow_grasp_moves_the_true_object_rigidly_with_the_plan(seed):
    rng = np.random.default_rng(seed)
    f0 = np.array([0.1, -0.1, 0.4])
    t0 = f0 + np.array([0.003, -0.002, 0.05])
    P = np.vstack([f0, rng.uniform([-0.2, -0.2, -3], [0.5, 0.1, 3], (20, 3))])
    T = follow_grasp(P, f0, t0)
    assert np.allclose(T[0], t0)
    # The true object's pose in the fitted frame is the same at every step.
    rel = np.einsum("nji,nj->ni", rot2(P[:, 2]), T[:, :2] - P[:, :2])
    assert np.allclose(rel, rel[0]) and np.allclose(T[:, 2] - P[:, 2], t0[2] - f0[2])


def test_planning_scenario_uses_only_fitted_shapes_and_the_shelf_goal():
    shelf = Scenario(
        "s",
        2,
        (0, -0.3),
        (0.6, 0.03),
        Superellipse(0.05, 0.02, 1.0),
        (0.1, -0.1, 0.0),
        (0.55, -0.1),
        (Superellipse(0.02, 0.02, 1.0, (0.3, 0)),),
    )
    fitted = [
        Superellipse(0.03, 0.01, 0.5, (0.2, -0.2), 0.1),
        Superellipse(0.045, 0.021, 0.9, (0.11, -0.09), 0.05),
        Superellipse(0.02, 0.02, 1.0, (0.3, -0.05), 0.0),
    ]
    scn = build_planning_scenario(shelf, fitted, 1)
    assert scn.start == (0.11, -0.09, 0.05)
    assert (scn.robot.a, scn.robot.b, scn.robot.eps) == (0.045, 0.021, 0.9)
    assert scn.obstacles == (fitted[0], fitted[2])
    assert scn.goal == shelf.goal and scn.workspace_upper == shelf.workspace_upper


def test_report_round_trips_through_json_and_rejects_inconsistent_outcomes():
    r = EpisodeReport(
        success=False,
        reason="no_path",
        detail="passage_too_narrow",
        times={"total": 1.5, "plan": float("nan")},
        plan={"status": "failure"},
    )
    d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert d["times"]["plan"] is None
    r2 = report_from_dict(d)
    assert r2.reason == "no_path" and r2.detail == "passage_too_narrow"
    assert "FAILURE (no_path): passage_too_narrow" in format_summary(d)
    with pytest.raises(ValueError):
        EpisodeReport(success=True, reason="no_path")
    with pytest.raises(ValueError):
        EpisodeReport(success=False, reason="exploded")
    assert "contact_during_execution" in FAILURE_REASONS


def test_planned_body_takes_the_gripper_in_where_it_is_at_obstacle_height():
    """A gap that fits the held object but not the gripper: with the gripper in the planned
    body the robot is too wide for it, without it the object alone passes."""
    from retrieval.episode._runner import CARRY_LIFT, TOOL_RADIUS, planned_body
    from retrieval.geometry import Superellipse, distance
    from robots._scene import CARRY_LIFT as LIFT
    from robots._scene import TOOL_CLEARANCE
    from robots._urdf import CUP_RADIUS

    assert TOOL_RADIUS == CUP_RADIUS + TOOL_CLEARANCE and CARRY_LIFT == LIFT
    held = Superellipse(0.035, 0.010, 0.8, (0.10, -0.05), 0.3)
    assert planned_body(held) is held  # gripper above every obstacle: the object alone
    body = planned_body(held, tool_radius=TOOL_RADIUS)
    phi = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    disk = np.asarray(held.center) + TOOL_RADIUS * np.c_[np.cos(phi), np.sin(phi)]
    assert np.all(body.gauge(disk) <= 1 + 1e-9)
    assert np.all(body.gauge(held.sample_boundary(200)) <= 1 + 1e-9)
    # A 26 mm slot between two obstacles, across the object's minor axis: 20 mm object fits,
    # the 36 mm gripper does not.
    left = Superellipse(0.03, 0.03, 0.1, (0.10, -0.05 - 0.013 - 0.03), 0.0)
    right = Superellipse(0.03, 0.03, 0.1, (0.10, -0.05 + 0.013 + 0.03), 0.0)
    obj = held.with_pose(held.center, 0.0)
    moved_body = planned_body(obj, tool_radius=TOOL_RADIUS)
    assert distance(obj, left)[0] > 0 and distance(obj, right)[0] > 0
    assert distance(moved_body, left)[0] == 0 or distance(moved_body, right)[0] == 0
