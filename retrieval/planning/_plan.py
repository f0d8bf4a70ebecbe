"""The plan value object and its failure reasons."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Plan", "REASONS", "PLANNER_NAME"]

PLANNER_NAME = "sq-voronoi"

REASONS = (
    "start_in_collision",
    "goal_in_collision",
    "start_outside_workspace",
    "goal_outside_workspace",
    "passage_too_narrow",
    "no_path",
    "time_limit",
    "validation_failed",
)


def _num(x):
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None


@dataclass(frozen=True)
class Plan:
    """Result of :func:`retrieval.planning.plan` (a success only if it passed ``check_path``).

    Attributes
    ----------
    status : {"success", "failure"}
    reason : str or None
        One of :data:`REASONS` on failure.
    message : str
    planner : str
    poses : ndarray, shape (n, 3) or (n, 7)
        Final path (2D rows ``[x, y, theta]``, 3D rows ``[x, y, z, qx, qy, qz, qw]``); empty
        on failure.
    raw_poses : ndarray
        The path before smoothing: the roadmap path with orientations and turns, after the
        shortcut pass when it is on (``diagram.raw_path`` holds the roadmap waypoints).
    arc_length, total_turning : float
        Metres, radians (``retrieval.validation.path_metrics``).
    min_distance : float
        Exact robot body to obstacles over the densified path (``PathCheck``).
    min_distance_point : float
        Path centre to the original obstacles (the paper's metric).
    timing_s : dict
        Seconds per stage and ``"total"``.
    diagram : VoronoiDiagram or None
    smoothing : str
        Which result was kept: ``"dmp(w=N)"`` (DMP with N basis functions per dimension; the
        second, larger N is the first fallback), ``"dmp+raw-local"`` (DMP with the colliding
        windows replaced by the unsmoothed path), ``"dmp-rescue"`` (a DMP curve where the
        roadmap path's own turns failed), ``"shortcut"`` / ``"raw"`` (unsmoothed), ``"off"``.
    check : PathCheck or None
    scenario : Scenario
    details : dict
        ``"stage"``: which stage decided (``"roadmap"``, ``"lattice"`` or ``"certificate"``);
        after an escalation also ``"roadmap_failure"`` (the roadmap's own reason and message),
        ``"lattice"`` (finest cell size, orientations, levels, which bound was reached) and,
        for ``passage_too_narrow``, ``"certificate"`` (the proof: enclosing obstacles and walls,
        the disk radius, the grid resolution).
    """

    status: str
    reason: str | None
    message: str
    planner: str
    poses: np.ndarray
    raw_poses: np.ndarray
    arc_length: float
    total_turning: float
    min_distance: float
    min_distance_point: float
    timing_s: dict
    diagram: object
    smoothing: str
    check: object
    scenario: object
    details: dict = field(default_factory=dict)

    @property
    def ok(self):
        return self.status == "success"

    def to_dict(self):
        """The JSON form written by ``retrieval plan``."""
        return {
            "status": self.status,
            "reason": self.reason,
            "message": self.message,
            "planner": self.planner,
            "poses": np.asarray(self.poses, float).tolist(),
            "arc_length": _num(self.arc_length),
            "total_turning": _num(self.total_turning),
            "min_distance": _num(self.min_distance),
            "min_distance_point": _num(self.min_distance_point),
            "timing_s": {k: float(v) for k, v in self.timing_s.items()},
            "smoothing": self.smoothing,
            "details": _jsonable(self.details),
            "scenario": self.scenario.to_dict(),
        }


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return _num(x)
    if isinstance(x, float):
        return _num(x)
    return x
