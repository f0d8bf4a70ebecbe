"""The scenario format: a workspace box, a robot SQ with start and goal, SQ obstacles.

One schema for 2D and 3D, in JSON or YAML (by file suffix), units metres and radians::

    format_version: 1
    name: paper-narrow-2d
    dim: 2
    workspace: {lower: [x0, y0], upper: [x1, y1]}
    robot: {shape: superellipse, a: 0.035, b: 0.01, eps: 1.0}      # shape only
    start: [x, y, theta]                  # 3D: [x, y, z, qx, qy, qz, qw]
    goal: [x, y]                          # or [x, y, theta]; 3D: [x, y, z] or a full pose
    obstacles:
      - {shape: superellipse, a: .., b: .., eps: .., center: [x, y], theta: ..}
      - {shape: superquadric, axes: [a1, a2, a3], eps: [e1, e2], center: [..], quaternion: [..]}
    meta: {}                              # free-form, echoed

The robot's own ``center``/``theta``/``quaternion`` are ignored: its pose is ``start``. Every
error names the field (``obstacles[3].eps``) and the value.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse, Superquadric, quat_to_matrix, sq_from_dict

__all__ = [
    "FORMAT_VERSION",
    "Scenario",
    "load_scenario",
    "save_scenario",
    "write_atomic",
    "atomic_path",
    "read_mapping",
    "write_mapping",
    "robot_at",
]

FORMAT_VERSION = 1


@contextlib.contextmanager
def atomic_path(path):
    """A temporary path beside ``path`` (same suffix) that replaces ``path`` on success.

    Write the file to the yielded path; when the block ends normally it is renamed over
    ``path`` (one atomic step), otherwise it is removed, so ``path`` never holds half a file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_atomic(path, text):
    """Write ``text`` to ``path`` through a temporary file in the same folder."""
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write(text)


def read_mapping(path, field="path"):
    """Parse a JSON or YAML file (by suffix); a parse error names ``field`` and the path."""
    path = Path(path)
    text = path.read_text()
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            return yaml.safe_load(text)
        return json.loads(text)
    except Exception as e:  # noqa: BLE001 - any parse error becomes one named message
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValidationError(field, str(path), f"cannot parse: {first}") from None


def write_mapping(path, data):
    """Write ``data`` atomically as JSON, or YAML for ``.yaml``/``.yml``."""
    path = Path(path)
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        text = yaml.safe_dump(data, sort_keys=False)
    else:
        text = json.dumps(data, indent=2)
    write_atomic(path, text)


def _vector(name, value, sizes):
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValidationError(name, value, f"expected a list of {sizes} numbers") from None
    if arr.size not in sizes or not np.all(np.isfinite(arr)):
        raise ValidationError(
            name, value, f"expected {' or '.join(map(str, sizes))} finite numbers"
        )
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


@dataclass(frozen=True)
class Scenario:
    """A planning problem. See the module docstring for the file schema."""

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
        if self.dim not in (2, 3):
            raise ValidationError("dim", self.dim, "expected 2 or 3")
        d = self.dim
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
            if np.linalg.norm(q) < 1e-9:
                raise ValidationError("start", self.start, "quaternion part must be non-zero")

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

    @property
    def start_rotation(self):
        if self.dim == 2:
            from retrieval.geometry import rot2

            return rot2(self.start[2])
        return quat_to_matrix(self.start[3:])

    def robot_at(self, pose):
        return robot_at(self.robot, pose)

    def replace(self, **changes):
        d = {f: getattr(self, f) for f in self.__dataclass_fields__}
        d.update(changes)
        return Scenario(**d)

    # -- serialization ----------------------------------------------------------------------
    def to_dict(self):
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
        if not isinstance(d, dict):
            raise ValidationError("scenario", type(d).__name__, "expected a mapping at top level")
        ver = d.get("format_version", FORMAT_VERSION)
        if ver != FORMAT_VERSION:
            raise ValidationError("format_version", ver, f"supported: {FORMAT_VERSION}")
        units = d.get("units", "m")
        if units != "m":
            raise ValidationError("units", units, "only metres ('m') are supported")
        for key in ("dim", "workspace", "robot", "start", "goal"):
            if key not in d:
                raise ValidationError(key, None, "missing")
        dim = d["dim"]
        if dim not in (2, 3):
            raise ValidationError("dim", dim, "expected 2 or 3")
        ws = d["workspace"]
        if not isinstance(ws, dict) or "lower" not in ws or "upper" not in ws:
            raise ValidationError("workspace", ws, "expected {lower: [...], upper: [...]}")
        robot = sq_from_dict(_robot_dict(d["robot"]), where="robot")
        obstacles = d.get("obstacles") or []
        if not isinstance(obstacles, list):
            raise ValidationError("obstacles", obstacles, "expected a list")
        obs = tuple(sq_from_dict(o, where=f"obstacles[{i}]") for i, o in enumerate(obstacles))
        meta = d.get("meta") or {}
        if not isinstance(meta, dict):
            raise ValidationError("meta", meta, "expected a mapping")
        return cls(
            name=str(d.get("name", "scenario")),
            dim=dim,
            workspace_lower=ws["lower"],
            workspace_upper=ws["upper"],
            robot=robot,
            start=d["start"],
            goal=d["goal"],
            obstacles=obs,
            meta=meta,
        )


def _robot_dict(r):
    if isinstance(r, dict) and "center" not in r:
        r = dict(r)
        r["center"] = [0.0, 0.0] if "a" in r else [0.0, 0.0, 0.0]
    return r


def load_scenario(source):
    """A :class:`Scenario` from a path (``.json``/``.yaml``), a dict, or a built-in name."""
    if isinstance(source, Scenario):
        return source
    if isinstance(source, dict):
        return Scenario.from_dict(source)
    if not isinstance(source, (str, os.PathLike)):
        raise ValidationError("scenario", source, "expected a path, a mapping or a built-in name")
    path = Path(source)
    if not path.exists():
        try:
            from retrieval.planning import BUILTIN_SCENARIOS, builtin_scenario
        except ImportError:
            BUILTIN_SCENARIOS = {}
        if str(source) in BUILTIN_SCENARIOS:
            return builtin_scenario(str(source))
        names = ", ".join(sorted(BUILTIN_SCENARIOS)) or "none"
        raise ValidationError("scenario", str(source), f"no such file or built-in ({names})")
    data = read_mapping(path, "scenario")
    return Scenario.from_dict(data)


def save_scenario(scn, path):
    """Write a scenario atomically as JSON or YAML (by suffix)."""
    write_mapping(path, scn.to_dict())
