"""Markdown (the paper's layout, with its numbers beside ours), CSV, and OMPL benchmark logs."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from retrieval.benchmark._metrics import METRIC_KEYS
from retrieval.benchmark._paper import PAPER_METHOD, PAPER_SCENE, PAPER_TABLES
from retrieval.scenario import write_atomic

__all__ = ["render_markdown", "render_csv", "write_ompl_logs", "claims", "CSV_FIELDS"]

CSV_FIELDS = (
    "scene",
    "dim",
    "planner",
    "trial",
    "success",
    "reported_status",
    "reason",
    "validated",
    "time_s",
    "time_to_solution_s",
    *METRIC_KEYS,
    "check_reason",
    "start",
    "goal",
)

_LABEL = {
    "sq-voronoi": "sq-voronoi (ours)",
    "astar": "A*",
    "rrtstar": "RRT* (OMPL)",
    "rrtconnect": "RRT-Connect (OMPL)",
    "bitstar": "BIT* (OMPL)",
    "ga": "GA (pygad)",
    "sphere": "sphere (GCOPTER-like)",
}


def _fmt(x, nd=3):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if abs(x) >= 100:
        return f"{x:.1f}"
    if abs(x) >= 1:
        return f"{x:.{max(nd - 1, 1)}f}"
    return f"{x:.{nd}f}"


def _unit(dim):
    # 2D at shelf scale prints clearances in mm, 3D in m, as the paper does.
    return ("mm", 1e3) if dim == 2 else ("m", 1.0)


def _table(doc, scenes, planners, dim):
    summ = doc["summary"]
    unit, k = _unit(dim)
    head = ["Method", "Metric", *scenes]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    metrics = [
        ("success (validated)", lambda s: f"{s['successes']}/{s['trials']}", True),
        ("planning time (s), median", lambda s: _fmt(s["time_median_s"]), False),
        ("planning time (s), p90", lambda s: _fmt(s["time_p90_s"]), False),
        ("arc length (m)", lambda s: _fmt(s["arc_length_median"]), False),
        (
            f"min point clearance ({unit})",
            lambda s: _fmt(
                None
                if s["min_point_clearance_median"] is None
                else s["min_point_clearance_median"] * k,
                2,
            ),
            False,
        ),
        (
            f"min body clearance ({unit})",
            lambda s: _fmt(
                None
                if s["min_body_clearance_median"] is None
                else s["min_body_clearance_median"] * k,
                2,
            ),
            False,
        ),
        ("total turning (rad)", lambda s: _fmt(s["total_turning_median"]), False),
        ("poses", lambda s: _fmt(s["n_poses_median"], 0), False),
    ]
    for p in planners:
        for i, (name, f, always) in enumerate(metrics):
            cells = []
            for sc in scenes:
                s = summ.get(sc, {}).get(p)
                if s is None:
                    cells.append("n/a")
                elif s["successes"] == 0 and not always:
                    cells.append("-")
                else:
                    cells.append(f(s))
            lines.append(
                f"| {_LABEL.get(p, p) if i == 0 else ''} | {name} | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines)


def _paper_table(key):
    t = PAPER_TABLES[key]
    u = t["distance_unit"]
    head = ["Method", "Metric", *t["columns"]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, rows in t["rows"].items():
        for i, (name, field) in enumerate(
            [
                ("planning time (s)", "time"),
                ("arc length (m)", "length"),
                (f"min-distance ({u})", "distance"),
            ]
        ):
            vals = ["-" if v is None else f"{v:g}" for v in rows[field]]
            lines.append(f"| {m if i == 0 else ''} | {name} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def _stage_medians(doc, scene):
    """Median seconds per sq-voronoi stage over the scene's successful trials."""
    rs = [
        r
        for r in doc["records"]
        if r["scene"] == scene and r["planner"] == "sq-voronoi" and r["success"]
    ]
    keys = {k for r in rs for k in r["info"].get("timing_s", {})}
    return {
        k: float(np.median([r["info"]["timing_s"].get(k, 0.0) for r in rs]))
        for k in keys
        if k not in ("build_total",)
    }


def claims(doc):
    """The checks the project's claims rest on, computed from the summary (one line each)."""
    summ = doc["summary"]
    out = []
    for scene, by_p in summ.items():
        ours = by_p.get("sq-voronoi")
        if ours is None:
            continue
        out.append(
            f"- {scene}: sq-voronoi succeeded on {ours['successes']}/{ours['trials']} trials."
        )
        stages = _stage_medians(doc, scene)
        if stages:
            top = sorted(stages.items(), key=lambda kv: -kv[1])[:4]
            out.append(
                "  - sq-voronoi median stage times: "
                + ", ".join(f"{k} {v:.3g} s" for k, v in top)
                + (
                    "; total without its own final validation "
                    f"{stages['total'] - stages['validate']:.3g} s"
                    if "validate" in stages and "total" in stages
                    else ""
                )
                + "."
            )
        for key, label in (
            ("min_point_clearance_median", "min point clearance"),
            ("min_body_clearance_median", "min body clearance"),
        ):
            others = {
                p: s[key] for p, s in by_p.items() if p != "sq-voronoi" and s[key] is not None
            }
            if ours[key] is None:
                continue
            best = max(others.items(), key=lambda kv: kv[1], default=None)
            if best is None:
                out.append(f"  - {label}: no other planner succeeded.")
            elif ours[key] >= best[1]:
                out.append(
                    f"  - {label}: largest ({ours[key]:.4g} vs next {best[0]} {best[1]:.4g})."
                )
            else:
                out.append(
                    f"  - {label}: NOT largest ({ours[key]:.4g} < {best[0]} {best[1]:.4g}, "
                    f"short by {best[1] - ours[key]:.3g})."
                )
        rrt = by_p.get("rrtstar")
        if rrt is not None:
            if rrt["time_median_s"] is None:
                tl = doc["config"]["time_limit"]
                out.append(f"  - RRT* found no solution on any trial within {tl} s.")
            elif ours["time_median_s"]:
                ratio = rrt["time_median_s"] / ours["time_median_s"]
                out.append(
                    f"  - median RRT* first-solution time / sq-voronoi median time = {ratio:.1f}x "
                    f"({rrt['time_median_s']:.3g} s / {ours['time_median_s']:.3g} s; "
                    f"RRT* solved {rrt['successes']}/{rrt['trials']})."
                )
            if "reached_target_clearance" in rrt:
                out.append(
                    f"  - RRT* reached sq-voronoi's body clearance on "
                    f"{rrt['reached_target_clearance']}/{rrt['trials']} trials."
                )
        for p, s in by_p.items():
            if p != "sq-voronoi" and s["successes"] < s["trials"]:
                out.append(
                    f"  - {p}: {s['successes']}/{s['trials']} ({', '.join(s['failure_reasons'])})."
                )
    return "\n".join(out)


def render_markdown(doc):
    """The results document as markdown: our table(s), the paper's, the claim checks."""
    cfg = doc["config"]
    m = doc["machine"]
    by_dim = {}
    for r in doc["records"]:
        by_dim.setdefault(r["dim"], [])
        if r["scene"] not in by_dim[r["dim"]]:
            by_dim[r["dim"]].append(r["scene"])
    planners = [p for p in cfg["planners"]]
    parts = [
        "# Benchmark results",
        "",
        f"Command: `{doc.get('command', '')}`",
        "",
        f"Machine: {m.get('cpu')} ({m.get('cores')} cores, {m.get('memory_gib')} GiB), "
        f"{m.get('os')}; versions {m.get('versions')}; commit {m.get('git_commit')}.",
        "",
        f"Trials per scene: {cfg['trials']} (seed {cfg['seed']}; trial 0 is the scene's own "
        "start/goal, the others are drawn from the free space around them); time limit "
        f"{cfg['time_limit']} s.",
        "Success = the path passes the shared exact check (robot body densified, start/goal, "
        "workspace); `-` = no validated success within the time limit. Metrics are medians over "
        "the successful trials. Planning time is the time to the first solution for the anytime "
        "planners (RRT*, BIT*; their path metrics are of the best path at the time limit) and "
        "the wall time otherwise.",
        "",
    ]
    for dim in sorted(by_dim):
        scenes = by_dim[dim]
        parts += [f"## {dim}D scenes (this run)", "", _table(doc, scenes, planners, dim), ""]
        key = f"{dim}d"
        cols = [PAPER_SCENE.get(s, "?") for s in scenes]
        methods = ", ".join(f"{PAPER_METHOD[p]} = {p}" for p in planners if p in PAPER_METHOD)
        parts += [
            f"### The paper's {dim}D table, for reference "
            "(quoted from the paper, MATLAB, 5 trials)",
            "",
            f"Columns map: {', '.join(f'{s} = {c}' for s, c in zip(scenes, cols, strict=True))}; "
            f"methods: {methods}. "
            "The paper's min-distance is the robot-to-obstacle distance as it measured it.",
            "",
            _paper_table(key),
            "",
        ]
    parts += ["## Claim checks (computed from this run)", "", claims(doc), ""]
    return "\n".join(parts)


def render_csv(doc):
    """One row per (scene, planner, trial)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(CSV_FIELDS), extrasaction="ignore")
    w.writeheader()
    for r in doc["records"]:
        row = dict(r)
        row["start"] = " ".join(f"{v:.6g}" for v in r["start"])
        row["goal"] = " ".join(f"{v:.6g}" for v in r["goal"])
        w.writerow(row)
    return buf.getvalue()


_OMPL_PROPS = (
    ("time REAL", lambda r: r["time_s"]),
    ("solved BOOLEAN", lambda r: int(bool(r["success"]))),
    ("approximate solution BOOLEAN", lambda r: 0),
    ("correct solution BOOLEAN", lambda r: int(bool(r["validated"]))),
    ("first solution time REAL", lambda r: r["time_to_solution_s"]),
    ("solution length REAL", lambda r: r["arc_length"]),
    ("solution clearance REAL", lambda r: r["min_body_clearance"]),
    ("min point clearance REAL", lambda r: r["min_point_clearance"]),
    ("total turning REAL", lambda r: r["total_turning"]),
    ("solution segments INTEGER", lambda r: None if r["n_poses"] is None else r["n_poses"] - 1),
)


def _ompl_val(v):
    if v is None:
        return "nan"
    if isinstance(v, bool):
        return str(int(v))
    return repr(float(v)) if isinstance(v, float) else str(v)


def write_ompl_logs(doc, out):
    """One OMPL benchmark log per scene: ``out`` itself for one scene, else ``<stem>.<scene>.log``.

    The format is what ``ompl_benchmark_statistics`` parses (one experiment per file), so
    ``ompl_benchmark_statistics FILE... -d bench.db`` gives a Planner Arena database. Failed runs
    carry ``solved = 0`` and ``nan`` metrics. Returns the paths written.
    """
    out = Path(out)
    m = doc["machine"]
    cfg = doc["config"]
    scenes = []
    for r in doc["records"]:
        if r["scene"] not in scenes:
            scenes.append(r["scene"])
    paths = []
    version = m.get("versions", {}).get("ompl", "0.0.0")
    for scene in scenes:
        recs = [r for r in doc["records"] if r["scene"] == scene]
        path = (
            out if len(scenes) == 1 else out.with_name(f"{out.stem}.{scene}{out.suffix or '.log'}")
        )
        lines = [
            f"OMPL version {version}",
            f"Experiment {scene.replace(' ', '_')}",
            "0 experiment properties",
            f"Running on {(m.get('hostname') or 'unknown').replace(' ', '_')}",
            f"Starting at {doc.get('created', '')}",
            "<<<|",
            f"retrieval bench: scene {scene}, planners {', '.join(cfg['planners'])}, "
            f"validation step {recs[0]['validation_step'] if recs else ''}",
            "|>>>",
            "<<<|",
            f"{m.get('cpu')} ({m.get('cores')} cores)",
            "|>>>",
            f"{cfg['seed']} is the random seed",
            f"{cfg['time_limit']} seconds per run",
            "0 MB per run",
            f"{cfg['trials']} runs per planner",
            f"{sum(r['time_s'] for r in recs):.3f} seconds spent to collect the data",
            "0 enum types",
        ]
        planners = [p for p in cfg["planners"] if any(r["planner"] == p for r in recs)]
        lines.append(f"{len(planners)} planners")
        for p in planners:
            rs = sorted((r for r in recs if r["planner"] == p), key=lambda r: r["trial"])
            lines += [p, "0 common properties", f"{len(_OMPL_PROPS)} properties for each run"]
            lines += [name for name, _ in _OMPL_PROPS]
            lines.append(f"{len(rs)} runs")
            for r in rs:
                lines.append("; ".join(_ompl_val(f(r)) for _, f in _OMPL_PROPS) + "; ")
            lines.append(".")
        write_atomic(path, "\n".join(lines) + "\n")
        paths.append(path)
    return paths
