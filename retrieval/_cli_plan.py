"""``retrieval plan SCENARIO --json OUT``: plan and write the plan JSON (atomically).

``--planner`` takes any name of the benchmark's planner table (:mod:`retrieval.benchmark`), so
this command-line module sits in the top layer, beside :mod:`retrieval.cli`; it imports the
table only for another planner than sq-voronoi, which keeps the cold start of ``retrieval plan
NAME`` to the planner's own imports.
"""

from __future__ import annotations

import json
import math

import numpy as np

from retrieval.errors import ValidationError
from retrieval.planning import plan
from retrieval.scenario import load_scenario, write_atomic
from retrieval.validation import check_path, path_metrics

__all__ = ["register", "run"]


def register(subparsers):
    p = subparsers.add_parser("plan", help="plan a path for a scenario file or built-in name")
    p.add_argument("scenario", help="scenario file (.json/.yaml) or built-in name")
    p.add_argument("--json", dest="json_out", required=True, help="output plan JSON path")
    p.add_argument("--planner", default="sq-voronoi", help="planner name (default sq-voronoi)")
    p.add_argument("--growth", choices=("exact", "paper"), default="exact")
    p.add_argument("--no-smoothing", action="store_true", help="skip DMP smoothing")
    p.add_argument("--margin", type=float, default=0.0, help="safety margin in metres")
    p.set_defaults(func=run)
    return p


def _other_planner(name, scn, args):
    # The benchmark package only for another planner: `retrieval plan NAME` does not pay it.
    from retrieval.benchmark import get_planner

    fn = get_planner(name)
    res = fn(scn)
    poses = np.asarray(res.poses if res.poses is not None else np.zeros((0, 3)), float)
    out = {
        "status": res.status,
        "reason": res.reason,
        "planner": name,
        "poses": poses.tolist(),
        "timing_s": {"total": float(res.time_s)},
        "scenario": scn.to_dict(),
    }
    if res.status == "success" and len(poses):
        chk = check_path(scn, poses)
        m = path_metrics(poses, scn.dim)
        out.update(
            arc_length=m["arc_length"],
            min_distance=chk.min_body_clearance,
            min_distance_point=chk.min_point_clearance,
        )
        if not chk.ok:
            out.update(status="failure", reason="validation_failed")
    return out, json.dumps(out, indent=1)


def run(args):
    scn = load_scenario(args.scenario)
    if args.planner != "sq-voronoi":
        out, text = _other_planner(args.planner, scn, args)
        write_atomic(args.json_out, text)
        print(f"{args.planner} {scn.name}: {out['status']} ({out.get('reason')})")
        return 0 if out["status"] == "success" else 1
    if not math.isfinite(args.margin) or args.margin < 0:
        raise ValidationError("--margin", args.margin, "expected metres >= 0")
    p = plan(scn, growth=args.growth, smoothing=not args.no_smoothing, safety_margin=args.margin)
    write_atomic(args.json_out, json.dumps(p.to_dict(), indent=1))
    if p.ok:
        print(
            f"sq-voronoi {scn.name}: success, {len(p.poses)} poses, arc {p.arc_length:.3f} m, "
            f"min distance {p.min_distance:.4f} m, {p.timing_s['total'] * 1e3:.0f} ms"
        )
        return 0
    print(f"sq-voronoi {scn.name}: failure ({p.reason}): {p.message}")
    return 1
