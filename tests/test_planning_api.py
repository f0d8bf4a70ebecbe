"""Planner API: options, failures, JSON, multi-query, CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from retrieval.errors import ValidationError
from retrieval.planning import REASONS, build_roadmap, builtin_scenario, plan


def test_bad_options_raise_validation_error_naming_the_field():
    scn = builtin_scenario("t-block-2d")
    for kw, field in (
        ({"growth": "huge"}, "growth"),
        ({"cluster_cells": "x"}, "cluster_cells"),
        ({"safety_margin": -1.0}, "safety_margin"),
        ({"max_step": 0.0}, "max_step"),
    ):
        with pytest.raises(ValidationError) as e:
            plan(scn, **kw)
        assert e.value.field == field


@pytest.mark.parametrize(
    "change, reason",
    [
        ({"start": (0.25, 0.16, 0.0)}, "start_in_collision"),
        ({"start": (0.01, 0.2, 0.0)}, "start_outside_workspace"),
        ({"goal": (0.25, 0.27)}, "goal_in_collision"),
        ({"goal": (0.6, 0.2)}, "goal_outside_workspace"),
    ],
)
def test_endpoint_failures_are_typed(change, reason):
    scn = builtin_scenario("t-block-2d").replace(**change)
    p = plan(scn)
    assert p.status == "failure" and p.reason == reason
    assert p.reason in REASONS and len(p.poses) == 0


def test_multi_query_reuses_the_roadmap():
    scn = builtin_scenario("t-block-2d")
    rm = build_roadmap(scn)
    n_edges = rm.G.number_of_edges()
    a = rm.query(scn.start, scn.goal)
    b = rm.query((0.05, 0.35, 0.0), (0.45, 0.05))
    assert a.ok and b.ok, (a.message, b.message)
    assert rm.G.number_of_edges() == n_edges  # queries do not change the roadmap
    assert np.allclose(b.poses[0], (0.05, 0.35, 0.0))
    assert np.allclose(b.poses[-1, :2], (0.45, 0.05))


def test_shortcut_does_not_lengthen_and_reports_turning():
    scn = builtin_scenario("t-block-2d")
    on = plan(scn, smoothing=False)
    off = plan(scn, smoothing=False, shortcut=False)
    assert on.ok and off.ok
    assert on.arc_length <= off.arc_length + 1e-9
    assert on.total_turning == pytest.approx(np.abs(np.diff(on.poses[:, 2])).sum())
    assert on.smoothing in ("shortcut", "raw")


def test_to_dict_is_json_with_the_issue_fields():
    p = plan(builtin_scenario("t-block-2d"))
    d = json.loads(json.dumps(p.to_dict()))
    for k in (
        "status",
        "reason",
        "planner",
        "poses",
        "arc_length",
        "min_distance",
        "min_distance_point",
        "timing_s",
        "scenario",
    ):
        assert k in d
    assert d["planner"] == "sq-voronoi"
    assert np.asarray(d["poses"]).shape[1] == 3
    assert "total" in d["timing_s"] and "cells" in d["timing_s"]
    assert d["scenario"]["name"] == "t-block-2d"


def test_diagram_holds_cells_hyperplanes_and_graph():
    p = plan(builtin_scenario("u-block-2d"))
    dg = p.diagram
    assert dg.cells and dg.hyperplanes and dg.graph.number_of_edges() > 0
    assert [0, 1, 2] in dg.clusters  # the U's three merged boxes
    for hp in dg.hyperplanes:
        assert abs(np.linalg.norm(hp.normal) - 1) < 1e-9
    for c in dg.cells:
        A, b = c.halfspaces[:, :-1], c.halfspaces[:, -1]
        assert np.all(A @ c.vertices.T + b[:, None] <= 1e-9)


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "retrieval", "plan", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_cli_exit_codes(tmp_path):
    out = tmp_path / "p.json"
    r = _cli("t-block-2d", "--json", str(out))
    assert r.returncode == 0, r.stderr
    assert json.loads(out.read_text())["status"] == "success"
    r = _cli("blocked-gap-2d", "--json", str(out))
    assert r.returncode == 1
    assert json.loads(out.read_text())["reason"] == "passage_too_narrow"
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps(
            {
                "dim": 2,
                "workspace": {"lower": [0, 0], "upper": [1, 1]},
                "robot": {"a": 0.1, "b": 0.05, "eps": 3},
                "start": [0.5, 0.5, 0],
                "goal": [0.2, 0.2],
            }
        )
    )
    r = _cli(str(bad), "--json", str(out))
    assert r.returncode == 2 and "robot.eps" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_time_limit_is_a_typed_failure():
    p = plan(builtin_scenario("maze-2d"), time_limit=1e-4)
    assert p.status == "failure" and p.reason == "time_limit"


def test_non_scenario_input_is_a_validation_error():
    with pytest.raises(ValidationError) as e:
        plan(42)
    assert e.value.field == "scenario"


def test_regression_failed_turns_are_no_path_not_narrow_gap():
    # Pinned: when every roadmap route fails only the robot-body check (turns in a tight spot),
    # the diagnosis used to report "passage_too_narrow" without naming any gap. Now a cause
    # comes only with a certificate, and this scene is solved by the complete stage.
    from tests._fixtures_planning import independent_check_2d, random_scene_2d

    scn = random_scene_2d(101, n_obstacles=5)
    p = plan(scn)
    if p.ok:
        assert independent_check_2d(scn, p.poses, n_boundary=200, step=2e-3)[0]
    elif p.reason == "passage_too_narrow":
        assert p.details["certificate"]["obstacles"]
    else:
        assert p.reason == "no_path" and "none proven impossible" in p.message


def test_time_limit_is_enforced_inside_orientation_regression():
    """The limit used to be polled only between stages: complex-3d ran 31 s with a 10 s limit
    and was returned as a success."""
    from retrieval.planning import builtin_scenario, plan

    p = plan(builtin_scenario("complex-3d"), time_limit=0.01)
    assert p.status == "failure" and p.reason == "time_limit"


def test_pillars_goal_off_the_gap_axis_regression():
    """Cells were clipped to the workspace itself: pillars spanning floor to ceiling left only
    wall vertices, every roadmap edge was pruned, and only a straight start-goal link through
    the gap could succeed (the benchmark's random goals failed 9 times in 10)."""
    from retrieval.planning import build_roadmap, builtin_scenario

    scn = builtin_scenario("pillars-3d")
    rm = build_roadmap(scn)
    assert rm.G_free.number_of_edges() > 0
    for goal in [(15.87, 7.51, 5.22), (16.0, 2.0, 2.0), (15.0, 4.0, 7.0)]:
        p = rm.query(scn.start, goal)
        assert p.status == "success", (goal, p.reason, p.message)
        assert p.check.ok


@pytest.mark.parametrize("name, margin", [("u-block-2d", 0.004), ("paper-narrow-2d", 0.004)])
def test_safety_margin_is_kept_by_the_returned_path(name, margin):
    """Smoothing used to cut into the requested margin (an episode got 1.7 mm with 4 mm asked
    for): a path inside the margin is only accepted when nothing better is found, and says so."""
    from retrieval.planning import builtin_scenario, plan

    p = plan(builtin_scenario(name), safety_margin=margin)
    assert p.status == "success"
    assert p.min_distance >= margin - 1e-5 or "inside margin" in p.smoothing
    assert "inside margin" not in p.smoothing
