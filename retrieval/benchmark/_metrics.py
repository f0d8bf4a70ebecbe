"""One scoring of every planner's output, on the shared exact path check."""

from __future__ import annotations

import numpy as np

from retrieval.planning._collision import resolution
from retrieval.validation import check_path, path_metrics

__all__ = ["score", "METRIC_KEYS"]

METRIC_KEYS = (
    "arc_length",
    "min_body_clearance",
    "min_point_clearance",
    "total_turning",
    "n_poses",
)


def _num(x):
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None


def score(scenario, result, max_step=None, max_angle=None):
    """Score one :class:`PlannerResult` against ``scenario``.

    ``success`` is True only when the planner reported success *and* the path passes
    :func:`retrieval.validation.check_path` (exact body, densified at the scenario's validation
    resolution, start/goal reached, inside the workspace). A path the planner returned but the
    check rejects is a failure with ``reason = "validation_failed: ..."``.

    Returns
    -------
    dict
        ``success, reported_status, reason, validated, check_reason, time_s,
        time_to_solution_s`` and the :data:`METRIC_KEYS` (None without a path).
    """
    if max_step is None or max_angle is None:
        s, a = resolution(scenario)
        max_step = s if max_step is None else max_step
        max_angle = a if max_angle is None else max_angle
    out = {
        "reported_status": result.status,
        "reason": result.reason,
        "time_s": float(result.time_s),
        "time_to_solution_s": _num(result.info.get("first_solution_s", result.time_s)),
        "validated": False,
        "check_reason": None,
        **{k: None for k in METRIC_KEYS},
    }
    if result.poses is None or len(result.poses) == 0:
        out["success"] = False
        out["reason"] = result.reason or "no_path"
        return out
    chk = check_path(scenario, result.poses, max_step=max_step, max_angle=max_angle)
    pm = path_metrics(result.poses, scenario.dim)
    out.update(
        validated=bool(chk.ok),
        check_reason=chk.reason,
        arc_length=_num(pm["arc_length"]),
        total_turning=_num(pm["total_turning"]),
        n_poses=int(pm["n_poses"]),
        min_body_clearance=_num(chk.min_body_clearance),
        min_point_clearance=_num(chk.min_point_clearance),
    )
    out["success"] = bool(result.ok and chk.ok)
    if result.ok and not chk.ok:
        out["reason"] = f"validation_failed: {chk.reason}"
    return out
