"""Run planners x scenes x trials, score them, write one resumable JSON document.

The document is rewritten atomically after every run, so an interrupted benchmark rerun with the
same output file and configuration skips the ``(scene, planner, trial)`` keys it already holds.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import sys
import time
from importlib.metadata import version
from pathlib import Path

import numpy as np

from retrieval.benchmark._metrics import METRIC_KEYS, score
from retrieval.benchmark._registry import get_planner
from retrieval.benchmark._trials import trial_scenarios
from retrieval.errors import ValidationError
from retrieval.planning._collision import resolution
from retrieval.planning._result import PlannerResult
from retrieval.scenario import Scenario, load_scenario, write_atomic

__all__ = ["SUITES", "resolve_scenes", "run_benchmark", "summarize", "machine_info", "FORMAT"]

FORMAT = "retrieval-bench/1"

SUITES = {
    "paper-2d": ("paper-narrow-2d", "t-block-2d", "u-block-2d"),
    "paper-3d": ("pillars-3d", "trap-3d", "complex-3d", "common-3d"),
}


def resolve_scenes(items):
    """Suite names, built-in scene names, scenario files or Scenario objects -> Scenarios."""
    out = []
    for it in items:
        if isinstance(it, Scenario):
            out.append(it)
        elif isinstance(it, str) and it in SUITES:
            out.extend(load_scenario(name) for name in SUITES[it])
        else:
            out.append(load_scenario(it))
    names = [s.name for s in out]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValidationError("suite", sorted(dup), "scene names must be unique in one run")
    return out


def machine_info():
    """Host, CPU, memory and library versions, for the tables' captions."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = round(int(line.split()[1]) / 2**20, 1)
    except OSError:
        pass
    versions = {"python": platform.python_version(), "numpy": np.__version__}
    for mod in ("scipy", "ompl", "pygad"):
        try:
            versions[mod] = version(mod)
        except Exception:  # noqa: BLE001 - a missing optional package is simply not listed
            pass
    commit = None
    try:
        commit = (
            subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"],
                capture_output=True,
                text=True,
                timeout=5,
                cwd=Path(__file__).resolve().parents[2],
            ).stdout.strip()
            or None
        )
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "hostname": platform.node(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gib": mem,
        "os": platform.platform(),
        "versions": versions,
        "git_commit": commit,
    }


def _q(values, q):
    v = [x for x in values if x is not None]
    return float(np.quantile(v, q)) if v else None


def summarize(records):
    """Per (scene, planner): success count and medians over the validated-successful trials."""
    groups = {}
    for r in records:
        groups.setdefault(r["scene"], {}).setdefault(r["planner"], []).append(r)
    out = {}
    for scene, by_p in groups.items():
        out[scene] = {}
        for planner, rs in by_p.items():
            ok = [r for r in rs if r["success"]]
            s = {
                "trials": len(rs),
                "successes": len(ok),
                "success_rate": len(ok) / len(rs) if rs else 0.0,
                "time_median_s": _q([r["time_to_solution_s"] for r in ok], 0.5),
                "time_p90_s": _q([r["time_to_solution_s"] for r in ok], 0.9),
                "wall_time_median_s": _q([r["time_s"] for r in rs], 0.5),
                "failure_reasons": sorted({r["reason"] for r in rs if not r["success"]}),
            }
            for k in METRIC_KEYS:
                s[f"{k}_median"] = _q([r[k] for r in ok], 0.5)
            s["min_body_clearance_worst"] = min((r["min_body_clearance"] for r in ok), default=None)
            s["min_point_clearance_worst"] = min(
                (r["min_point_clearance"] for r in ok), default=None
            )
            ttc = [
                r["info"].get("time_to_target_clearance_s")
                for r in rs
                if "time_to_target_clearance_s" in r["info"]
            ]
            if ttc:
                s["reached_target_clearance"] = sum(t is not None for t in ttc)
                s["time_to_target_clearance_median_s"] = _q(ttc, 0.5)
            out[scene][planner] = s
    return out


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _load_existing(path, config):
    path = Path(path)
    if not path.exists():
        return []
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValidationError(
            "json", str(path), f"exists but cannot be read for resuming: {e}"
        ) from None
    old = doc.get("config", {})
    for key in ("seed", "time_limit", "options"):
        if old.get(key) != config.get(key):
            raise ValidationError(
                "json",
                str(path),
                f"holds a run with {key}={old.get(key)!r}, not {config.get(key)!r}; "
                "use another output file to start a new run",
            )
    return list(doc.get("records", []))


def run_benchmark(
    scenes,
    planners,
    *,
    trials=20,
    seed=0,
    time_limit=10.0,
    options=None,
    json_path=None,
    progress=True,
    command=None,
    keep_poses=False,
):
    """Run every planner on every trial of every scene and return the results document.

    Parameters
    ----------
    scenes : list
        Suite names (``"paper-2d"``, ``"paper-3d"``), built-in scene names, scenario paths or
        :class:`Scenario` objects.
    planners : list of str
        Names from :data:`PLANNERS`.
    trials : int
        Trials per scene (trial 0 is the scene as given, see ``_trials``).
    options : dict, optional
        ``{planner: {option: value}}`` passed to the planner functions.
    json_path : path, optional
        Written atomically after each run; an existing file with the same configuration is
        resumed (its finished keys are skipped).
    keep_poses : bool
        Store each path in the records (large).
    """
    from tqdm import tqdm  # 13 ms at import: `retrieval plan` imports this package too

    if int(trials) < 1:
        raise ValidationError("trials", trials, "need at least 1")
    if not float(time_limit) > 0:
        raise ValidationError("time_limit", time_limit, "must be > 0")
    fns = {p: get_planner(p) for p in planners}
    options = {k: dict(v) for k, v in (options or {}).items()}
    for k in options:
        get_planner(k)
    scns = resolve_scenes(scenes)
    # sq-voronoi first: its clearance is RRT*'s target in the same trial.
    order = sorted(planners, key=lambda p: p != "sq-voronoi")
    config = {
        "scenes": [s.name for s in scns],
        "planners": list(planners),
        "trials": int(trials),
        "seed": int(seed),
        "time_limit": float(time_limit),
        "options": _jsonable(options),
    }
    records = _load_existing(json_path, config) if json_path else []
    done = {(r["scene"], r["planner"], r["trial"]) for r in records}
    doc = {
        "format": FORMAT,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": command or " ".join(sys.argv),
        "machine": machine_info(),
        "config": config,
        "records": records,
    }
    total = len(scns) * int(trials) * len(order)
    bar = tqdm(total=total, disable=not progress, desc="bench", unit="run", file=sys.stderr)
    bar.update(sum(1 for k in done if k[0] in config["scenes"] and k[1] in planners))
    t_all = time.perf_counter()
    for scn in scns:
        step, angle = resolution(scn)
        for trial, tscn in enumerate(trial_scenarios(scn, trials, seed)):
            target = None
            for planner in order:
                key = (scn.name, planner, trial)
                prev = next(
                    (r for r in records if (r["scene"], r["planner"], r["trial"]) == key), None
                )
                if planner == "sq-voronoi" and prev is not None and prev["success"]:
                    target = prev["min_body_clearance"]
                if key in done:
                    continue
                bar.set_postfix_str(f"{scn.name} {planner} #{trial}")
                opts = dict(options.get(planner, {}))
                if planner in ("rrtstar", "bitstar") and target is not None:
                    opts.setdefault("target_clearance", target)
                try:
                    res = fns[planner](
                        tscn, time_limit=float(time_limit), seed=int(seed) * 1000 + trial, **opts
                    )
                except ValidationError:
                    raise
                except Exception as e:  # noqa: BLE001 - one crashing baseline must not end the run
                    res = PlannerResult("failure", f"crash: {type(e).__name__}: {e}", None, 0.0, {})
                rec = {
                    "scene": scn.name,
                    "dim": scn.dim,
                    "planner": planner,
                    "trial": trial,
                    "start": list(tscn.start),
                    "goal": list(tscn.goal),
                    "validation_step": [step, angle],
                    **score(tscn, res, step, angle),
                    "info": _jsonable(res.info),
                }
                if keep_poses and res.poses is not None:
                    rec["poses"] = res.poses.tolist()
                if planner == "sq-voronoi" and rec["success"]:
                    target = rec["min_body_clearance"]
                records.append(_jsonable(rec))
                done.add(key)
                bar.update(1)
                if json_path:
                    doc["summary"] = summarize(records)
                    doc["elapsed_s"] = time.perf_counter() - t_all
                    write_atomic(json_path, json.dumps(doc, indent=1))
    bar.close()
    doc["summary"] = summarize(records)
    if json_path:
        write_atomic(json_path, json.dumps(doc, indent=1))
    return doc
