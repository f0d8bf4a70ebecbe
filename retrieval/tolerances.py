"""Named tolerances (as trimesh's ``tol``): each numerical slack of the checks, and why.

``from retrieval.tolerances import TOL`` then ``TOL.zero`` ... (upper case: ``tol`` is a common
local name in numerical code); the values are frozen. The lowest layer:
it imports nothing, so geometry, planner, robots and perception can all use it. Limits of the
scenario format (what the planner accepts) are not here but in :mod:`retrieval.scenario`.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Tolerances", "TOL"]


@dataclass(frozen=True)
class Tolerances:
    """The project's tolerances (lengths in metres, angles in radians)."""

    # A norm, divisor or step below this is zero (a guard, not an accuracy): a millionth of the
    # smallest semi-axis the scenario format admits (SEMI_AXIS_MIN = 1e-6 m).
    zero: float = 1e-12
    # Relative round-off slack: a bound padded by 1e-9 of its scale (about 1e7 float64 ulps)
    # stays on the safe side of round-off; a step shorter than 1e-9 of the spacing is no step.
    rel: float = 1e-9
    # Certified distances (GJK) are exact to this fraction of a pair's size: far below the
    # reported clearance accuracy, above the round-off OFFSET_RATIO_MAX allows (2.2e-9).
    gjk: float = 1e-8
    # A path's end within 1e-6 m (rad) of the scenario's start or goal is at it: JSON round trips
    # and quaternion products move poses by ~1e-15, a micrometre is the smallest semi-axis.
    pose: float = 1e-6
    # Two unit vectors whose cross product (or two attitudes whose relative rotation) is below
    # 1e-6 rad are parallel (the same): a fallback axis is taken, a duplicate attitude dropped.
    parallel: float = 1e-6
    # Reported minimum clearances are certified to this fraction of the robot's shortest
    # semi-axis: finer than any safety margin, and certification ends in a few refinements.
    clearance: float = 1e-3
    # The held object's enclosing body is scaled up by this (relative): between the 2048 boundary
    # samples it is checked at, the curve can bulge past the body by micrometres.
    enclose: float = 1e-4
    # The episode's "no other object moved" criterion: a displacement above 1 mm is reported as
    # a disturbance (what the episode report states).
    displacement: float = 1e-3


TOL = Tolerances()
