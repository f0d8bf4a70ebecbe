"""``retrieval fly``: the 3D drone flight job (plan, PyBullet replay, report, figure, video).

One filmed default flight is shared by the module (about 15 s on the 2-core machine); every
other flight runs without video.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from retrieval.cli import main

pytest.importorskip("pybullet")
pytest.importorskip("imageio_ffmpeg")

# Stated tolerances, simulated/exact clearance against the plan's (exact, continuous) minimum:
# PyBullet's hulls are inscribed in the true shapes, within 2 mm (robots._drone); the exact
# distances of the replayed poses can only be as small as the planned minimum, to the
# planner's certified accuracy (1e-3 of the 0.2 m short semi-axis), and exceed it by what the
# replay's 5 cm steps skip of the narrowest stretch.
SIM_TOL = 3e-3
EXACT_TOL = 5e-4


def _run(argv):
    """Exit code of ``retrieval ARGV`` (argparse's own exits included)."""
    try:
        return main(argv)
    except SystemExit as e:
        return int(e.code)


@pytest.fixture(scope="module")
def default_flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("fly")
    code = _run(["fly", "--out", str(out)])
    return code, out, json.loads((out / "report.json").read_text())


def test_default_flight_succeeds_with_zero_contacts_and_a_decodable_video(default_flight):
    import imageio.v3 as iio

    code, out, rep = default_flight
    assert code == 0
    assert rep["scene"] == "pillars-3d" and rep["success"] and rep["reason"] is None
    assert rep["flight"]["contacts"] == [] and rep["flight"]["out_of_bounds"] is False
    assert (out / "figure.png").stat().st_size > 10_000
    frames = iio.imread(out / "flight.mp4", plugin="pyav" if _has_pyav() else None, index=None)
    assert len(frames) == rep["video"]["frames"] > 0
    assert frames[0].shape == (480, 640, 3)
    # The camera follows the drone: frames differ along the flight.
    assert np.abs(frames[0].astype(int) - frames[len(frames) // 2]).mean() > 5


def _has_pyav():
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True


def test_default_report_fields_and_clearances_agree(default_flight):
    from retrieval.planning import REASONS

    _, _, rep = default_flight
    c = rep["clearance"]
    assert c["planned"] > 0.15  # the 0.8 m gap less the 0.4 m body on its edge: 0.2 m
    assert abs(c["simulated"] - c["planned"]) <= SIM_TOL
    assert -EXACT_TOL <= c["exact"] - c["planned"] <= EXACT_TOL
    f = rep["flight"]
    assert f["min_clearance_obstacle"] in ("obstacle_1", "obstacle_2")  # the passable gap
    assert 0 < f["min_clearance_exact_time"] < f["sim_duration_s"]
    t = rep["times"]
    assert t["plan_s"] > 0 and t["flight_wall_s"] > 0 and t["render_s"] > 0
    assert t["flight_sim_s"] == pytest.approx(f["sim_duration_s"])
    assert t["total_s"] >= t["plan_s"] + t["flight_wall_s"]
    att = f["attitude"]
    # The flat drone turns on its edge for the gap.
    # On its edge through the gap; the largest attitude step is reported (a turn in place at a
    # roadmap vertex is one step when the DMP would lower the clearance and is not kept).
    assert att["max_tilt_deg"] > 80 and 0 < att["max_step_deg"] <= 180
    assert rep["arc_length"] == pytest.approx(14.0, abs=0.5)
    assert rep["plan"]["status"] == "success" and rep["plan"]["reason"] not in REASONS


def test_no_path_scene_exits_1_with_the_planners_typed_reason(tmp_path, capsys):
    from retrieval.planning import REASONS

    code = _run(["fly", "blocked-pillars-3d", "--out", str(tmp_path)])
    rep = json.loads((tmp_path / "report.json").read_text())
    out = capsys.readouterr().out
    assert code == 1
    assert rep["reason"] in REASONS and rep["plan"]["reason"] == rep["reason"]
    assert rep["reason"] in out and rep["message"] and rep["message"] in out
    assert rep["flight"] is None and not (tmp_path / "flight.mp4").exists()
    assert (tmp_path / "figure.png").exists()


def test_wrong_path_through_a_pillar_reports_the_contacts_with_times():
    from retrieval.episode._fly import _flight_verdict, replay
    from retrieval.planning import builtin_scenario

    scn = builtin_scenario("pillars-3d")
    # Level (the 1.2 m wide disc flat) straight through the 0.8 m gap between pillars 1 and 2.
    poses = np.array([[*scn.start[:3], 0, 0, 0, 1], [*scn.goal_position, 0, 0, 0, 1]], float)
    fl = replay(scn, poses, speed=2.0)
    d = fl.to_dict()
    assert {c["body_b"] for c in d["contacts"]} == {"obstacle_1", "obstacle_2"}
    assert all(c["body_a"] == "drone" for c in d["contacts"])
    # The contact episodes are those of the exact geometry at the replayed poses (PyBullet's
    # hulls lie within 2 mm inside the true shapes: within one 5 cm step at 2 m/s, 0.025 s).
    t, hit = fl.report.times, fl.exact <= 0.0
    assert hit.any()
    step = 0.05 / 2.0
    for c in d["contacts"]:
        assert c["time"] == pytest.approx(t[np.argmax(hit)], abs=step + 1e-9)
        assert c["time_end"] == pytest.approx(t[len(hit) - 1 - np.argmax(hit[::-1])], abs=step)
        # The level disc reaches 0.6 m to either side of y = 6, the pillars' faces 0.4 m.
        assert c["depth"] == pytest.approx(0.2, abs=5e-3)
        assert 0 < c["time"] < c["time_end"] < d["sim_duration_s"]
    assert d["min_clearance_exact"] == 0.0 and d["min_clearance_simulated"] < -0.1
    reason, message = _flight_verdict(d)
    assert reason == "contact_during_flight" and "obstacle_" in message


def test_every_builtin_3d_scene_flies_by_name():
    from retrieval.episode._fly import builtin_3d_scenes, run_flight
    from retrieval.planning import REASONS, builtin_scenario

    names = builtin_3d_scenes()
    assert {"pillars-3d", "trap-3d", "complex-3d", "common-3d", "blocked-pillars-3d"} <= set(names)
    for name in names:
        res = run_flight(name)
        if builtin_scenario(name).meta.get("expect") == "failure":
            assert not res.success and res.reason in REASONS, name
        else:
            assert res.success, f"{name}: {res.reason}: {res.message}"
            assert res.report["flight"]["n_contacts"] == 0


@pytest.mark.parametrize(
    "argv, field",
    [
        (["no-such-scene"], "scene"),
        (["paper-narrow-2d"], "scene"),
        (["--speed", "0"], "speed"),
        (["--speed", "-1"], "speed"),
        (["--speed", "fast"], "--speed"),
        (["--margin", "-0.1"], "margin"),
        (["--width", "641"], "width"),
        (["--video", "out.avi"], "video"),
        (["@garbage"], "scene"),
        (["@dir"], "scene"),
    ],
)
def test_bad_input_exits_2_with_one_line_naming_the_field(argv, field, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    sub = {"@garbage": str(bad), "@dir": str(tmp_path)}
    argv = [sub.get(a, a) for a in argv]
    quiet = [] if "--video" in argv else ["--no-video"]
    code = _run(["fly", *argv, *quiet, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and field in err
    if argv[0] == "no-such-scene":
        assert "pillars-3d" in err and "trap-3d" in err  # the valid names
    assert not (tmp_path / "o").exists()  # nothing written
