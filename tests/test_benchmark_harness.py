"""The benchmark harness: scoring, the checker, planner table, runner, outputs, resume, CLI."""

from __future__ import annotations

import csv
import io
import json
import sqlite3

import numpy as np
import pytest

from retrieval.benchmark import (
    PLANNERS,
    BodyChecker,
    PlannerResult,
    get_planner,
    render_markdown,
    run_benchmark,
    score,
    sphere_robot,
    trial_scenarios,
    write_ompl_logs,
)
from retrieval.benchmark._report import CSV_FIELDS
from retrieval.errors import ValidationError
from retrieval.scenario import save_scenario
from retrieval.validation import body_clearances
from tests._fixtures_benchmark import colliding_path, slot_2d, slot_3d


def test_unknown_planner_error_lists_valid_names():
    with pytest.raises(ValidationError) as e:
        get_planner("rrt-star-typo")
    assert e.value.field == "planner"
    for name in PLANNERS:
        assert name in str(e.value)


def test_cli_unknown_planner_exits_2_with_names(tmp_path, capsys):
    from retrieval.cli import main

    scn = tmp_path / "slot.json"
    save_scenario(slot_2d(), scn)
    code = main(
        [
            "bench",
            "--suite",
            str(scn),
            "--planners",
            "sq-voronoi,nope",
            "--trials",
            "1",
            "--json",
            str(tmp_path / "o.json"),
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert "nope" in err and "rrtstar" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("make", [slot_2d, slot_3d])
def test_colliding_path_is_scored_as_failure_even_if_reported_success(make):
    scn = make()
    poses = colliding_path(scn)
    s = score(scn, PlannerResult("success", None, poses, 0.01, {}))
    assert s["success"] is False
    assert s["validated"] is False
    assert s["reason"].startswith("validation_failed")
    assert s["min_body_clearance"] == 0.0


def test_free_path_is_scored_as_success_with_metrics():
    scn = slot_2d()
    # Straight through the slot, robot aligned with it (long axis along x).
    poses = np.array([[0.08, 0.15, 0.0], [0.42, 0.15, 0.0]])
    scn = scn.replace(start=(0.08, 0.15, 0.0))
    s = score(scn, PlannerResult("success", None, poses, 0.01, {"first_solution_s": 0.005}))
    assert s["success"] is True, s
    assert s["arc_length"] == pytest.approx(0.34, abs=1e-9)
    # Slot 28 mm, body 20 mm wide, centred: 4 mm to either wall.
    assert s["min_body_clearance"] == pytest.approx(0.004, abs=2e-4)
    assert s["time_to_solution_s"] == 0.005


@pytest.mark.parametrize("make,n", [(slot_2d, 1500), (slot_3d, 600)])
def test_checker_never_calls_a_colliding_pose_free(make, n):
    scn = make()
    rng = np.random.default_rng(7)
    d = scn.dim
    pos = rng.uniform(scn.lower, scn.upper, (n, d))
    if d == 2:
        P = np.column_stack([pos, rng.uniform(-np.pi, np.pi, n)])
    else:
        from scipy.spatial.transform import Rotation

        P = np.column_stack([pos, Rotation.random(n, random_state=3).as_quat()])
    ch = BodyChecker(scn, margin=0.0)
    lb = ch.lower_bound(P)
    exact = body_clearances(scn.robot, scn.obstacles, P, d).min(axis=1)
    assert np.all(lb <= exact + 1e-9)  # a certified lower bound
    from retrieval.validation import pose_rotations

    # Walls are half-spaces: the support gap is their exact distance.
    exact = np.minimum(exact, ch.wall_clearance(P[:, :d], pose_rotations(P, d)))
    valid = ch.valid(P)
    assert not np.any(valid & (exact <= 0.0))
    # Near-contact free poses are not lost in 2D (the bound is tight there).
    if d == 2:
        assert np.mean(valid[exact > 1e-3]) > 0.9


def test_motion_check_is_continuous():
    scn = slot_2d()
    ch = BodyChecker(scn, margin=0.0)
    # Both ends free, the straight motion crosses the wall below the slot.
    a, b = np.array([0.2, 0.05, 0.0]), np.array([0.3, 0.05, 0.0])
    assert ch.valid(np.stack([a, b])).all()
    assert not ch.motion_valid(a, b)
    # Aligned with the slot: free.
    assert ch.motion_valid(np.array([0.2, 0.15, 0.0]), np.array([0.3, 0.15, 0.0]))
    # Across the slot sideways (long axis 70 mm > 28 mm gap): blocked.
    assert not ch.motion_valid(np.array([0.2, 0.15, np.pi / 2]), np.array([0.3, 0.15, np.pi / 2]))


def test_trials_are_seeded_free_and_start_with_the_scene():
    scn = slot_2d()
    a = trial_scenarios(scn, 4, seed=3)
    b = trial_scenarios(scn, 4, seed=3)
    c = trial_scenarios(scn, 4, seed=4)
    assert a[0] is scn
    assert [t.start for t in a] == [t.start for t in b]
    assert [t.start for t in a[1:]] != [t.start for t in c[1:]]
    ch = BodyChecker(scn, margin=0.0)
    for t in a:
        assert ch.valid(np.asarray(t.start)[None])[0]
        assert len(t.goal) == 2  # the free goal orientation stays free
        # Start stays on the scene's start side of the wall.
        assert t.start[0] < 0.24


def test_astar_finds_a_validated_path_and_reports_its_lattice():
    scn = slot_2d().replace(start=(0.08, 0.15, 0.0))
    r = get_planner("astar")(scn, time_limit=60.0, resolution_m=0.004, headings=8)
    assert r.info["resolution_m"] == 0.004 and r.info["orientations"] == 8
    s = score(scn, r)
    assert s["success"], s


def test_sphere_fails_where_the_disk_does_not_fit_for_that_reason():
    # The circumscribed disk (70 mm) cannot enter the 28 mm slot; the body itself can.
    scn = slot_2d().replace(start=(0.08, 0.15, 0.0))
    r = get_planner("sphere")(scn, time_limit=30.0)
    assert r.status == "failure" and r.reason == "sphere_does_not_fit"
    assert r.info["sphere_radius_m"] == pytest.approx(sphere_robot(scn.robot).axes[0])
    wide = slot_2d(gap=0.09).replace(start=(0.08, 0.15, 0.0))
    r2 = get_planner("sphere")(wide, time_limit=30.0)
    assert score(wide, r2)["success"]


def _tiny(tmp_path, **kw):
    return run_benchmark(
        [slot_2d()],
        ["sphere", "astar"],
        trials=2,
        seed=1,
        time_limit=20.0,
        json_path=tmp_path / "r.json",
        progress=False,
        **kw,
    )


def test_tiny_suite_end_to_end_schema(tmp_path):
    doc = _tiny(tmp_path)
    disk = json.loads((tmp_path / "r.json").read_text())
    assert disk["format"] == "retrieval-bench/1"
    assert disk["config"]["trials"] == 2 and disk["config"]["planners"] == ["sphere", "astar"]
    assert {"cpu", "cores", "versions"} <= set(disk["machine"])
    recs = disk["records"]
    assert sorted((r["planner"], r["trial"]) for r in recs) == [
        ("astar", 0),
        ("astar", 1),
        ("sphere", 0),
        ("sphere", 1),
    ]
    keys = {
        "scene",
        "planner",
        "trial",
        "success",
        "validated",
        "reason",
        "time_s",
        "time_to_solution_s",
        "arc_length",
        "min_body_clearance",
        "min_point_clearance",
        "total_turning",
        "n_poses",
        "start",
        "goal",
        "info",
    }
    for r in recs:
        assert keys <= set(r)
        assert r["success"] == (r["validated"] and r["reported_status"] == "success")
    # The disk cannot pass the slot: never a success, so the table prints '-'.
    assert not any(r["success"] for r in recs if r["planner"] == "sphere")
    s = disk["summary"]["slot-2d"]["sphere"]
    assert s["successes"] == 0 and s["time_median_s"] is None
    md = render_markdown(doc)
    assert "| Method | Metric | slot-2d |" in md
    assert "| sphere (GCOPTER-like) | success (validated) | 0/2 |" in md
    assert "0.065" in md and "quoted from the paper" in md  # the paper's own numbers beside ours
    from retrieval.benchmark import render_csv

    rows = list(csv.DictReader(io.StringIO(render_csv(doc))))
    assert len(rows) == 4 and tuple(rows[0]) == CSV_FIELDS


def test_ompl_log_is_readable_by_ompl_benchmark_statistics(tmp_path):
    from ompl._benchmark_statistics import readBenchmarkLog

    doc = _tiny(tmp_path)
    paths = write_ompl_logs(doc, tmp_path / "bench.log")
    assert paths == [tmp_path / "bench.log"]
    db = tmp_path / "bench.db"
    readBenchmarkLog(str(db), [str(p) for p in paths], False)
    con = sqlite3.connect(db)
    assert con.execute("select name, runcount from experiments").fetchall() == [("slot-2d", 2)]
    names = sorted(r[0] for r in con.execute("select name from plannerConfigs"))
    assert names == ["astar", "sphere"]
    solved = dict(
        con.execute(
            "select p.name, sum(r.solved) from runs r join plannerConfigs p on r.plannerid = p.id "
            "group by p.name"
        ).fetchall()
    )
    ours = {p: sum(r["success"] for r in doc["records"] if r["planner"] == p) for p in names}
    assert solved == ours


def test_interrupted_run_resumes_skipping_finished_keys(tmp_path, monkeypatch):
    _tiny(tmp_path)
    path = tmp_path / "r.json"
    doc = json.loads(path.read_text())
    dropped = doc["records"].pop()  # as if interrupted before the last run
    path.write_text(json.dumps(doc))
    calls = []
    real = PLANNERS[dropped["planner"]]

    def counting(scn, **kw):
        calls.append(scn.start)
        return real(scn, **kw)

    monkeypatch.setitem(PLANNERS, dropped["planner"], counting)
    doc2 = _tiny(tmp_path)
    assert len(calls) == 1 and list(calls[0]) == dropped["start"]
    assert len(doc2["records"]) == 4
    # A different configuration on the same output is refused, not silently mixed.
    with pytest.raises(ValidationError, match="seed"):
        run_benchmark(
            [slot_2d()],
            ["sphere"],
            trials=2,
            seed=2,
            time_limit=20.0,
            json_path=path,
            progress=False,
        )


@pytest.mark.parametrize("name", ["rrtconnect", "rrtstar", "ga"])
def test_sampling_planners_return_scored_results(name):
    # A 6 cm slot for a 2 cm wide body: each baseline solves it (seeded; the GA stops at its
    # generation cap, well inside its time limit) and the independent check confirms the path.
    scn = slot_2d(gap=0.06).replace(start=(0.08, 0.15, 0.0))
    opts = {"generations": 30} if name == "ga" else {"target_clearance": 0.0}
    r = get_planner(name)(scn, time_limit=10.0 if name == "ga" else 3.0, seed=0, **opts)
    assert isinstance(r, PlannerResult) and r.status == "success", r.reason
    s = score(scn, r)
    assert r.poses.shape[1] == 3
    assert s["success"] and s["validated"]
    # The straight line from start to goal is 0.34 m: no path is shorter.
    assert s["min_body_clearance"] > 0 and s["arc_length"] >= 0.34 - 1e-9
    if name == "rrtstar":
        assert 0 < r.info["first_solution_s"] <= r.time_s
        # target 0 is reached by the first validated snapshot
        assert r.info["time_to_target_clearance_s"] is not None


def test_regression_ompl_unwrapped_goal_heading_is_not_reached_at_the_wrong_place():
    # A goal heading outside [-pi, pi) once made OMPL report an exact solution ending 0.16 m
    # from the goal; headings are wrapped for OMPL now.
    base = slot_2d(gap=0.06)
    scn = base.replace(start=(0.08, 0.15, 0.0 + 2 * np.pi), goal=(0.42, 0.15, 0.3 + 2 * np.pi))
    r = get_planner("rrtconnect")(scn, time_limit=5.0, seed=0)
    if r.poses is not None:
        assert np.linalg.norm(r.poses[-1, :2] - scn.goal_position) < 1e-9
        assert score(scn, r)["check_reason"] != "does not end at the goal"


def test_astar_3d_orientation_set_is_world_fixed_plus_start():
    from scipy.spatial.transform import Rotation

    from retrieval.benchmark._astar import default_orientations

    robot = slot_3d().robot  # symmetric about z: no yaws
    q_start = Rotation.from_euler("z", 0.7).as_quat()
    Q = default_orientations(q_start, robot)
    assert np.allclose(Q[0], q_start)
    rolled = Rotation.from_euler("x", np.pi / 2).as_quat()
    assert np.min(np.linalg.norm(np.abs(Q) - np.abs(rolled), axis=1)) < 1e-9
    assert len(Q) == 8  # start + identity + roll/pitch (+-45, 90)
