"""The planner's options: one frozen value, validated once, documented field by field."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from retrieval.errors import ValidationError

__all__ = ["PlannerOptions", "MAX_REPAIRS", "ROADMAP_ATTEMPTS", "DEG_HALF"]

DEG_HALF = float(np.deg2rad(0.5))
MAX_REPAIRS = 40  # route attempts of one roadmap query (search, orient, smooth, validate)
ROADMAP_ATTEMPTS = 4


def _is_number(v):
    return not isinstance(v, bool) and isinstance(v, (int, float, np.integer, np.floating))


@dataclass(frozen=True)
class PlannerOptions:
    """Options of :func:`retrieval.planning.plan` and :func:`~retrieval.planning.build_roadmap`.

    Attributes
    ----------
    growth : {"exact", "paper"}
        Obstacle growth by the robot's shortest semi-axis: the exact offset or the paper's
        ``a + r`` superellipse.
    safety_margin : float
        Body clearance (metres) the plan should keep; relaxed where the start or goal itself is
        closer.
    smoothing : bool
        DMP smoothing with checked fallbacks.
    shortcut : bool
        Shortcut the roadmap route where the centre line keeps its clearance.
    clearance_floor : float or None
        Centre-line clearance the shortcuts keep (default: the route's own).
    cluster_cells : {"obstacle", "cluster"}
        Voronoi cells per obstacle, or per cluster of overlapping grown obstacles (the paper).
    max_step : float or None
        Translation resolution of the final exact validation (metres); None: a tenth of the
        robot's shortest semi-axis (resolved by :meth:`resolved` for a scenario).
    max_angle : float
        Rotation resolution of the final validation (radians).
    time_limit : float or None
        Seconds per query (and build); a ``time_limit`` failure when exceeded.
    roadmap_attempts : int or None
        Route attempts of the roadmap stage (each: search, orientation, smoothing and
        validation; the edges that failed are hidden before the next); past them the complete
        stage takes over, or without escalation the query fails. None: 4 with escalation (of
        the roadmap's successes on the corpus, 145 of 150 took at most 2 and all at most 4; at
        2 the hard 2D median fell by ~10% but a corpus tunnel's roadmap then failed on its
        attempts rather than on a disconnected graph, which the bridges stage needs), every
        repair (40) without.
    escalate : bool
        Hand roadmap failures to the complete stage.
    route_clearance : float
        In [0, 1]: fraction of the best bottleneck clearance every route edge keeps (1: the
        widest route; 0: the paper's shortest route).
    tighten : bool
        Pull the validated path tight without lowering its body clearance.
    """

    growth: str = "exact"
    safety_margin: float = 0.0
    smoothing: bool = True
    shortcut: bool = True
    clearance_floor: float | None = None
    cluster_cells: str = "obstacle"
    max_step: float | None = None
    max_angle: float = DEG_HALF
    time_limit: float | None = None
    roadmap_attempts: int | None = None
    escalate: bool = True
    route_clearance: float = 1.0
    tighten: bool = True

    def __post_init__(self):
        for name in ("escalate", "tighten", "smoothing", "shortcut"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValidationError(name, getattr(self, name), "expected True or False")
        if self.growth not in ("exact", "paper"):
            raise ValidationError("growth", self.growth, "expected 'exact' or 'paper'")
        if self.cluster_cells not in ("obstacle", "cluster"):
            raise ValidationError(
                "cluster_cells", self.cluster_cells, "expected 'obstacle' or 'cluster'"
            )
        r = self.route_clearance
        if not _is_number(r) or not 0.0 <= r <= 1.0:
            raise ValidationError("route_clearance", r, "expected a number in [0, 1]")
        for name, allow_none in (("safety_margin", False), ("clearance_floor", True)):
            v = getattr(self, name)
            if v is None and allow_none:
                continue
            if not _is_number(v) or not np.isfinite(v) or v < 0:
                raise ValidationError(name, v, "expected a finite number >= 0 (metres)")
        for name in ("max_step", "max_angle"):
            v = getattr(self, name)
            if v is None and name == "max_step":
                continue
            if not _is_number(v) or not np.isfinite(v) or v <= 0:
                raise ValidationError(name, v, "expected a finite number > 0")
        t = self.time_limit
        if t is not None and (not _is_number(t) or not t > 0):
            raise ValidationError("time_limit", t, "expected None or seconds > 0")
        a = self.roadmap_attempts
        if a is not None and (
            not isinstance(a, (int, np.integer)) or isinstance(a, bool) or not 1 <= a <= MAX_REPAIRS
        ):
            raise ValidationError(
                "roadmap_attempts", a, f"expected None or an integer in [1, {MAX_REPAIRS}]"
            )
        for name in ("safety_margin", "max_angle", "route_clearance"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("escalate", "tighten", "smoothing", "shortcut"):
            object.__setattr__(self, name, bool(getattr(self, name)))
        if a is not None:
            object.__setattr__(self, "roadmap_attempts", int(a))
        if self.max_step is not None:
            object.__setattr__(self, "max_step", float(self.max_step))

    @property
    def attempts_cap(self):
        """The route attempts of one roadmap query (``roadmap_attempts`` resolved)."""
        if self.roadmap_attempts is not None:
            return self.roadmap_attempts
        return ROADMAP_ATTEMPTS if self.escalate else MAX_REPAIRS

    def resolved(self, scenario):
        """These options with the scenario-dependent defaults filled in (``max_step``)."""
        if self.max_step is not None:
            return self
        # 1 mm for the paper's 10 mm-minor-axis object, the same relative resolution elsewhere.
        return replace(self, max_step=float(min(scenario.robot.axes)) / 10.0)
