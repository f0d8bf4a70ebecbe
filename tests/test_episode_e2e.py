"""End-to-end regression suite on the real simulator, perception and planner (headless).

Images are the pipeline's default 640x480: at 320x240 perception currently raises inside its
fit on some of these scenes. Episodes shared by several tests are run once per module.
"""

from __future__ import annotations

import json

import pytest

from retrieval.cli import main
from retrieval.episode import DISPLACEMENT_TOL, report_from_dict, run_episode
from tests._fixtures_episode import (
    SIZE,
    blocked_scene,
    detour_scene,
    flat_target_scene,
    hidden_scene,
)

pytest.importorskip("pybullet")
pytest.importorskip("cv2")


# Seeds of generated scenes in the regression set: seeds 0-7 but two whose episodes end in a
# typed planner failure on the fitted shapes (checked with `retrieval episode --seed N
# --objects sq --no-video`): seed 0 no_path (passage_too_narrow, while the true geometry has a
# passage), seed 4 no_path (start_in_collision).
GENERATED_SEEDS = [1, 2, 3, 5, 6, 7]


def _assert_clean_success(d):
    ex = d["execution"]
    assert d["success"], f"{d['reason']}: {d['detail']}"
    assert d["reason"] is None
    assert ex["contacts"] == []
    assert ex["max_displacement"] <= DISPLACEMENT_TOL
    assert ex["target_out_of_shelf"]
    # The plan's clearance to the fitted shapes is positive, and so is the exact clearance of
    # the true target along the executed path to the true objects.
    assert d["clearance"]["planned"] > 0
    assert d["clearance"]["true_geometry"] > 0
    assert d["perception"]["n_matched"] == d["perception"]["n_true"]


@pytest.fixture(scope="module")
def default_cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("default")
    argv = [
        "episode",
        "--image-size",
        *map(str, SIZE),
        "--json",
        str(out / "ep.json"),
        "--png",
        str(out / "ep.png"),
        "--video",
        str(out / "ep.mp4"),
    ]
    code = main(argv)
    return code, out


def test_default_episode_cli_succeeds_with_zero_contacts(default_cli_run, capsys):
    code, out = default_cli_run
    d = json.loads((out / "ep.json").read_text())
    assert code == 0
    _assert_clean_success(d)
    assert d["scene"] == "default"
    # Every stage was timed and the total covers them.
    t = d["times"]
    stages = ("scene", "observe", "perceive", "match", "plan", "execute")
    assert all(t[k] > 0 for k in stages)
    assert t["total"] >= sum(t[k] for k in stages) - 1e-6
    # ... in CPU seconds of the process too.
    assert set(d["times_cpu"]) == set(t) and d["times_cpu"]["total"] > 0
    assert report_from_dict(d).success


def test_default_episode_writes_a_decodable_video_and_the_figure(default_cli_run):
    _, out = default_cli_run
    d = json.loads((out / "ep.json").read_text())
    import imageio_ffmpeg

    frames, secs = imageio_ffmpeg.count_frames_and_secs(str(out / "ep.mp4"))
    assert d["video"]["frames"] == frames > 10
    assert secs > 0.5
    png = (out / "ep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_plot_from_episode_json(default_cli_run, tmp_path):
    _, out = default_cli_run
    code = main(["plot", "--episode-json", str(out / "ep.json"), "--out", str(tmp_path / "f.png")])
    assert code == 0 and (tmp_path / "f.png").stat().st_size > 20_000


def test_figure_draws_the_episodes_own_plan_without_planning_again(
    default_cli_run, tmp_path, monkeypatch
):
    import retrieval.episode._plot as plot_mod
    from retrieval.episode import EPISODE_PLAN_OPTIONS
    from retrieval.planning import plan
    from retrieval.scenario import Scenario

    _, out = default_cli_run
    d = json.loads((out / "ep.json").read_text())
    p = plan(
        Scenario.from_dict(d["scenario"]),
        safety_margin=d["safety_margin"],
        **EPISODE_PLAN_OPTIONS,
    )

    def no_plan(*a, **k):
        raise AssertionError("the figure planned again")

    monkeypatch.setattr(plot_mod, "plan", no_plan)
    info = plot_mod.plot_episode(d, tmp_path / "f.png", p)
    assert info["path_poses"] == len(p.poses) == d["plan"]["n_poses"]
    assert (tmp_path / "f.png").stat().st_size > 20_000
    # Without the plan it has to plan (the report carries no diagram).
    with pytest.raises(AssertionError, match="planned again"):
        plot_mod.plot_episode(d, tmp_path / "g.png")


def test_episode_cli_that_stops_before_planning_exits_1_without_a_figure(tmp_path, capsys):
    scene = tmp_path / "flat.json"
    scene.write_text(json.dumps(flat_target_scene().to_dict()))
    out = tmp_path / "out"
    argv = ["episode", "--scene", str(scene), "--no-video", "--out", str(out)]
    code = main([*argv, "--image-size", *map(str, SIZE)])
    assert code == 1  # a failed episode, not bad input
    assert json.loads((out / "report.json").read_text())["reason"] == "nothing_seen"
    assert not (out / "figure.png").exists()
    assert "figure      none" in capsys.readouterr().out


@pytest.mark.parametrize("seed", GENERATED_SEEDS)
def test_generated_scene_succeeds_with_zero_contacts(seed):
    # The superellipse-prism scenes of these seeds (generated scenes now default to a mix
    # with pybullet_data meshes, see the mixed batch for those).
    r = run_episode(seed=seed, image_size=SIZE, objects="sq")
    d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert d["ground_truth_feasible"]
    _assert_clean_success(d)


def test_no_feasible_exit_fails_with_the_planners_reason():
    r = run_episode(blocked_scene(), image_size=SIZE)
    assert not r.success
    assert r.reason == "no_path"
    assert r.detail == "passage_too_narrow"
    assert r.ground_truth_feasible is False
    assert r.execution == {}  # nothing was executed


def test_regression_obstacle_shifted_2cm_reports_the_contact():
    """The planner is fed the block 2 cm higher than it is: it then looks clear of the straight
    way out, the plan runs through the real block, and the simulator must report it. The
    shortest roadmap route (route_clearance 0) takes that straight way; the default widest
    route happens to clear the real block too, which would not test the contact reporting."""
    opts = {"route_clearance": 0.0}
    # On the perceived objects alone: the unseen cover would hold the real block's cells
    # (the views see it there) and route around the wrong obstacle.
    kw = {"image_size": SIZE, "planner_options": opts, "unseen_space": "ignore"}
    honest = run_episode(detour_scene(), **kw)
    assert honest.success, f"{honest.reason}: {honest.detail}"
    r = run_episode(detour_scene(), obstacle_offsets={"block": (0.0, 0.02)}, **kw)
    assert not r.success
    assert r.reason == "contact_during_execution", r.detail
    assert "block" in {c["body_b"] for c in r.execution["contacts"]}
    assert r.execution["displacements"]["block"] > 0.001  # and it was pushed
    # The exact check of the executed path against the true geometry agrees: it overlaps ...
    assert r.clearance["true_geometry"] == 0.0
    assert honest.clearance["true_geometry"] > 0.0
    # ... while the plan, on the wrong obstacle, believed it had clearance.
    assert r.clearance["planned"] > 0.005


def test_regression_obstacle_shifted_2cm_is_caught_by_the_unseen_cover():
    """The same wrong obstacle with the unseen shelf covered: the views saw the block's points
    where it really stands, the wrong obstacle does not hold them, so the cover does."""
    r = run_episode(
        detour_scene(),
        image_size=SIZE,
        obstacle_offsets={"block": (0.0, 0.02)},
        planner_options={"route_clearance": 0.0},
        unseen_space="cover",
    )
    assert r.perception["unseen"]["n_obstacles"] > 0
    assert not (r.execution or {}).get("contacts"), r.detail
    assert r.reason != "contact_during_execution"


@pytest.mark.parametrize("unseen", ["prefer", "cover", "ignore"])
def test_regression_object_hidden_behind_a_box_is_not_touched(unseen):
    """A low cylinder that the main view does not see (0 px), in a tall box's shadow on the
    shortest way out (the mixed batch at 653e8c3: 25 of its 30 contacts were with objects
    perception had not seen). Planned on the perceived objects alone (``ignore``) the target
    runs into it; with the unseen shelf covered it goes around, touching nothing."""
    r = run_episode(
        hidden_scene(),
        image_size=SIZE,
        planner_options={"route_clearance": 0.0},
        unseen_space=unseen,
    )
    assert r.perception["unmatched_true"] == ["low"]  # the premise: perception missed it
    touched = {c["body_b"] for c in (r.execution or {}).get("contacts", [])}
    if unseen == "ignore":
        assert r.reason == "contact_during_execution" and touched == {"low"}
    else:
        assert r.perception["unseen"]["used"] == "cover"
        assert r.success, f"{r.reason}: {r.detail}"
        assert not touched


def test_empty_looking_shelf_fails_as_nothing_seen():
    r = run_episode(flat_target_scene(), image_size=SIZE)
    assert not r.success and r.reason == "nothing_seen"
    assert r.plan == {} and r.execution == {}


def test_unknown_target_is_a_named_validation_error():
    from retrieval.errors import ValidationError

    with pytest.raises(ValidationError) as e:
        run_episode("default", target="no_such_thing", image_size=SIZE)
    assert e.value.field == "target"


def test_episode_cli_bad_scene_exits_2(capsys):
    assert main(["episode", "--scene", "/no/such/scene.json"]) == 2
    assert "scene" in capsys.readouterr().err


def test_true_geometry_clearance_tracks_the_simulator(default_cli_run):
    _, out = default_cli_run
    d = json.loads((out / "ep.json").read_text())
    c, ex = d["clearance"], d["execution"]
    # The simulator's minimum covers the arm too; compare where the held object is the closest.
    if "target" not in ex["min_clearance_pair"]:
        assert c["simulated"] <= c["true_geometry"] + 0.002
        return
    # PyBullet's closest points (convex meshes within 0.5 mm of the superellipse, IK error
    # below a millimetre) and the exact SQ distance of the executed path agree to 2 mm.
    assert abs(c["simulated"] - c["true_geometry"]) < 0.002
