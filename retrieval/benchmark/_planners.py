"""Planner adapters: ``fn(scenario, *, time_limit=10.0, seed=0, **options) -> PlannerResult``."""

from __future__ import annotations

import time

import numpy as np

from retrieval.benchmark._astar import plan_astar
from retrieval.benchmark._ga import plan_ga
from retrieval.planning import plan
from retrieval.planning._collision import resolution, sphere_robot
from retrieval.planning._ompl import plan_ompl
from retrieval.planning._result import PlannerResult

__all__ = ["sq_voronoi", "astar", "rrtstar", "rrtconnect", "bitstar", "ga", "sphere"]


def sq_voronoi(
    scenario, *, time_limit=10.0, seed=0, growth="exact", smoothing=True, shortcut=True, **options
):
    """This project's planner (``retrieval.planning.plan``), validated at the benchmark step.

    ``seed`` is unused: the method is deterministic.
    """
    step, angle = resolution(scenario)
    t0 = time.perf_counter()
    p = plan(
        scenario,
        growth=growth,
        smoothing=smoothing,
        shortcut=shortcut,
        max_step=step,
        max_angle=angle,
        time_limit=time_limit,
        **options,
    )
    elapsed = time.perf_counter() - t0
    info = {
        "growth": growth,
        "smoothing": p.smoothing,
        "timing_s": {k: float(v) for k, v in p.timing_s.items()},
    }
    if p.message:
        info["message"] = p.message
    poses = np.asarray(p.poses, float) if p.ok and len(p.poses) else None
    return PlannerResult("success" if p.ok else "failure", p.reason, poses, elapsed, info)


def astar(scenario, *, time_limit=10.0, seed=0, **options):
    """A* on the SE(2) / (x, y, z) x orientations lattice (see ``_astar``)."""
    return plan_astar(scenario, time_limit=time_limit, seed=seed, **options)


def _ompl(name):
    def fn(scenario, *, time_limit=10.0, seed=0, **options):
        return plan_ompl(scenario, planner=name, time_limit=time_limit, seed=seed, **options)

    fn.__name__ = name
    fn.__doc__ = f"OMPL {name} on SE(2)/SE(3) with the exact body checker (see ``_ompl``)."
    return fn


rrtstar = _ompl("rrtstar")
rrtconnect = _ompl("rrtconnect")
bitstar = _ompl("bitstar")


def ga(scenario, *, time_limit=10.0, seed=0, **options):
    """Genetic algorithm over via-poses with pygad (see ``_ga``)."""
    return plan_ga(scenario, time_limit=time_limit, seed=seed, **options)


def sphere(scenario, *, time_limit=10.0, seed=0, base="astar", **options):
    """The circumscribed disk / sphere simplification (GCOPTER-like), planned on R^2 / R^3.

    The robot keeps its start orientation; the sphere contains it in every orientation, so a
    sphere path is a body path. ``base="astar"`` (default) searches a grid exhaustively, so a
    failure means no grid path exists for the sphere; ``base="rrtconnect"`` uses OMPL.
    """
    body = sphere_robot(scenario.robot)
    if base == "astar":
        r = plan_astar(scenario, time_limit=time_limit, seed=seed, robot=body, **options)
    else:
        r = plan_ompl(
            scenario, planner=base, time_limit=time_limit, seed=seed, robot=body, **options
        )
    info = dict(r.info, sphere_radius_m=float(body.axes[0]), base=base)
    reason = r.reason
    where = {
        "no_path": "passage",
        "no_start_connection": "start",
        "no_goal_connection": "goal",
        "invalid_start": "start",
        "timeout": None,
    }
    if reason in where and where[reason] is not None:
        # The disk / ball itself has no room: the simplification's failure mode.
        info["does_not_fit_at"] = where[reason]
        reason = "sphere_does_not_fit"
    return PlannerResult(r.status, reason, r.poses, r.time_s, info)
