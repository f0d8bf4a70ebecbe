"""The strict scenario reader: unknown keys, non-numbers, limits, 2D/3D shapes, the schema file.

Every malformed input is an error naming its field, at the library level (``ValidationError``
with ``field``) and through ``retrieval plan`` (exit code 2, one line on stderr, no traceback);
every limit is refused just outside and accepted just inside; whatever the writers produce
(built-in scenes, robots' shelf scenes) is read back unchanged.
"""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse, Superquadric
from retrieval.planning import BUILTIN_SCENARIOS, builtin_scenario
from retrieval.scenario import (
    ANGLE_MAX,
    COORD_MAX,
    EPS_FLOOR,
    EXTENT_MAX,
    OFFSET_RATIO_MAX,
    QUAT_MAX,
    QUAT_NORM_MIN,
    SCALE_RATIO_MAX,
    SCHEMA_PATH,
    SEMI_AXIS_MAX,
    SEMI_AXIS_MIN,
    Scenario,
    load_scenario,
    save_scenario,
    scenario_schema,
    schema_text,
    validate_scenario_dict,
)


def _base(name):
    return json.loads(json.dumps(builtin_scenario(name).to_dict()))


B2 = _base("t-block-2d")
B3 = _base("pillars-3d")


def _edit(base, path, value=None, rename=None, delete=False):
    """A copy of ``base`` with the entry at ``path`` set, renamed or deleted."""
    d = copy.deepcopy(base)
    *head, last = path
    t = d
    for k in head:
        t = t[k]
    if rename is not None:
        t[rename] = t.pop(last)
    elif delete:
        del t[last]
    else:
        t[last] = value
    return d


NAN, INF = float("nan"), float("inf")

# (scenario dict, field named, a piece of the message), by id. "cli" marks the cases also run
# through `retrieval plan` (every kind of error once; the CLI costs ~2 s per call).
MALFORMED = {
    # unknown keys, at every level, with the closest valid key suggested
    "typo-top": (
        _edit(B2, ["obstacles"], rename="obstacle"),
        "obstacle",
        "unknown key 'obstacle'; did you mean 'obstacles'?",
    ),
    "typo-workspace": (
        _edit(B2, ["workspace", "lower"], rename="lowr"),
        "workspace.lowr",
        "did you mean 'lower'?",
    ),
    "typo-robot": (_edit(B2, ["robot", "eps"], rename="epsilon"), "robot.epsilon", "'eps'"),
    "typo-obstacle": (
        _edit(B2, ["obstacles", 3, "center"], rename="centre"),
        "obstacles[3].centre",
        "did you mean 'center'?",
    ),
    "extra-obstacle-key": (
        _edit(B2, ["obstacles", 1, "colour"], "red"),
        "obstacles[1].colour",
        "valid keys: shape, a, b, eps, center, theta",
    ),
    "typo-3d-obstacle": (
        _edit(B3, ["obstacles", 0, "quaternion"], rename="quat"),
        "obstacles[0].quat",
        "did you mean 'quaternion'?",
    ),
    # non-numbers where a finite number is required
    "bool": (_edit(B2, ["obstacles", 3, "a"], True), "obstacles[3].a", "got a boolean"),
    "string": (_edit(B2, ["obstacles", 3, "a"], "0.1"), "obstacles[3].a", "got a string"),
    "null": (_edit(B2, ["obstacles", 3, "a"], None), "obstacles[3].a", "got null"),
    "nan": (_edit(B2, ["obstacles", 3, "a"], NAN), "obstacles[3].a", "finite number"),
    "inf": (_edit(B2, ["obstacles", 3, "b"], INF), "obstacles[3].b", "finite number"),
    "bool-in-pose": (_edit(B2, ["start"], [0.16, 0.2, True]), "start[2]", "got a boolean"),
    "string-in-center": (
        _edit(B3, ["obstacles", 2, "center"], [10, "6.0", 4]),
        "obstacles[2].center[1]",
        "got a string",
    ),
    "bool-dim": (_edit(B2, ["dim"], True), "dim", "got a boolean"),
    # True == 1 in Python: a boolean must not pass for the format version 1
    "bool-format-version": (_edit(B2, ["format_version"], True), "format_version", "got a boolean"),
    "name-not-string": (_edit(B2, ["name"], 7), "name", "expected a string"),
    # magnitudes
    "huge-semi-axis": (_edit(B2, ["obstacles", 0, "a"], 1e308), "obstacles[0].a", "<= 17320.5"),
    "semi-axis-over-diagonal": (
        _edit(B2, ["obstacles", 0, "a"], 1.0),
        "obstacles[0].a",
        "at most the workspace diagonal, 0.640312 m",
    ),
    "tiny-semi-axis": (_edit(B2, ["obstacles", 0, "b"], 1e-9), "obstacles[0].b", ">= 1e-06"),
    "huge-coordinate": (
        _edit(B2, ["obstacles", 0, "center"], [1e308, 0.2]),
        "obstacles[0].center[0]",
        "<= 1e+06",
    ),
    "center-far-outside": (
        _edit(B2, ["obstacles", 0, "center"], [5.0, 0.2]),
        "obstacles[0].center",
        "grown by its size",
    ),
    "goal-far-outside": (_edit(B2, ["goal"], [0.3, -7.0]), "goal", "grown by its size"),
    "huge-workspace": (
        _edit(B3, ["workspace", "upper"], [2e4, 12.0, 8.0]),
        "workspace.upper",
        "a side is at most 10000 m",
    ),
    "empty-workspace": (
        _edit(B2, ["workspace", "upper"], [0.0, 0.4]),
        "workspace.upper",
        "must exceed",
    ),
    "tiny-robot": (
        _edit(B2, ["robot", "b"], 1e-6),
        "robot.b",
        "at most 100000 times",
    ),
    "huge-heading": (_edit(B2, ["obstacles", 0, "theta"], 1e4), "obstacles[0].theta", "<= 1000"),
    "eps-above-2": (_edit(B2, ["obstacles", 0, "eps"], 2.5), "obstacles[0].eps", "<= 2"),
    "eps-zero": (_edit(B2, ["obstacles", 0, "eps"], 0.0), "obstacles[0].eps", ">= 0.001"),
    # quaternions
    "zero-start-quaternion": (
        _edit(B3, ["start"], [3, 6, 4, 0, 0, 0, 0]),
        "start",
        "norm >= 1e-09",
    ),
    "zero-obstacle-quaternion": (
        _edit(B3, ["obstacles", 0, "quaternion"], [0, 0, 0, 0]),
        "obstacles[0].quaternion",
        "non-zero",
    ),
    "nan-quaternion": (
        _edit(B3, ["obstacles", 0, "quaternion"], [0, 0, NAN, 1]),
        "obstacles[0].quaternion[2]",
        "finite number",
    ),
    # 2D vs 3D field shapes
    "2d-start-short": (_edit(B2, ["start"], [0.1, 0.2]), "start", "expected [x, y, theta]"),
    "2d-goal-long": (_edit(B2, ["goal"], [0.1, 0.2, 0.3, 0.4]), "goal", "got 4 items"),
    "3d-goal-5": (
        _edit(B3, ["goal"], [17, 6, 4, 0, 0]),
        "goal",
        "expected [x, y, z] or [x, y, z, qx, qy, qz, qw], got 5 items",
    ),
    "3d-start-as-2d": (_edit(B3, ["start"], [3, 6, 0]), "start", "[x, y, z, qx, qy, qz, qw]"),
    "2d-center-3": (
        _edit(B2, ["obstacles", 0, "center"], [0.1, 0.2, 0.3]),
        "obstacles[0].center",
        "expected [x, y]",
    ),
    "3d-workspace-2": (
        _edit(B3, ["workspace", "lower"], [0, 0]),
        "workspace.lower",
        "expected [x, y, z]",
    ),
    "3d-axes-2": (_edit(B3, ["obstacles", 0, "axes"], [1, 2]), "obstacles[0].axes", "[a1, a2, a3]"),
    "3d-eps-scalar": (_edit(B3, ["obstacles", 0, "eps"], 0.5), "obstacles[0].eps", "a list"),
    "2d-shape-in-3d": (
        _edit(B3, ["obstacles", 0, "shape"], "superellipse"),
        "obstacles[0].shape",
        "expected 'superquadric'",
    ),
    "3d-shape-in-2d": (
        _edit(B2, ["obstacles", 0, "shape"], "superquadric"),
        "obstacles[0].shape",
        "expected 'superellipse'",
    ),
    "2d-robot-in-3d": (
        _edit(B3, ["robot"], {"a": 0.1, "b": 0.1, "eps": 1.0}),
        "robot.a",
        "unknown key 'a'",
    ),
    # the rest of the top level
    "dim-4": (_edit(B2, ["dim"], 4), "dim", "expected one of 2, 3"),
    "units": (_edit(B2, ["units"], "mm"), "units", "only metres"),
    "version": (_edit(B2, ["format_version"], 2), "format_version", "expected 1"),
    "meta-list": (_edit(B2, ["meta"], [1]), "meta", "a mapping"),
    "missing-robot": (_edit(B2, ["robot"], delete=True), "robot", "missing"),
    "missing-eps": (_edit(B2, ["obstacles", 2, "eps"], delete=True), "obstacles[2].eps", "missing"),
    "not-a-mapping": ([1, 2], "scenario", "expected a mapping"),
}
CLI = [
    "typo-top",
    "typo-workspace",
    "typo-robot",
    "typo-obstacle",
    "bool",
    "string",
    "null",
    "nan",
    "inf",
    "huge-semi-axis",
    "huge-coordinate",
    "huge-workspace",
    "tiny-robot",
    "zero-start-quaternion",
    "3d-goal-5",
    "2d-shape-in-3d",
]


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_input_names_its_field(case):
    d, field, piece = MALFORMED[case]
    with pytest.raises(ValidationError) as e:
        Scenario.from_dict(d)
    assert e.value.field == field, str(e.value)
    msg = str(e.value)
    assert piece in msg and msg.startswith(field) and "\n" not in msg, msg


@pytest.mark.parametrize("k, case", list(enumerate(CLI)))
def test_malformed_file_via_the_cli(tmp_path, k, case):
    d, field, piece = MALFORMED[case]
    # Half as YAML (where .nan/.inf/true/null are written as a person would), half as JSON.
    if k % 2 or any(isinstance(v, float) and not math.isfinite(v) for v in _leaves(d)):
        path = tmp_path / "bad.yaml"
        path.write_text(yaml.safe_dump(d, sort_keys=False))
    else:
        path = tmp_path / "bad.json"
        path.write_text(json.dumps(d))
    out = tmp_path / "plan.json"
    r = subprocess.run(
        [sys.executable, "-m", "retrieval", "plan", str(path), "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith(f"retrieval plan: error: {field}=") and piece in lines[0], lines
    assert not out.exists()


def _leaves(d):
    if isinstance(d, dict):
        for v in d.values():
            yield from _leaves(v)
    elif isinstance(d, list):
        for v in d:
            yield from _leaves(v)
    else:
        yield d


# -- limits: refused just outside, accepted just inside --------------------------------------
def _scn(dim=2, lower=None, upper=None, robot=None, start=None, goal=None, obstacles=()):
    lower = lower or [0.0] * dim
    upper = upper or [10.0] * dim
    mid = [0.5 * (a + b) for a, b in zip(lower, upper, strict=True)]
    if dim == 2:
        robot = robot or {"a": 1.0, "b": 0.5, "eps": 1.0}
        start = start or [*mid, 0.0]
    else:
        robot = robot or {"axes": [1.0, 1.0, 1.0], "eps": [1.0, 1.0]}
        start = start or [*mid, 0.0, 0.0, 0.0, 1.0]
    return {
        "dim": dim,
        "workspace": {"lower": lower, "upper": upper},
        "robot": robot,
        "start": start,
        "goal": goal or list(mid),
        "obstacles": list(obstacles),
    }


def _obs(**kw):
    o = {"a": 1.0, "b": 1.0, "eps": 1.0, "center": [5.0, 5.0], "theta": 0.0}
    o.update(kw)
    return o


DIAG = math.hypot(10.0, 10.0)
R_RATIO = DIAG / SCALE_RATIO_MAX  # the shortest robot semi-axis at the scale-ratio limit
FAR = COORD_MAX - 10.0
R_OFFSET = COORD_MAX / OFFSET_RATIO_MAX

# (inside, outside, field, piece of the message)
LIMITS = {
    "workspace-extent": (
        _scn(upper=[EXTENT_MAX, 10.0], robot={"a": 1.0, "b": 1.0, "eps": 1.0}),
        _scn(upper=[EXTENT_MAX * (1 + 1e-9), 10.0], robot={"a": 1.0, "b": 1.0, "eps": 1.0}),
        "workspace.upper",
        "a side is at most 10000 m",
    ),
    "coordinate": (
        _scn(lower=[FAR, 0.0], upper=[COORD_MAX, 10.0]),
        _scn(lower=[FAR, 0.0], upper=[COORD_MAX * (1 + 1e-9), 10.0]),
        "workspace.upper[0]",
        "<= 1e+06",
    ),
    "semi-axis-min": (
        _scn(obstacles=[_obs(b=SEMI_AXIS_MIN)]),
        _scn(obstacles=[_obs(b=SEMI_AXIS_MIN * (1 - 1e-9))]),
        "obstacles[0].b",
        ">= 1e-06",
    ),
    "semi-axis-diagonal": (
        _scn(obstacles=[_obs(a=DIAG)]),
        _scn(obstacles=[_obs(a=DIAG * (1 + 1e-9))]),
        "obstacles[0].a",
        "at most the workspace diagonal",
    ),
    "semi-axis-static": (
        _scn(3, upper=[EXTENT_MAX] * 3, obstacles=[{"axes": [17320.5, 1, 1], "eps": [1, 1]}]),
        _scn(
            3,
            upper=[EXTENT_MAX] * 3,
            obstacles=[{"axes": [SEMI_AXIS_MAX * 1.001, 1, 1], "eps": [1, 1]}],
        ),
        "obstacles[0].axes[0]",
        "<= 17320.5",
    ),
    "center-box": (
        _scn(obstacles=[_obs(center=[20.0, -10.0])]),
        _scn(obstacles=[_obs(center=[20.0 * (1 + 1e-9), -10.0])]),
        "obstacles[0].center",
        "grown by its size",
    ),
    "center-box-below": (
        _scn(obstacles=[_obs(center=[5.0, -10.0])]),
        _scn(obstacles=[_obs(center=[5.0, -10.0 * (1 + 1e-9)])]),
        "obstacles[0].center",
        "grown by its size",
    ),
    "start-box": (
        _scn(start=[-10.0, 5.0, 0.0]),
        _scn(start=[-10.0 * (1 + 1e-9), 5.0, 0.0]),
        "start",
        "grown by its size",
    ),
    "goal-box-3d": (
        _scn(3, goal=[5.0, 5.0, 20.0]),
        _scn(3, goal=[5.0, 5.0, 20.0 * (1 + 1e-9)]),
        "goal",
        "grown by its size",
    ),
    "scale-ratio": (
        _scn(robot={"a": 1.0, "b": R_RATIO * (1 + 1e-9), "eps": 1.0}),
        _scn(robot={"a": 1.0, "b": R_RATIO * (1 - 1e-9), "eps": 1.0}),
        "robot.b",
        "at most 100000 times",
    ),
    "offset-ratio": (
        _scn(lower=[FAR, 0.0], upper=[COORD_MAX, 10.0], robot={"a": 1, "b": R_OFFSET, "eps": 1}),
        _scn(
            lower=[FAR, 0.0],
            upper=[COORD_MAX, 10.0],
            robot={"a": 1, "b": R_OFFSET * (1 - 1e-6), "eps": 1},
        ),
        "workspace.upper",
        "at most 1e+07 times",
    ),
    "eps-floor": (
        _scn(obstacles=[_obs(eps=EPS_FLOOR)]),
        _scn(obstacles=[_obs(eps=EPS_FLOOR * (1 - 1e-9))]),
        "obstacles[0].eps",
        ">= 0.001",
    ),
    "eps-two": (
        _scn(obstacles=[_obs(eps=2.0)], robot={"a": 1.0, "b": 0.5, "eps": 2.0}),
        _scn(obstacles=[_obs(eps=2.0 + 1e-12)]),
        "obstacles[0].eps",
        "<= 2",
    ),
    "heading": (
        _scn(start=[5.0, 5.0, -ANGLE_MAX], obstacles=[_obs(theta=ANGLE_MAX)]),
        _scn(obstacles=[_obs(theta=ANGLE_MAX * (1 + 1e-9))]),
        "obstacles[0].theta",
        "<= 1000",
    ),
    "quaternion-norm": (
        _scn(3, start=[5, 5, 5, 0, 0, 0, QUAT_NORM_MIN]),
        _scn(3, start=[5, 5, 5, 0, 0, 0, QUAT_NORM_MIN * (1 - 1e-6)]),
        "start",
        "norm >= 1e-09",
    ),
    "quaternion-component": (
        _scn(3, goal=[5, 5, 5, 0, 0, QUAT_MAX, 1]),
        _scn(3, goal=[5, 5, 5, 0, 0, QUAT_MAX * (1 + 1e-9), 1]),
        "goal[5]",
        "<= 1e+06",
    ),
}


@pytest.mark.parametrize("case", sorted(LIMITS))
def test_each_limit_is_refused_outside_and_accepted_inside(case):
    inside, outside, field, piece = LIMITS[case]
    scn = Scenario.from_dict(inside)
    assert Scenario.from_dict(json.loads(json.dumps(scn.to_dict()))) == scn
    with pytest.raises(ValidationError) as e:
        Scenario.from_dict(outside)
    assert e.value.field == field and piece in str(e.value), str(e.value)


def test_limits_bind_scenarios_built_in_code_too():
    """The relational limits live in Scenario itself: what exists can be written and read."""
    robot = Superellipse(0.035, 0.01, 1.0)
    ok = Scenario("s", 2, (0, 0), (1, 1), robot, (0.1, 0.1, 0.0), (0.9, 0.9))
    for change, field in [
        ({"start": (True, 0.1, 0.0)}, "start"),
        ({"goal": ("0.9", 0.9)}, "goal"),
        ({"goal": (9.0, 0.9)}, "goal"),
        ({"obstacles": (Superellipse(5.0, 0.1, 1.0, (0.5, 0.5)),)}, "obstacles[0].a"),
        ({"robot": Superellipse(0.035, 1e-6, 1.0)}, "robot.b"),
        ({"workspace_upper": (2e4, 1.0)}, "workspace.upper"),
    ]:
        with pytest.raises(ValidationError) as e:
            ok.replace(**change)
        assert e.value.field == field, (change, str(e.value))


@pytest.mark.parametrize(
    "change, field",
    [
        ({"start": (float("nan"), 0.1, 0.0)}, "start"),
        ({"goal": (0.9, float("inf"))}, "goal"),
        ({"workspace_lower": (0.0, -float("inf"))}, "workspace.lower"),
    ],
)
def test_scenarios_built_in_code_refuse_non_finite_numbers(change, field):
    # The file reader's schema refuses NaN and infinities first; built in code, only the
    # Scenario's own check stands between them and the planner.
    ok = Scenario(
        "s", 2, (0, 0), (1, 1), Superellipse(0.035, 0.01, 1.0), (0.1, 0.1, 0.0), (0.9, 0.9)
    )
    with pytest.raises(ValidationError) as e:
        ok.replace(**change)
    assert e.value.field == field and "finite" in str(e.value)


def test_obstacle_heading_is_bounded_for_scenarios_built_in_code_too():
    ok = Scenario(
        "s", 2, (0, 0), (1, 1), Superellipse(0.035, 0.01, 1.0), (0.1, 0.1, 0.0), (0.9, 0.9)
    )
    inside = Superellipse(0.05, 0.05, 1.0, (0.5, 0.5), ANGLE_MAX)
    assert ok.replace(obstacles=(inside,)).obstacles[0].theta == ANGLE_MAX
    outside = Superellipse(0.05, 0.05, 1.0, (0.5, 0.5), -ANGLE_MAX * (1 + 1e-9))
    with pytest.raises(ValidationError) as e:
        ok.replace(obstacles=(outside,))
    assert e.value.field == "obstacles[0].theta" and "<= 1000 rad" in str(e.value)


@pytest.mark.parametrize("where", ["start", "goal"])
def test_3d_scenarios_built_in_code_bound_quaternion_components(where):
    robot = Superquadric((0.6, 0.6, 0.2), 1.0, 1.0)
    pose = (5.0, 5.0, 5.0, 0.0, 0.0, 0.0, 1.0)
    ok = Scenario("s", 3, (0, 0, 0), (10, 10, 10), robot, pose, pose)
    big = (5.0, 5.0, 5.0, 0.0, 0.0, QUAT_MAX * (1 + 1e-9), 1.0)
    with pytest.raises(ValidationError) as e:
        ok.replace(**{where: big})
    assert e.value.field == where and f"<= {QUAT_MAX:g}" in str(e.value)


# -- what is accepted ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(BUILTIN_SCENARIOS))
@pytest.mark.parametrize("suffix", [".json", ".yaml"])
def test_every_builtin_scene_round_trips(tmp_path, name, suffix):
    scn = builtin_scenario(name)
    validate_scenario_dict(json.loads(json.dumps(scn.to_dict())))
    path = tmp_path / f"scene{suffix}"
    save_scenario(scn, path)
    back = load_scenario(path)
    assert back == scn and back.to_dict() == scn.to_dict()


def test_robots_shelf_scenes_round_trip(tmp_path):
    robots = pytest.importorskip("robots")
    scenes = [robots.default_scene()] + [robots.generate_scene(s) for s in range(6)]
    for k, scene in enumerate(scenes):
        scn = scene.to_scenario()
        path = tmp_path / f"s{k}.yaml"
        save_scenario(scn, path)
        back = load_scenario(path)
        assert back == scn and back.to_dict() == scn.to_dict()
        want = robots.ShelfScene.from_scenario(scn).to_dict()
        assert robots.ShelfScene.from_scenario(back).to_dict() == want


def test_hand_written_yaml_reads_like_yaml_1_2(tmp_path):
    """``3.5e-2`` is a number (PyYAML's YAML 1.1 would read a string), ``meta`` is free-form,
    an empty ``obstacles:`` is no obstacles, and a quoted number stays a string (refused)."""
    text = """\
dim: 2
workspace: {lower: [0, 0], upper: [5e-1, 4e-1]}
robot: {a: 3.5e-2, b: 1e-2, eps: 1}
start: [5e-2, 0.2, 0]
goal: [0.45, 0.2]
obstacles:
meta: {anything: {goes: [1, true, null]}, obstacle: here}
"""
    path = tmp_path / "s.yaml"
    path.write_text(text)
    scn = load_scenario(path)
    assert scn.robot.a == 0.035 and scn.workspace_upper == (0.5, 0.4) and scn.obstacles == ()
    assert scn.meta["anything"]["goes"] == [1, True, None]
    path.write_text(text.replace("b: 1e-2", "b: '1e-2'"))
    with pytest.raises(ValidationError) as e:
        load_scenario(path)
    assert e.value.field == "robot.b" and "got a string" in str(e.value)


@pytest.mark.parametrize(
    "suffix, text",
    [
        (".yaml", "dim: 2\ndim: 3\n"),
        (".json", '{"dim": 2, "dim": 3}'),
    ],
)
def test_duplicate_keys_are_parse_errors(tmp_path, suffix, text):
    path = tmp_path / f"s{suffix}"
    path.write_text(text)
    with pytest.raises(ValidationError) as e:
        load_scenario(path)
    assert e.value.field == "scenario" and "duplicate key 'dim'" in str(e.value)


# -- the published schema -----------------------------------------------------------------------
def test_schema_file_is_what_the_code_validates_with():
    assert SCHEMA_PATH.read_text() == schema_text(), (
        "retrieval/scenario.schema.json is stale: run python -m retrieval.scenario --schema"
    )
    assert json.loads(SCHEMA_PATH.read_text()) == scenario_schema()
    r = subprocess.run(
        [sys.executable, "-m", "retrieval.scenario", "--schema", "-"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0 and r.stdout == schema_text(), r.stderr


def test_schema_is_valid_draft_2020_12_and_agrees_with_the_loader():
    """A reference validator (when installed) reads the file as draft 2020-12 and reaches the
    same verdicts on the static cases; the relational limits are the loader's alone."""
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads(SCHEMA_PATH.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    v = jsonschema.Draft202012Validator(schema)
    for name in BUILTIN_SCENARIOS:
        v.validate(json.loads(json.dumps(builtin_scenario(name).to_dict())))
    for inside, _, _, _ in LIMITS.values():
        v.validate(inside)
    relational = {
        "semi-axis-over-diagonal",
        "center-far-outside",
        "goal-far-outside",
        "huge-workspace",
        "empty-workspace",
        "tiny-robot",
        "zero-start-quaternion",
        "zero-obstacle-quaternion",
    }
    for case, (d, _, _) in MALFORMED.items():
        if case in relational or any(isinstance(x, float) and math.isnan(x) for x in _leaves(d)):
            continue  # NaN compares false to every bound: JSON has no NaN to begin with
        assert not v.is_valid(d), case


def test_schema_states_the_limits():
    defs = scenario_schema()["$defs"]
    assert defs["semi_axis"]["minimum"] == SEMI_AXIS_MIN
    assert defs["semi_axis"]["maximum"] == SEMI_AXIS_MAX
    assert defs["coordinate"]["maximum"] == COORD_MAX
    assert defs["eps"]["minimum"] == EPS_FLOOR and defs["eps"]["maximum"] == 2.0
    comment = scenario_schema()["$comment"]
    for limit in (EXTENT_MAX, SCALE_RATIO_MAX, OFFSET_RATIO_MAX):
        assert f"{limit:g}" in comment
    assert np.isclose(SEMI_AXIS_MAX, math.sqrt(3) * EXTENT_MAX)


def test_the_robot_is_written_without_a_pose_of_its_own():
    # Its pose is `start`: a centre or heading written beside it would be a second, ignored one.
    assert set(_base("t-block-2d")["robot"]) == {"shape", "a", "b", "eps"}
    assert set(_base("pillars-3d")["robot"]) == {"shape", "axes", "eps"}


def test_a_long_bad_value_is_abbreviated_in_its_one_line_message():
    bad = _edit(B2, ["obstacles", 0, "center"], [0.1] * 50)
    with pytest.raises(ValidationError) as e:
        Scenario.from_dict(bad)
    msg = str(e.value)
    assert e.value.field == "obstacles[0].center" and "got 50 items" in msg
    assert "\n" not in msg and " ..." in msg and len(msg) < 160, msg
