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

The reader is strict: an unknown key at any level (except inside ``meta``) is an error that
suggests the closest valid key; booleans, strings, null, NaN and infinities are not numbers;
2D and 3D fields have their own shapes; magnitudes the planner cannot handle are refused with
the limit stated (see the limits below). The format is published as a JSON Schema (draft
2020-12), ``retrieval/scenario.schema.json``, generated from :func:`scenario_schema` — the same
structure this module validates with (``python -m retrieval.scenario --schema`` rewrites the
file; a test checks that it is current). Limits that relate two fields (a semi-axis against the
workspace diagonal, ...) cannot be written in JSON Schema; they are listed in its ``$comment``
and checked by :class:`Scenario` itself, so a scenario built in code obeys them too and
whatever :meth:`Scenario.to_dict` writes, the reader accepts.

This module is the public face. Below it, bottom-up: the file helpers (:mod:`retrieval.files`),
the format (``retrieval._scenario``), the built-in scenes built with it (:mod:`retrieval.scenes`);
so :func:`load_scenario` resolves a built-in name without importing the planner, and no cycle.

The robot's own ``center``/``theta``/``quaternion`` are ignored: its pose is ``start``. Every
error is a :class:`~retrieval.errors.ValidationError` that names the field
(``obstacles[3].eps``) and the value.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from retrieval._scenario import (
    ANGLE_MAX,
    COORD_MAX,
    EPS_FLOOR,
    EXTENT_MAX,
    FORMAT_VERSION,
    OFFSET_RATIO_MAX,
    QUAT_MAX,
    QUAT_NORM_MIN,
    SCALE_RATIO_MAX,
    SCHEMA_PATH,
    SEMI_AXIS_MAX,
    SEMI_AXIS_MIN,
    Scenario,
    robot_at,
    save_scenario,
    scenario_schema,
    schema_text,
    validate_scenario_dict,
)
from retrieval.errors import ValidationError
from retrieval.files import atomic_path, read_mapping, write_atomic, write_mapping
from retrieval.scenes import BUILTIN_SCENARIOS, builtin_scenario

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


def load_scenario(source):
    """A :class:`Scenario` from a path (``.json``/``.yaml``), a dict, or a built-in name.

    Raises
    ------
    ValidationError
        ``scenario`` when the source is none of these (listing the built-in names), or the
        field of the file that is malformed.
    """
    if isinstance(source, Scenario):
        return source
    if isinstance(source, dict):
        return Scenario.from_dict(source)
    if not isinstance(source, (str, os.PathLike)):
        raise ValidationError("scenario", source, "expected a path, a mapping or a built-in name")
    path = Path(source)
    if not path.exists():
        if str(source) in BUILTIN_SCENARIOS:
            return builtin_scenario(str(source))
        names = ", ".join(sorted(BUILTIN_SCENARIOS))
        raise ValidationError("scenario", str(source), f"no such file or built-in ({names})")
    return Scenario.from_dict(read_mapping(path, "scenario"))


def main(argv=None):
    """``python -m retrieval.scenario --schema [PATH]``: write the JSON Schema (default: the
    packaged ``retrieval/scenario.schema.json``; ``-`` prints it)."""
    p = argparse.ArgumentParser(prog="python -m retrieval.scenario", description=main.__doc__)
    p.add_argument("--schema", nargs="?", const=str(SCHEMA_PATH), metavar="PATH")
    args = p.parse_args(argv)
    if args.schema is None:
        p.print_help()
        return 2
    if args.schema == "-":
        sys.stdout.write(schema_text())
    else:
        write_atomic(args.schema, schema_text())
        print(f"wrote {args.schema}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
