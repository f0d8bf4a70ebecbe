"""The value every planner adapter returns."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["PlannerResult"]


@dataclass(frozen=True)
class PlannerResult:
    """One planner run on one scenario.

    Attributes
    ----------
    status : str
        ``"success"`` or ``"failure"`` as the planner reports it (not trusted by the metrics).
    reason : str or None
        Stable failure code (e.g. ``"timeout"``, ``"no_path"``), None on success.
    poses : ndarray, shape (n, 3) or (n, 7), or None
        2D rows ``[x, y, theta]``, 3D rows ``[x, y, z, qx, qy, qz, qw]``.
    time_s : float
        Wall-clock planning time.
    info : dict
        Planner-specific numbers (first-solution time, lattice resolution, ...), JSON-safe.
    """

    status: str
    reason: str | None
    poses: np.ndarray | None
    time_s: float
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.status not in ("success", "failure"):
            raise ValueError(f"status={self.status!r}: expected 'success' or 'failure'")
        if self.poses is not None:
            object.__setattr__(self, "poses", np.asarray(self.poses, float))

    @property
    def ok(self):
        return self.status == "success"
