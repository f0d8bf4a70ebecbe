"""The scenario format: schema, strict validator, the :class:`Scenario` value (see
:mod:`retrieval.scenario`, which re-exports this module and adds :func:`load_scenario`).

Plain data over :mod:`retrieval.geometry`: it imports neither the built-in scenes nor anything
above them, so :mod:`retrieval.scenes` can build its scenarios with it.
"""

from __future__ import annotations

import difflib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from retrieval.errors import ValidationError
from retrieval.files import write_mapping
from retrieval.geometry import Superellipse, Superquadric, sq_from_dict

__all__ = [
    "FORMAT_VERSION",
    "Scenario",
    "save_scenario",
    "robot_at",
    "scenario_schema",
    "schema_text",
    "validate_scenario_dict",
    "SCHEMA_PATH",
    "EXTENT_MAX",
    "COORD_MAX",
    "SEMI_AXIS_MIN",
    "SEMI_AXIS_MAX",
    "EPS_FLOOR",
    "ANGLE_MAX",
    "QUAT_MAX",
    "QUAT_NORM_MIN",
    "SCALE_RATIO_MAX",
    "OFFSET_RATIO_MAX",
]

FORMAT_VERSION = 1
SCHEMA_PATH = Path(__file__).with_name("scenario.schema.json")

# -- limits -----------------------------------------------------------------------------------
# What the planner handles, and why. Each is a clean ValidationError beyond it (tested at the
# limit and just inside).
#
# EXTENT_MAX: a workspace side is at most 1e4 m. The built-in scenes are 0.5 m (shelf) to 40 m
# (drone); 10 km covers any robot site, and with the scale ratio below it bounds every length the
# planner derives from the box (steps, sample spacings, the voxel grid of _voxels).
EXTENT_MAX = 1e4
# COORD_MAX: |coordinate| <= 1e6 m: a workspace may sit far from the origin (site coordinates)
# while float64 still resolves 1e-10 m there. Unbounded magnitudes overflowed: a 1e308 semi-axis
# made the voxel grid's extent infinite and ended in "cannot convert float NaN to integer".
COORD_MAX = 1e6
# Semi-axes: at least 1e-6 m (a micrometre: the planner's absolute floors, 1e-12 m for voxel
# sizes and step guards, stay a millionth of the smallest shape), at most the workspace diagonal
# (a bigger body cannot fit the box; 17.3 km, that of the largest box, is the static bound).
SEMI_AXIS_MIN = 1e-6
SEMI_AXIS_MAX = EXTENT_MAX * math.sqrt(3.0)
# Shape exponents in [1e-3, 2]: the geometry takes (0, 2], but below 1e-3 the shape is the box to
# within 0.035% (its diagonal point 2^(-eps/2)) while F = N^(2/eps) - 1 loses digits with 1/eps
# (at eps = 1e-12 a boundary point has |F| ~ 1e-3): nothing is gained, accuracy is lost.
EPS_FLOOR = 1e-3
# Headings |theta| <= 1e3 rad (160 turns): the planner unwraps headings against their
# neighbours (t-block-2d from theta = 995 rad plans as from pi/2), so winding is harmless there,
# but validation.densify interpolates 2D headings as given: the bound keeps a literal
# interpolation finite (1e3 rad at 0.5 degree per checked pose is 1e5 poses) and float64 resolves
# 1e-13 rad.
ANGLE_MAX = 1e3
# Quaternions: normalized on load; components |q| <= 1e6 keep the squares of the norm far from
# overflow, and a norm >= 1e-9 (the geometry's own threshold) is a direction, not round-off.
QUAT_MAX = 1e6
QUAT_NORM_MIN = 1e-9
# SCALE_RATIO_MAX: workspace diagonal / robot's shortest semi-axis <= 1e5. The planner's step is
# max(r/2, 1e-4 diag) and the path check spaces its poses r/10 apart (plan's max_step), so the
# pose arrays grow linearly with the ratio: measured on a one-obstacle 1 m box, 1.4e3 -> 0.1 s and
# 120 MB, 1.4e4 -> 0.7 s, 9.4e4 -> 6 s and 460 MB; 1e6 would need several GB. The built-in scenes
# are at 60-220, the shelf episodes at ~300.
SCALE_RATIO_MAX = 1e5
# OFFSET_RATIO_MAX: largest |workspace coordinate| / robot's shortest semi-axis <= 1e7. Distances
# are certified to 1e-8 of a pair's size; a coordinate x carries a round-off of 2.2e-16 |x|,
# which stays below a tenth of that (2.2e-9 of the robot) only up to this ratio.
OFFSET_RATIO_MAX = 1e7


# -- the schema -------------------------------------------------------------------------------
def _number(lo, hi, why):
    return {"type": "number", "minimum": lo, "maximum": hi, "description": why}


def _array(title, item=None, n=None, lo=None, hi=None, prefix=None):
    out = {"type": "array", "title": title}
    if prefix is not None:
        out["prefixItems"] = [{"$ref": f"#/$defs/{p}"} for p in prefix]
    if item is not None:
        out["items"] = {"$ref": f"#/$defs/{item}"}
    out["minItems"] = n if n is not None else lo
    out["maxItems"] = n if n is not None else hi
    return out


def _shape_defs():
    coords = {2: ["coordinate"] * 2, 3: ["coordinate"] * 3}
    return {
        "coordinate": _number(
            -COORD_MAX, COORD_MAX, f"coordinates are limited to |x| <= {COORD_MAX:g} m"
        ),
        "angle": _number(
            -ANGLE_MAX, ANGLE_MAX, f"headings are limited to |theta| <= {ANGLE_MAX:g} rad"
        ),
        "quaternion_component": _number(
            -QUAT_MAX,
            QUAT_MAX,
            f"quaternion components are limited to |q| <= {QUAT_MAX:g}; normalized on load",
        ),
        "semi_axis": _number(
            SEMI_AXIS_MIN,
            SEMI_AXIS_MAX,
            f"semi-axes lie in [{SEMI_AXIS_MIN:g}, {SEMI_AXIS_MAX:.6g}] m, at most the diagonal "
            f"of the largest workspace",
        ),
        "eps": _number(
            EPS_FLOOR,
            2.0,
            f"shape exponents lie in [{EPS_FLOOR:g}, 2]: convex, 2 is the diamond",
        ),
        "vec2": _array("[x, y]", "coordinate", 2),
        "vec3": _array("[x, y, z]", "coordinate", 3),
        "quaternion": _array("[qx, qy, qz, qw]", "quaternion_component", 4),
        "pose2": _array("[x, y, theta]", n=3, prefix=coords[2] + ["angle"]),
        "pose3": _array(
            "[x, y, z, qx, qy, qz, qw]", n=7, prefix=coords[3] + ["quaternion_component"] * 4
        ),
        "goal2": _array("[x, y] or [x, y, theta]", lo=2, hi=3, prefix=coords[2] + ["angle"]),
        "goal3": dict(
            _array(
                "[x, y, z] or [x, y, z, qx, qy, qz, qw]",
                lo=3,
                hi=7,
                prefix=coords[3] + ["quaternion_component"] * 4,
            ),
            anyOf=[{"maxItems": 3}, {"minItems": 7}],
        ),
        "workspace2": _workspace("vec2", "[x, y]"),
        "workspace3": _workspace("vec3", "[x, y, z]"),
        "superellipse": {
            "type": "object",
            "title": "{shape: superellipse, a, b, eps, center: [x, y], theta}",
            "additionalProperties": False,
            "required": ["a", "b", "eps"],
            "properties": {
                "shape": {
                    "const": "superellipse",
                    "description": "the shapes of a 2D scenario are superellipses",
                },
                "a": {"$ref": "#/$defs/semi_axis"},
                "b": {"$ref": "#/$defs/semi_axis"},
                "eps": {"$ref": "#/$defs/eps"},
                "center": {"$ref": "#/$defs/vec2"},
                "theta": {"$ref": "#/$defs/angle"},
            },
        },
        "superquadric": {
            "type": "object",
            "title": "{shape: superquadric, axes: [a1, a2, a3], eps: [e1, e2], center, quaternion}",
            "additionalProperties": False,
            "required": ["axes", "eps"],
            "properties": {
                "shape": {
                    "const": "superquadric",
                    "description": "the shapes of a 3D scenario are superquadrics",
                },
                "axes": _array("[a1, a2, a3]", "semi_axis", 3),
                "eps": _array("[eps1, eps2]", "eps", 2),
                "center": {"$ref": "#/$defs/vec3"},
                "quaternion": {"$ref": "#/$defs/quaternion"},
            },
        },
    }


def _workspace(vec, form):
    return {
        "type": "object",
        "title": f"{{lower: {form}, upper: {form}}}",
        "additionalProperties": False,
        "required": ["lower", "upper"],
        "properties": {"lower": {"$ref": f"#/$defs/{vec}"}, "upper": {"$ref": f"#/$defs/{vec}"}},
    }


def _branch(d):
    shape = "superellipse" if d == 2 else "superquadric"
    return {
        "properties": {
            "workspace": {"$ref": f"#/$defs/workspace{d}"},
            "robot": {"$ref": f"#/$defs/{shape}"},
            "start": {"$ref": f"#/$defs/pose{d}"},
            "goal": {"$ref": f"#/$defs/goal{d}"},
            "obstacles": {"items": {"$ref": f"#/$defs/{shape}"}},
        }
    }


_RELATIONAL = (
    "Checked by the loader (retrieval.scenario.Scenario), not expressible here: "
    f"workspace upper > lower with every side <= {EXTENT_MAX:g} m; every semi-axis <= the "
    "workspace diagonal; obstacle centres, start and goal positions inside the workspace box "
    "grown by its size on every side; workspace diagonal / robot's shortest semi-axis <= "
    f"{SCALE_RATIO_MAX:g}; largest |workspace coordinate| / robot's shortest semi-axis <= "
    f"{OFFSET_RATIO_MAX:g}; quaternion norms >= {QUAT_NORM_MIN:g}; every number finite "
    "(JSON has no NaN or Infinity; YAML's .nan and .inf are refused)."
)


def scenario_schema():
    """The JSON Schema (draft 2020-12) of the scenario format, as a new dict.

    The loader validates with this very structure (:func:`validate_scenario_dict` interprets
    the subset of JSON Schema it uses), and ``retrieval/scenario.schema.json`` is its dump.
    """
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "urn:sq-retrieval:scenario:1",
        "title": "sq-retrieval scenario",
        "description": (
            "A planning problem: a workspace box, a robot superquadric with start and goal, "
            "superquadric obstacles. Units metres and radians; quaternions scalar-last."
        ),
        "$comment": _RELATIONAL,
        "type": "object",
        "additionalProperties": False,
        "required": ["dim", "workspace", "robot", "start", "goal"],
        "properties": {
            "format_version": {
                "const": FORMAT_VERSION,
                "description": f"the supported format version is {FORMAT_VERSION}",
            },
            "name": {"type": "string"},
            "dim": {"enum": [2, 3]},
            "units": {"const": "m", "description": "only metres ('m') are supported"},
            "workspace": {"type": "object"},
            "robot": {"type": "object"},
            "start": {"type": "array"},
            "goal": {"type": "array"},
            "obstacles": {"type": ["array", "null"]},
            "meta": {"type": ["object", "null"], "description": "free-form, echoed"},
        },
        "if": {"properties": {"dim": {"const": 2}}},
        "then": _branch(2),
        "else": _branch(3),
        "$defs": _shape_defs(),
    }


def schema_text():
    """The text of ``retrieval/scenario.schema.json`` (what ``--schema`` writes)."""
    return json.dumps(scenario_schema(), indent=2) + "\n"


_SCHEMA = scenario_schema()


# -- a validator for the subset of JSON Schema used above -------------------------------------
def _is_number(v):
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
        v, (bool, np.bool_)
    )


_TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, (list, tuple)),
    "string": lambda v: isinstance(v, str),
    "number": _is_number,
    "null": lambda v: v is None,
}
_NOUNS = {"object": "a mapping", "array": "a list", "string": "a string", "number": "a number"}


def _kind(v):
    """What a value is, in the file's terms."""
    if v is None:
        return "null"
    if isinstance(v, (bool, np.bool_)):
        return "a boolean"
    for name in ("string", "number", "array", "object"):
        if _TYPES[name](v):
            return _NOUNS[name]
    return type(v).__name__


def _fail(field, value, reason):
    """Raise a one-line ValidationError; long values are abbreviated in the message only."""
    err = ValidationError(field or "scenario", value, reason)
    shown = repr(value)
    if len(shown) > 60:
        shown = shown[:56] + " ..."
    err.args = (f"{err.field}={shown}: {reason}",)
    raise err


def _join(path, key):
    return f"{path}.{key}" if path else str(key)


def _same(value, const):
    if isinstance(value, (bool, np.bool_)) or isinstance(const, bool):
        return type(value) is type(const) and value == const
    if isinstance(const, (int, float)):
        return _is_number(value) and value == const
    return type(value) is type(const) and value == const


def _matches(value, schema):
    try:
        _check(value, schema, "")
    except ValidationError:
        return False
    return True


def _check(value, schema, path):
    """Validate ``value`` against ``schema`` (a subset of draft 2020-12); raise on the first
    error, naming the field by its path."""
    if "$ref" in schema:
        _check(value, _SCHEMA["$defs"][schema["$ref"].rsplit("/", 1)[-1]], path)
    title = schema.get("title")
    why = f" ({schema['description']})" if "description" in schema else ""
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        if not any(_TYPES[t](value) for t in types):
            want = " or ".join(_NOUNS.get(t, t) for t in types)
            form = f" {title}" if title else ""
            _fail(path, value, f"expected {want}{form}, got {_kind(value)}")
    if "const" in schema and not _same(value, schema["const"]):
        _fail(path, value, f"expected {schema['const']!r}{why}{_got(value, schema['const'])}")
    if "enum" in schema and not any(_same(value, e) for e in schema["enum"]):
        want = ", ".join(map(repr, schema["enum"]))
        _fail(path, value, f"expected one of {want}{_got(value, schema['enum'][0])}")
    if _is_number(value):
        # Python ints are exact (and may exceed float range): compare them as they are.
        if not isinstance(value, (int, np.integer)) and not math.isfinite(value):
            _fail(path, value, "expected a finite number")
        if "minimum" in schema and value < schema["minimum"]:
            _fail(path, value, f"must be >= {schema['minimum']:g}{why}")
        if "maximum" in schema and value > schema["maximum"]:
            _fail(path, value, f"must be <= {schema['maximum']:g}{why}")
    if isinstance(value, (list, tuple)):
        n = len(value)
        lo, hi = schema.get("minItems", 0), schema.get("maxItems", math.inf)
        if not lo <= n <= hi or ("anyOf" in schema and not _any_of(value, schema)):
            _fail(path, value, f"expected {title or f'{lo} to {hi} items'}, got {n} items")
        prefix = schema.get("prefixItems", [])
        for i, item in enumerate(value):
            sub = prefix[i] if i < len(prefix) else schema.get("items")
            if sub is not None:
                _check(item, sub, f"{path}[{i}]")
    elif "anyOf" in schema and not _any_of(value, schema):
        _fail(path, value, f"expected {title}" if title else "matches none of the allowed forms")
    if isinstance(value, dict):
        props = schema.get("properties", {})
        if schema.get("additionalProperties") is False:
            for key in value:
                if key not in props:
                    _fail(_join(path, key), value[key], _unknown(key, props))
        for key in schema.get("required", ()):
            if key not in value:
                _fail(_join(path, key), None, "missing")
        for key, sub in props.items():
            if key in value:
                _check(value[key], sub, _join(path, key))
    if "if" in schema:
        branch = schema.get("then") if _matches(value, schema["if"]) else schema.get("else")
        if branch is not None:
            _check(value, branch, path)


def _got(value, want):
    """``", got a boolean"`` where the value is not even of the wanted kind."""
    return "" if _kind(value) == _kind(want) else f", got {_kind(value)}"


def _any_of(value, schema):
    return any(_matches(value, s) for s in schema["anyOf"])


def _unknown(key, props):
    k = str(key).lower()
    close = difflib.get_close_matches(k, list(props), n=1, cutoff=0.6)
    # difflib's ratio misses abbreviations ('quat' is 0.57 from 'quaternion'): prefixes count.
    close = close or [p for p in props if len(k) >= 2 and (p.startswith(k) or k.startswith(p))]
    if close:
        return f"unknown key {key!r}; did you mean {close[0]!r}?"
    return f"unknown key {key!r}; valid keys: {', '.join(props)}"


def validate_scenario_dict(d):
    """Check a parsed scenario file against the schema; raise :class:`ValidationError`.

    Only the static part: types, keys, field shapes and absolute limits. The relational
    limits are checked when the :class:`Scenario` is built (``Scenario.from_dict`` does both).
    """
    if not isinstance(d, dict):
        _fail("scenario", type(d).__name__, "expected a mapping at top level")
    _check(d, _SCHEMA, "")


# -- values -----------------------------------------------------------------------------------
def _vector(name, value, sizes):
    """A tuple of ``sizes`` finite floats; booleans and strings are not numbers."""
    want = " or ".join(map(str, sizes))
    if isinstance(value, np.ndarray) and value.dtype.kind in "iuf":
        arr = value.astype(float).reshape(-1)
    elif isinstance(value, (list, tuple)) and all(
        _is_number(v) or (isinstance(v, np.ndarray) and v.ndim == 0 and v.dtype.kind in "iuf")
        for v in value
    ):
        arr = np.asarray(value, dtype=float).reshape(-1)
    else:
        raise ValidationError(name, value, f"expected a list of {want} numbers")
    if arr.size not in sizes or not np.all(np.isfinite(arr)):
        raise ValidationError(name, value, f"expected {want} finite numbers")
    return tuple(float(v) for v in arr)


def _canonical_robot(sq):
    if sq.dim == 2:
        return Superellipse(sq.a, sq.b, sq.eps)
    return Superquadric(sq.semi_axes, sq.eps1, sq.eps2)


def robot_at(robot, pose):
    """The robot shape placed at a pose row (2D ``[x, y, theta]``, 3D ``[x, y, z, q...]``)."""
    pose = np.asarray(pose, float)
    if robot.dim == 2:
        return robot.with_pose(tuple(pose[:2]), float(pose[2]))
    return robot.with_pose(tuple(pose[:3]), tuple(pose[3:7]))


def _shape_fields(where, s):
    """``(field, value)`` of a shape's semi-axes and exponents, named as in the file."""
    if s.dim == 2:
        return [(f"{where}.a", s.a), (f"{where}.b", s.b)], [(f"{where}.eps", s.eps)]
    axes = [(f"{where}.axes[{k}]", v) for k, v in enumerate(s.semi_axes)]
    return axes, [(f"{where}.eps[0]", s.eps1), (f"{where}.eps[1]", s.eps2)]


def _fmt(v):
    return "[" + ", ".join(f"{x:g}" for x in v) + "]"


def _check_limits(scn):
    """The magnitude limits of the module header that relate fields (and, for scenarios built
    in code, the static ones too). Every message states the limit."""
    d = scn.dim
    lo, hi = np.array(scn.workspace_lower), np.array(scn.workspace_upper)
    for name, corner in (
        ("workspace.lower", scn.workspace_lower),
        ("workspace.upper", scn.workspace_upper),
    ):
        if np.any(np.abs(corner) > COORD_MAX):
            _fail(name, corner, f"coordinates are limited to |x| <= {COORD_MAX:g} m")
    ext = hi - lo
    k = int(np.argmax(ext))
    if ext[k] > EXTENT_MAX:
        _fail(
            "workspace.upper",
            scn.workspace_upper,
            f"the workspace is {ext[k]:.10g} m along {'xyz'[k]}; "
            f"a side is at most {EXTENT_MAX:g} m",
        )
    diag = float(np.linalg.norm(ext))
    box_lo, box_hi = lo - ext, hi + ext
    box = f"the workspace box grown by its size on every side, {_fmt(box_lo)} to {_fmt(box_hi)}"
    shapes = [("robot", scn.robot)] + [(f"obstacles[{i}]", o) for i, o in enumerate(scn.obstacles)]
    for where, s in shapes:
        axes, eps = _shape_fields(where, s)
        for name, v in axes:
            if v < SEMI_AXIS_MIN:
                _fail(name, v, f"a semi-axis is at least {SEMI_AXIS_MIN:g} m")
            if v > diag:
                _fail(name, v, f"a semi-axis is at most the workspace diagonal, {diag:g} m")
        for name, v in eps:
            if v < EPS_FLOOR:
                _fail(name, v, f"shape exponents are at least {EPS_FLOOR:g} (the box to 0.035%)")
        if where == "robot":
            continue
        c = np.asarray(s.center)
        if np.any(c < box_lo) or np.any(c > box_hi):
            _fail(f"{where}.center", tuple(s.center), f"must lie in {box}")
        if d == 2 and abs(s.theta) > ANGLE_MAX:
            _fail(
                f"{where}.theta", s.theta, f"headings are limited to |theta| <= {ANGLE_MAX:g} rad"
            )
    axes, _ = _shape_fields("robot", scn.robot)
    r_name, r_min = min(axes, key=lambda t: t[1])
    if diag > SCALE_RATIO_MAX * r_min:
        _fail(
            r_name,
            r_min,
            f"the workspace diagonal ({diag:g} m) is {diag / r_min:.10g} times the robot's "
            f"shortest semi-axis; at most {SCALE_RATIO_MAX:g} times (planner and path-check "
            "sample counts grow with it)",
        )
    far = max(float(np.max(np.abs(lo))), float(np.max(np.abs(hi))))
    if far > OFFSET_RATIO_MAX * r_min:
        name = "workspace.lower" if np.max(np.abs(lo)) >= np.max(np.abs(hi)) else "workspace.upper"
        _fail(
            name,
            scn.workspace_lower if name.endswith("lower") else scn.workspace_upper,
            f"a coordinate of {far:.10g} m is {far / r_min:.10g} times the robot's shortest "
            f"semi-axis ({r_min:g} m); at most {OFFSET_RATIO_MAX:g} times (float64 round-off "
            "would exceed the distance tolerance)",
        )
    for name, pose in (("start", scn.start), ("goal", scn.goal)):
        p = np.asarray(pose[:d])
        if np.any(p < box_lo) or np.any(p > box_hi):
            _fail(name, pose, f"the position must lie in {box}")
        if d == 2 and len(pose) == 3 and abs(pose[2]) > ANGLE_MAX:
            _fail(name, pose, f"headings are limited to |theta| <= {ANGLE_MAX:g} rad")
        if d == 3 and len(pose) == 7:
            q = np.asarray(pose[3:])
            if np.max(np.abs(q)) > QUAT_MAX:
                _fail(name, pose, f"quaternion components are limited to |q| <= {QUAT_MAX:g}")
            if np.linalg.norm(q) < QUAT_NORM_MIN:
                _fail(name, pose, f"the quaternion needs a norm >= {QUAT_NORM_MIN:g}")


@dataclass(frozen=True)
class Scenario:
    """A planning problem. See the module docstring for the file schema.

    Construction checks everything the file reader does beyond key names and types: shapes
    of the fields, and the magnitude limits (``EXTENT_MAX`` ... ``OFFSET_RATIO_MAX``), so a
    scenario that exists can be written and read back.
    """

    name: str
    dim: int
    workspace_lower: tuple
    workspace_upper: tuple
    robot: object
    start: tuple
    goal: tuple
    obstacles: tuple = ()
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        if isinstance(self.dim, bool) or self.dim not in (2, 3):
            raise ValidationError("dim", self.dim, "expected 2 or 3")
        d = int(self.dim)
        object.__setattr__(self, "dim", d)
        object.__setattr__(self, "name", str(self.name))
        lo = _vector("workspace.lower", self.workspace_lower, (d,))
        hi = _vector("workspace.upper", self.workspace_upper, (d,))
        if not all(h > low for low, h in zip(lo, hi, strict=True)):
            raise ValidationError("workspace.upper", hi, f"must exceed workspace.lower {lo}")
        object.__setattr__(self, "workspace_lower", lo)
        object.__setattr__(self, "workspace_upper", hi)
        if getattr(self.robot, "dim", None) != d:
            raise ValidationError("robot", self.robot, f"expected a {d}D superquadric")
        object.__setattr__(self, "robot", _canonical_robot(self.robot))
        pose_n = 3 if d == 2 else 7
        object.__setattr__(self, "start", _vector("start", self.start, (pose_n,)))
        goal_n = (2, 3) if d == 2 else (3, 7)
        object.__setattr__(self, "goal", _vector("goal", self.goal, goal_n))
        obs = tuple(self.obstacles)
        for i, o in enumerate(obs):
            if getattr(o, "dim", None) != d:
                raise ValidationError(f"obstacles[{i}]", o, f"expected a {d}D superquadric")
        object.__setattr__(self, "obstacles", obs)
        if d == 3:
            q = np.asarray(self.start[3:])
            if np.linalg.norm(q) < QUAT_NORM_MIN:
                raise ValidationError(
                    "start", self.start, f"the quaternion needs a norm >= {QUAT_NORM_MIN:g}"
                )
        _check_limits(self)

    # -- views ------------------------------------------------------------------------------
    @property
    def lower(self):
        return np.array(self.workspace_lower)

    @property
    def upper(self):
        return np.array(self.workspace_upper)

    @property
    def start_position(self):
        return np.array(self.start[: self.dim])

    @property
    def goal_position(self):
        return np.array(self.goal[: self.dim])

    @property
    def goal_orientation(self):
        """Goal heading (2D) or quaternion (3D), or None when the goal orientation is free."""
        if len(self.goal) == self.dim:
            return None
        return self.goal[2] if self.dim == 2 else self.goal[3:]

    def robot_at(self, pose):
        return robot_at(self.robot, pose)

    def replace(self, **changes):
        d = {f: getattr(self, f) for f in self.__dataclass_fields__}
        d.update(changes)
        return Scenario(**d)

    # -- serialization ----------------------------------------------------------------------
    def to_dict(self):
        """The file form (lists and floats; accepted by :meth:`from_dict`)."""
        robot = self.robot.to_dict()
        for k in ("center", "theta", "quaternion"):
            robot.pop(k, None)
        return {
            "format_version": FORMAT_VERSION,
            "name": self.name,
            "dim": self.dim,
            "units": "m",
            "workspace": {"lower": list(self.workspace_lower), "upper": list(self.workspace_upper)},
            "robot": robot,
            "start": list(self.start),
            "goal": list(self.goal),
            "obstacles": [o.to_dict() for o in self.obstacles],
            "meta": dict(self.meta),
        }

    @classmethod
    def from_dict(cls, d):
        """A scenario from its file form, validated strictly (see the module docstring).

        Raises
        ------
        ValidationError
            Naming the field (``obstacles[3].a``), its value and what is accepted.
        """
        validate_scenario_dict(d)
        dim = int(d["dim"])
        ws = d["workspace"]
        robot = sq_from_dict(_robot_dict(d["robot"], dim), where="robot")
        obstacles = d.get("obstacles") or []
        obs = tuple(sq_from_dict(o, where=f"obstacles[{i}]") for i, o in enumerate(obstacles))
        return cls(
            name=d.get("name", "scenario"),
            dim=dim,
            workspace_lower=ws["lower"],
            workspace_upper=ws["upper"],
            robot=robot,
            start=d["start"],
            goal=d["goal"],
            obstacles=obs,
            meta=dict(d.get("meta") or {}),
        )


def _robot_dict(r, dim):
    if "center" not in r:
        r = dict(r)
        r["center"] = [0.0] * dim
    return r


def save_scenario(scn, path):
    """Write a scenario atomically as JSON or YAML (by suffix)."""
    write_mapping(path, scn.to_dict())
