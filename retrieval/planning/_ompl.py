"""OMPL baselines (``ompl`` 2.x nanobind bindings): RRT*, RRT-Connect, BIT* on SE(2)/SE(3).

State validity and motion validation both go through :class:`BodyChecker` (exact robot body,
certified pre-test). Motions are validated by a Python ``MotionValidator`` at the scenario's
validation resolution (:func:`resolution`: by default 1 mm and 0.5 deg between checked poses,
the shared path check's own step), so what OMPL accepts is what the metrics re-check.

Anytime planners (RRT*, BIT*) run in two phases: until the first solution (the objective's cost
threshold is set to infinity, so any solution satisfies it), then on the same tree until the time
limit in chunks, snapshotting the best path after each chunk. The nanobind bindings do not accept
a Python intermediate-solution callback, hence the chunks. ``time_s`` is the wall time of the whole
run; ``info["first_solution_s"]`` the time of the first solution; with ``target_clearance``
given, ``info["time_to_target_clearance_s"]`` is the first snapshot whose validated min body
clearance reaches it (None when none does).

OMPL seeds its generators once per process (``RNG.setSeed``); runs after the first are not
bit-reproducible, as with any time-limited sampling planner.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.planning._collision import BodyChecker, resolution, unwrap_headings
from retrieval.planning._result import PlannerResult
from retrieval.validation import check_path

__all__ = ["plan_ompl", "OMPL_PLANNERS"]

OMPL_PLANNERS = {"rrtstar": "RRTstar", "rrtconnect": "RRTConnect", "bitstar": "BITstar"}
_ANYTIME = {"rrtstar", "bitstar"}
_seeded = False


def _quiet():
    from ompl import util as ou  # deferred: only the sampling stage needs OMPL (light roots)

    ou.setLogLevel(ou.LOG_ERROR)


def _space(scenario, point_robot):
    from ompl import base as ob  # deferred (see _quiet)

    d = scenario.dim
    if point_robot:
        space = ob.RealVectorStateSpace(d)
    else:
        space = ob.SE2StateSpace() if d == 2 else ob.SE3StateSpace()
    b = ob.RealVectorBounds(d)
    for k in range(d):
        b.setLow(k, float(scenario.lower[k]))
        b.setHigh(k, float(scenario.upper[k]))
    space.setBounds(b)
    return space


class _Conv:
    """Pose rows <-> OMPL states."""

    def __init__(self, dim, point_robot, fixed_rot):
        self.dim, self.point, self.fixed = dim, point_robot, np.asarray(fixed_rot, float)

    def to_row(self, s):
        d = self.dim
        if self.point:
            return np.concatenate([[s[k] for k in range(d)], self.fixed])
        if d == 2:
            return np.array([s.getX(), s.getY(), s.getYaw()])
        r = s.rotation()
        return np.array([s.getX(), s.getY(), s.getZ(), r.x, r.y, r.z, r.w])

    def set(self, s, row):
        d = self.dim
        if self.point:
            for k in range(d):
                s[k] = float(row[k])
        elif d == 2:
            s.setX(float(row[0]))
            s.setY(float(row[1]))
            # OMPL's SO(2) assumes [-pi, pi): an unwrapped yaw breaks its distance (a goal 2 pi
            # off was once "reached" at the wrong place).
            yaw = (row[2] + np.pi) % (2 * np.pi) - np.pi
            # A heading a few ulps below -pi wraps to +pi, outside [-pi, pi): OMPL then
            # rejects the start ("start tree could not be initialized").
            s.setYaw(float(yaw - 2 * np.pi if yaw >= np.pi else yaw))
        else:
            s.setXYZ(float(row[0]), float(row[1]), float(row[2]))
            q = np.asarray(row[3:7], float)
            q = q / np.linalg.norm(q)
            r = s.rotation()
            r.x, r.y, r.z, r.w = (float(v) for v in q)


def goal_rows(scenario, checker, n_free=16):
    """Goal poses: the fixed goal, or (orientation free) candidate headings / yaws that are free."""
    d = scenario.dim
    g = np.asarray(scenario.goal, float)
    if scenario.goal_orientation is not None:
        return g[None]
    if d == 2:
        th = np.linspace(-np.pi, np.pi, n_free, endpoint=False)
        rows = np.column_stack([np.tile(g[:2], (n_free, 1)), th])
    else:
        yaw = np.linspace(-np.pi, np.pi, n_free, endpoint=False)
        q0 = Rotation.from_quat(np.asarray(scenario.start[3:], float))
        q = (Rotation.from_euler("z", yaw[:, None]) * q0).as_quat()
        rows = np.column_stack([np.tile(g[:3], (n_free, 1)), q])
    ok = checker.valid(rows)
    return rows[ok] if ok.any() else rows[:1]


def _setup(scenario, checker, point_robot):
    from ompl import base as ob  # deferred (see _quiet)

    space = _space(scenario, point_robot)
    si = ob.SpaceInformation(space)
    conv = _Conv(scenario.dim, point_robot, scenario.start[scenario.dim :])

    class Validity(ob.StateValidityChecker):
        def isValid(self, state):  # noqa: N802 - OMPL's name
            return bool(checker.valid(conv.to_row(state)[None])[0])

    class Motion(ob.MotionValidator):
        def checkMotion(self, s1, s2, *last):  # noqa: N802
            a, b = conv.to_row(s1), conv.to_row(s2)
            if scenario.dim == 2 and not point_robot:
                b = unwrap_headings(np.stack([a, b]))[1]
            return checker.motion_valid(a, b)

    svc, mv = Validity(si), Motion(si)
    si.setStateValidityChecker(svc)
    si.setMotionValidator(mv)
    si.setStateValidityCheckingResolution(0.01)
    si.setup()
    return si, conv, (svc, mv)


def _path_rows(pdef, conv, dim, point_robot, goals=None, checker=None):
    path = pdef.getSolutionPath()
    rows = np.array([conv.to_row(path.getState(i)) for i in range(path.getStateCount())])
    if goals is not None and len(rows):
        # OMPL accepts a final state within the goal's threshold; end exactly on the nearest
        # goal pose when that last hop is free (the shared check wants the goal to 1e-6).
        gap = np.linalg.norm(goals[:, :dim] - rows[-1, :dim], axis=1)
        g = goals[int(np.argmin(gap))].copy()
        if np.min(gap) > 1e-9:
            if dim == 2 and not point_robot:
                g[2] = rows[-1, 2] + (g[2] - rows[-1, 2] + np.pi) % (2 * np.pi) - np.pi
            if checker.motion_valid(rows[-1], g):
                rows = np.vstack([rows, g])
    if dim == 2 and not point_robot:
        rows = unwrap_headings(rows)
    return rows


def plan_ompl(
    scenario,
    *,
    planner="rrtstar",
    time_limit=10.0,
    seed=0,
    robot=None,
    margin=None,
    target_clearance=None,
    range=None,  # noqa: A002 - OMPL's parameter name
    snapshots=8,
):
    """Plan with one OMPL planner; see the module docstring.

    Parameters
    ----------
    scenario : Scenario
    planner : {"rrtstar", "rrtconnect", "bitstar"}
    time_limit : float
        Seconds for the whole run.
    robot : SQ, optional
        Plan for this body on R^d instead of the robot on SE(d) (the sphere baseline).
    margin : float, optional
        Clearance the checker demands; default half the validation step.
    target_clearance : float, optional
        Min body clearance to reach (sq-voronoi's in the same trial) for the time-to-clearance.
    """
    global _seeded
    # Deferred (see _quiet).
    from ompl import base as ob  # deferred (see _quiet)
    from ompl import geometric as og
    from ompl import util as ou

    _quiet()
    if not _seeded:
        ou.RNG.setSeed(int(seed) + 1)
        _seeded = True
    point_robot = robot is not None
    step, _ = resolution(scenario)
    checker = BodyChecker(scenario, margin=0.5 * step if margin is None else margin, robot=robot)
    t0 = time.perf_counter()
    si, conv, keep = _setup(scenario, checker, point_robot)
    start = np.asarray(scenario.start, float)
    info = {"planner": OMPL_PLANNERS[planner], "motion_step_m": step, "margin_m": checker.margin}
    if not checker.valid(start[None])[0]:
        return PlannerResult("failure", "invalid_start", None, time.perf_counter() - t0, info)
    goals = goal_rows(scenario, checker)
    pdef = ob.ProblemDefinition(si)
    s = si.allocState()
    conv.set(s, start)
    pdef.addStartState(s)
    gs = ob.GoalStates(si)
    for row in goals:
        g = si.allocState()
        conv.set(g, row)
        gs.addState(g)
    pdef.setGoal(gs)
    obj = ob.PathLengthOptimizationObjective(si)
    anytime = planner in _ANYTIME
    if anytime:
        obj.setCostThreshold(ob.Cost(math.inf))
    pdef.setOptimizationObjective(obj)
    p = getattr(og, OMPL_PLANNERS[planner])(si)
    if range is not None and hasattr(p, "setRange"):
        p.setRange(float(range))
    p.setProblemDefinition(pdef)
    p.setup()
    remaining = time_limit - (time.perf_counter() - t0)
    status = p.solve(max(remaining, 1e-3))
    t_first = time.perf_counter() - t0
    solved = pdef.hasExactSolution()
    info["checks"] = checker.n_checks
    if not solved:
        info["first_solution_s"] = None
        return PlannerResult("failure", "timeout", None, t_first, info | {"ompl": str(status)})
    info["first_solution_s"] = t_first
    rows = _path_rows(pdef, conv, scenario.dim, point_robot, goals, checker)
    snaps = [(t_first, rows)]
    if anytime:
        obj.setCostThreshold(ob.Cost(0.0))
        chunk = max((time_limit - t_first) / max(snapshots, 1), 0.05)
        while time.perf_counter() - t0 < time_limit - 1e-3:
            pdef.clearSolutionPaths()
            left = time_limit - (time.perf_counter() - t0)
            p.solve(max(min(chunk, left), 1e-3))
            if pdef.hasExactSolution():
                snaps.append(
                    (
                        time.perf_counter() - t0,
                        _path_rows(pdef, conv, scenario.dim, point_robot, goals, checker),
                    )
                )
        rows = snaps[-1][1]
    total = time.perf_counter() - t0
    info["checks"] = checker.n_checks
    info["n_snapshots"] = len(snaps)
    if target_clearance is not None and np.isfinite(target_clearance):
        st, ang = resolution(scenario)
        hit = None
        for t_s, r in snaps:
            chk = check_path(scenario, r, max_step=st, max_angle=ang)
            if chk.ok and chk.min_body_clearance >= target_clearance:
                hit = t_s
                break
        info["target_clearance_m"] = float(target_clearance)
        info["time_to_target_clearance_s"] = hit
    del keep
    return PlannerResult("success", None, rows, total, info)
