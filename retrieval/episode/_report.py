"""The result of one retrieval episode: a frozen value with a JSON form and a terminal summary."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

from retrieval.tolerances import TOL

__all__ = ["FAILURE_REASONS", "STAGES", "EpisodeReport", "report_from_dict", "format_summary"]

# Typed failure codes, in the order the runner checks them. ``None`` means success.
FAILURE_REASONS = (
    "perception_failed",  # perception.perceive raised; ``detail`` holds the exception
    "nothing_seen",  # perception found no object on the shelf
    "target_not_found",  # no fitted object matches the target
    "no_path",  # the planner failed; ``detail`` holds its reason (e.g. passage_too_narrow)
    "ik_unreachable",  # the arm could not follow the path (IK, joint limits, joint jumps)
    "contact_during_execution",  # arm, gripper or held object touched another object or the shelf
    "object_displaced",  # another object moved > DISPLACEMENT_TOL with no sampled contact
    "target_not_retrieved",  # the path ran without contact but the target did not leave the shelf
    "error",  # an exception or a crashed worker (batch); ``detail`` holds the message
)

# "reference_plan" (is there an exit on the true geometry?) and "evaluate" (errors against
# ground truth) are measurements of the episode, not stages of the robot's pipeline.
STAGES = (
    "scene",
    "reference_plan",
    "sim_setup",
    "observe",
    "perceive",
    "match",
    "evaluate",
    "plan",
    "execute",
    "total",
)

DISPLACEMENT_TOL = TOL.displacement  # metres: "no other object moved more than 1 mm"


def _clean(x):
    """JSON-safe copy: numpy scalars/arrays to Python, non-finite floats to None."""
    try:
        import numpy as np
    except ImportError:  # pragma: no cover
        np = None
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if np is not None and isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if np is not None and isinstance(x, np.generic):
        return _clean(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


@dataclass(frozen=True)
class EpisodeReport:
    """Everything measured in one episode.

    Attributes
    ----------
    success : bool
        Target out of the shelf, no contact with any other object or the shelf, and no other
        object moved more than 1 mm.
    reason : str or None
        One of :data:`FAILURE_REASONS`, None on success.
    detail : str or None
        The planner's reason code for ``no_path`` (e.g. ``passage_too_narrow``), or a message.
    scene, seed, target : identification of the episode.
    safety_margin : float
        Metres added to every obstacle by the planner: the margin the plan was made with
        (``plan["margins_tried"]`` lists the default's fallbacks, if any).
    times : dict
        Seconds per stage (:data:`STAGES`).
    times_cpu : dict
        CPU seconds of this process per stage (``time.process_time``; on a shared machine
        the wall times above depend on the load, these much less).
    perception : dict
        Counts and per-object errors of the fitted footprints against ground truth.
    plan : dict
        Planner outcome: status, reason, min_distance (to the fitted obstacles), arc length,
        poses.
    ground_truth_feasible : bool or None
        Whether the planner finds a path on the true geometry (a feasible exit exists).
    clearance : dict
        ``planned`` (to the fitted obstacles), ``true_geometry`` (the executed path of the true
        target against the true obstacles, exact), ``simulated`` (PyBullet closest points).
    execution : dict
        The simulator's execution report (contacts, displacements, tracking errors).
    scenario : dict
        The planning scenario built from the fitted superellipses (for ``retrieval plot``).
    ground_truth : dict
        ``{"objects": {name: superellipse dict}}``: the true footprints (for plots).
    video : dict or None
        ``{"path", "frames", "duration_s"}`` when a video was written.
    """

    success: bool
    reason: str | None
    detail: str | None = None
    scene: str = "default"
    seed: int | None = None
    target: str | None = None
    safety_margin: float = 0.0
    times: dict = field(default_factory=dict)
    times_cpu: dict = field(default_factory=dict)
    perception: dict = field(default_factory=dict)
    plan: dict = field(default_factory=dict)
    ground_truth_feasible: bool | None = None
    clearance: dict = field(default_factory=dict)
    execution: dict = field(default_factory=dict)
    scenario: dict = field(default_factory=dict)
    ground_truth: dict = field(default_factory=dict)
    video: dict | None = None

    def __post_init__(self):
        if self.reason is not None and self.reason not in FAILURE_REASONS:
            raise ValueError(f"reason={self.reason!r}: expected one of {FAILURE_REASONS}")
        if self.success != (self.reason is None):
            raise ValueError(f"success={self.success} contradicts reason={self.reason!r}")

    def to_dict(self):
        d = _clean(asdict(self))
        d["format"] = "retrieval-episode/1"
        return d

    def to_json(self, **kw):
        return json.dumps(self.to_dict(), **kw)

    def summary(self):
        return format_summary(self.to_dict())


def report_from_dict(d):
    """An :class:`EpisodeReport` from its ``to_dict()`` form (extra keys ignored)."""
    names = EpisodeReport.__dataclass_fields__
    return EpisodeReport(**{k: v for k, v in d.items() if k in names})


def _mm(x):
    return "n/a" if x is None else f"{1e3 * x:.1f} mm"


def _num(x, unit):
    return "n/a" if x is None else f"{x:.2f} {unit}"


def format_summary(d):
    """A few lines for the terminal from an episode's ``to_dict()``."""
    head = "SUCCESS" if d.get("success") else f"FAILURE ({d.get('reason')})"
    if d.get("detail") and not d.get("success"):
        head += f": {d['detail']}"
    seed = "" if d.get("seed") is None else f" seed={d['seed']}"
    lines = [f"episode {d.get('scene')}{seed}: {head}", f"  target      {d.get('target')}"]
    p = d.get("perception") or {}
    if p:
        e = p.get("errors") or {}
        lines.append(
            f"  perception  {p.get('n_matched', 0)}/{p.get('n_true', 0)} objects matched,"
            f" {p.get('n_fitted', 0)} fitted ({p.get('n_flagged', 0)} flagged,"
            f" {p.get('n_rejected', 0)} rejected as shelf parts);"
            f" centre err median {_mm(e.get('center_median'))},"
            f" footprint err max {_mm(e.get('footprint_max'))}"
        )
    pl = d.get("plan") or {}
    if pl:
        lines.append(
            f"  plan        {pl.get('status')}"
            + (f" ({pl.get('reason')})" if pl.get("status") != "success" else "")
            + f", margin {_mm(d.get('safety_margin'))}"
            + (
                f", {pl.get('arc_length', 0):.3f} m, {pl.get('n_poses')} poses"
                if pl.get("status") == "success"
                else ""
            )
        )
    u = p.get("unseen") or {}
    if u:
        avoided = "avoided" if u.get("used") == "cover" else "not avoided"
        if u.get("mode") == "ignore":
            avoided = "ignored"
        lines.append(
            f"  unseen      {u.get('n_views')} views, board seen free on"
            f" {100 * (u.get('free_fraction') or 0):.0f}% of the shelf; unobserved shelf"
            f" {avoided} ({u.get('mode')})" + ("; it blocks every route" if u.get("blocks") else "")
        )
    c = d.get("clearance") or {}
    if c:
        lines.append(
            f"  clearance   planned {_mm(c.get('planned'))}, true geometry"
            f" {_mm(c.get('true_geometry'))}, simulated {_mm(c.get('simulated'))}"
        )
    ex = d.get("execution") or {}
    if ex:
        lines.append(
            f"  execution   target out of shelf: {ex.get('target_out_of_shelf')},"
            f" contacts {len(ex.get('contacts') or [])},"
            f" max displacement {_mm(ex.get('max_displacement'))},"
            f" IK err max {_num((ex.get('tracking_error_mm') or {}).get('max'), 'mm')}"
            f" / {_num((ex.get('tracking_error_deg') or {}).get('max'), 'deg')}"
        )
    t = d.get("times") or {}
    if t:
        lines.append(
            "  times       " + " ".join(f"{k} {t[k]:.2f}s" for k in STAGES if t.get(k) is not None)
        )
    v = d.get("video")
    if v:
        lines.append(f"  video       {v['path']} ({v['frames']} frames, {v['duration_s']:.1f} s)")
    return "\n".join(lines)
