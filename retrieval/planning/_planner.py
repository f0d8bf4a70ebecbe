"""The SQ-Voronoi planner: roadmap construction once, queries many times.

Stages (timed separately): ``robot`` (axes), ``growth``, ``sampling`` (clearance field),
``cluster`` (Alg. 1), ``cells`` (Alg. 2), ``graph`` (edges, joins, clearances), then per query
``endpoints`` (start/goal checks), ``connect``, ``search`` (A*, with lazy repair of edges whose
body check fails), ``orient``, ``shortcut``, ``smooth`` and ``validate`` (exact ``check_path``).
"""

from __future__ import annotations

import os
import time
from dataclasses import fields, replace

import networkx as nx
import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.errors import PlanningFailure, ValidationError
from retrieval.planning._connect import _ConnectMixin
from retrieval.planning._diagram import (
    VoronoiDiagram,
    cluster,
    grow_obstacles,
    voronoi_cells,
)
from retrieval.planning._escalation import escalate as _escalate
from retrieval.planning._field import ClearanceField
from retrieval.planning._graph import build_graph
from retrieval.planning._options import MAX_REPAIRS, PlannerOptions
from retrieval.planning._pathing import _PathMixin
from retrieval.planning._plan import PLANNER_NAME, Plan
from retrieval.planning._robot import robot_model
from retrieval.planning._route import bottleneck_clearance, link_clearance
from retrieval.planning._tighten import tighten_path
from retrieval.planning._util import _TimeUp, check_time
from retrieval.scenario import Scenario, load_scenario
from retrieval.validation import body_clearances, check_path, path_metrics

__all__ = ["plan", "build_roadmap", "Roadmap"]

_MARGIN_RETRIES = 3  # stricter re-runs before a path inside the safety margin is accepted
# Roadmap failures that the complete stage takes over (the others are proven or user limits).
_ESCALATE = ("no_path", "validation_failed")
# Options a query may override (the others shape the built roadmap).
_QUERY_OPTIONS = ("escalate", "smoothing", "shortcut", "tighten", "roadmap_attempts")


class _AttemptsSpent(Exception):
    """The roadmap stage used its route attempts without a validated path."""


class Roadmap(_ConnectMixin, _PathMixin):
    """A built SQ-Voronoi roadmap for one set of obstacles and one robot shape.

    Build with :func:`build_roadmap`; :meth:`query` answers start/goal pairs without rebuilding
    (a query attaches its endpoints to the graph and detaches them when it returns; repairs
    only hide edges for that query). Queries keep scratch state on the instance and modify
    the graph while they run, so one roadmap serves one thread at a time.
    """

    def __init__(self, scenario, options, timing):
        self.scenario = scenario
        self.options = options
        self.build_timing = timing

    # -- construction ----------------------------------------------------------------------
    def _build(self, deadline):
        scn, o = self.scenario, self.options
        t = self.build_timing
        tic = time.perf_counter()
        self.robot = robot_model(scn.robot)
        t["robot"] = time.perf_counter() - tic
        tic = time.perf_counter()
        r = self.robot.r_min
        self.cores, self.radius = grow_obstacles(scn.obstacles, r, o.safety_margin, o.growth)
        self.wall_radius = r + o.safety_margin
        t["growth"] = time.perf_counter() - tic
        tic = time.perf_counter()
        self.diag = float(np.linalg.norm(scn.upper - scn.lower))
        spacing = r / (3.0 if scn.dim == 2 else 1.0)
        spacing = max(spacing, 2e-4 * self.diag)
        # Clearances far above the robot's size never decide anything: cap the queries.
        cap = self.radius + max(8.0 * r, 2.0 * (o.clearance_floor or 0.0))
        self.field = ClearanceField(
            self.cores, self.radius, scn.lower, scn.upper, self.wall_radius, spacing, cap
        )
        if o.growth == "exact":
            self.body_field = self.field
        else:
            self.body_field = ClearanceField(scn.obstacles, 0.0, scn.lower, scn.upper, 0.0, spacing)
        t["sampling"] = time.perf_counter() - tic
        check_time(deadline)
        tic = time.perf_counter()
        self.clusters, pair_data = cluster(self.cores, self.radius)
        t["cluster"] = time.perf_counter() - tic
        check_time(deadline)
        tic = time.perf_counter()
        self.groups, self.planes, self.cells = voronoi_cells(
            self.cores,
            self.radius,
            self.clusters,
            pair_data,
            scn.lower,
            scn.upper,
            o.cluster_cells,
            wall_radius=self.wall_radius,
        )
        t["cells"] = time.perf_counter() - tic
        check_time(deadline)
        tic = time.perf_counter()
        self.G, self.G_free, self.nodes, self.h = build_graph(
            self.cells, self.planes, self.field, r, scn.lower, scn.upper
        )
        self._free_nodes = np.array(
            [n for n in range(len(self.nodes)) if self.G_free.degree(n) > 0], int
        )
        self.step = max(r / 2.0, 1e-4 * self.diag)
        # Internal body checks: the body's tip moves at most about one step per check.
        self.ang_step = min(self.step / self.robot.r_max, np.deg2rad(6.0))
        t["graph"] = time.perf_counter() - tic

    def diagram(self, raw_path=None):
        return VoronoiDiagram(
            dim=self.scenario.dim,
            growth=self.options.growth,
            radius=self.radius,
            grown=tuple(self.cores),
            clusters=[list(c) for c in self.clusters],
            hyperplanes=list(self.planes),
            cells=list(self.cells),
            graph=self.G,
            raw_path=raw_path,
            h=self.h,
            meta={"groups": self.groups, "nodes": self.nodes, "free_graph": self.G_free},
        )

    # -- helpers ---------------------------------------------------------------------------
    def _rot(self, q_or_theta):
        if self.scenario.dim == 2:
            return float(q_or_theta)
        return Rotation.from_quat(q_or_theta).as_matrix()

    def query(self, start, goal, *, time_limit=None, **overrides):
        """Plan from ``start`` to ``goal`` on this roadmap (pose rows as in the scenario).

        ``overrides``: query-time options for this query only (``escalate``, ``smoothing``,
        ``shortcut``, ``tighten``, ``roadmap_attempts``; see :class:`PlannerOptions`).
        """
        bad = set(overrides) - set(_QUERY_OPTIONS)
        if bad:
            k = sorted(bad)[0]
            raise ValidationError(k, overrides[k], f"not a query-time option: {_QUERY_OPTIONS}")
        if not overrides:
            return self._query_timed(start, goal, time_limit)
        built = self.options
        self.options = replace(built, **overrides)
        try:
            return self._query_timed(start, goal, time_limit)
        finally:
            self.options = built

    def _query_timed(self, start, goal, time_limit):
        t0 = time.perf_counter()
        tl = self.options.time_limit if time_limit is None else time_limit
        deadline = None if tl is None else t0 + tl
        scn = self.scenario.replace(start=tuple(np.ravel(start)), goal=tuple(np.ravel(goal)))
        timing = dict(self.build_timing)
        try:
            first = self._query(scn, timing, t0, deadline)
        except _TimeUp:
            return self._fail(scn, timing, t0, "time_limit", "the time limit was reached")
        except _AttemptsSpent:
            # The roadmap's repairs are not converging: hand over to the complete stage.
            first = self._fail(
                scn,
                timing,
                t0,
                "no_path",
                f"no validated roadmap path in {self.options.attempts_cap} route attempts",
            )
        if first.ok or first.reason not in _ESCALATE or not self.options.escalate:
            return first
        return _escalate(self, scn, timing, t0, deadline, first)

    def _fail(self, scn, timing, t0, reason, message, raw=None, details=None, check=None):
        timing["total"] = timing.get("build_total", 0.0) + time.perf_counter() - t0
        empty = np.zeros((0, 3 if scn.dim == 2 else 7))
        return Plan(
            status="failure",
            reason=reason,
            message=message,
            planner=PLANNER_NAME,
            poses=empty,
            raw_poses=empty if raw is None else raw,
            arc_length=float("nan"),
            total_turning=float("nan"),
            min_distance=float("nan"),
            min_distance_point=float("nan"),
            timing_s=timing,
            diagram=self.diagram(getattr(self, "_last_W", None)),
            smoothing="off",
            check=check,
            scenario=scn,
            details=details or {},
        )

    def _query(self, scn, timing, t0, deadline):
        dim = scn.dim
        # The inner body-check loops (orientation, repairs) poll this so the limit holds there.
        self._deadline = deadline
        self._pair_cache = {}
        self._last_W = None
        tic = time.perf_counter()
        bad = self._endpoint_checks(scn)
        timing["endpoints"] = time.perf_counter() - tic
        if bad:
            return self._fail(scn, timing, t0, *bad)
        sp, gp = scn.start_position, scn.goal_position
        start_rot = self._rot(scn.start[2] if dim == 2 else scn.start[3:])
        go = scn.goal_orientation
        goal_rot = None if go is None else self._rot(go if dim == 2 else np.asarray(go))

        tic = time.perf_counter()
        c_end, _ = self.field.point_clearance(np.stack([sp, gp]))
        clear_min = min(0.0, float(c_end.min())) - 1e-12 * self.diag
        # The endpoints are attached to the roadmap's own graph for this query and detached
        # afterwards (copying a large graph cost more than the whole search); repairs hide
        # edges instead of removing them. Detaching restores every adjacency order, so later
        # queries see the graph as built.
        H = self.G_free
        (s_links, g_links), direct = self._links_many(H, [sp, gp], gp, clear_min)
        pos = {"s": sp, "g": gp}
        try:
            self._attach(H, "s", sp, s_links, pos)
            self._attach(H, "g", gp, g_links, pos)
            if direct is not None:
                H.add_edge(
                    "s", "g", weight=float(np.linalg.norm(gp - sp)), clearance=direct, planes=()
                )
            timing["connect"] = time.perf_counter() - tic
            ends = {"s": float(c_end[0]), "g": float(c_end[1])}
            return self._search(scn, timing, t0, deadline, H, pos, start_rot, goal_rot, ends)
        finally:
            H.remove_nodes_from(list(pos))

    def _search(self, scn, timing, t0, deadline, H, pos, start_rot, goal_rot, ends):
        """Search, realize, smooth and validate on ``H`` (the graph with the endpoints);
        ``ends``: the clearance of the start ("s") and goal ("g") positions."""
        hidden = set()

        def hide(a, b):
            if H.has_edge(a, b):
                hidden.update({(a, b), (b, a)})

        # Widest route first, then the shortest among routes at least that wide (see
        # _route.py); the threshold is recomputed as repairs hide edges.
        thr = [-np.inf]

        def weight(a, b, data):
            if (a, b) in hidden or link_clearance(a, b, data["clearance"], ends) < thr[0]:
                return None
            return data.get("weight", 1)

        def xy(n):
            return pos[n] if n in pos else self.nodes[n]

        def heur(a, b):
            return float(np.linalg.norm(xy(a) - xy(b)))

        timing["search"] = timing["orient"] = 0.0
        timing["shortcut"] = timing["smooth"] = timing["validate"] = 0.0
        tol = 0.0
        last_raw = None
        last_check = None
        margin_tries = 0
        floor = None
        for _attempt in range(MAX_REPAIRS):
            check_time(deadline)
            self._attempts = _attempt + 1
            if _attempt == self.options.attempts_cap < MAX_REPAIRS:
                raise _AttemptsSpent
            tic = time.perf_counter()
            if "s" not in H or "g" not in H:
                path = None
            else:
                lam = self.options.route_clearance
                thr[0] = lam * bottleneck_clearance(H, hidden, ends) if lam > 0 else -np.inf
                try:
                    path = nx.astar_path(H, "s", "g", heuristic=heur, weight=weight)
                except nx.NetworkXNoPath:
                    path = None
            timing["search"] += time.perf_counter() - tic
            if path is None:
                break
            tic = time.perf_counter()
            W = np.array([xy(n) for n in path])
            keys = list(zip(path[:-1], path[1:], strict=True))
            normals = self._normals(H, W, keys)
            seg_clear = np.array([H.edges[a, b]["clearance"] for a, b in keys])
            rows, fails, label = self._realize_shortcut(
                W, normals, seg_clear, start_rot, goal_rot, tol, timing
            )
            timing["orient"] += time.perf_counter() - tic - timing.pop("_sc", 0.0)
            if rows is None and self.options.smoothing:
                # Turns the roadmap path cannot make at its corners may still be made along a
                # smooth curve: give the DMP a chance before dropping the edges.
                rows = self._rescue(tol, timing)
                label = "raw-turns-failed"
            if rows is None:
                for s in fails:
                    hide(*keys[s])
                continue
            last_raw = rows
            raw_W = W
            self._last_W = W
            shortcut_used = label == "shortcut"
            if label == "raw-turns-failed":
                candidates = [("dmp-rescue", rows)]
            else:
                candidates = self._refine(rows, label, tol, timing, deadline)
            tic = time.perf_counter()
            if floor is None:
                floor = self._margin_floor(scn)  # the same for every attempt
            fallback = None
            smoothed = None  # a passing smoothed candidate, kept only if the base is not wider
            for i_cand, (label, cand) in enumerate(candidates):
                chk = check_path(
                    scn,
                    cand,
                    max_step=self.options.max_step,
                    max_angle=self.options.max_angle,
                )
                last_check = chk
                is_base = i_cand == len(candidates) - 1
                if chk.ok and chk.min_body_clearance >= floor - chk.certified_tol:
                    if not is_base and smoothed is None:
                        smoothed = (label, cand, chk)
                        continue
                    if smoothed is not None and (
                        smoothed[2].min_body_clearance >= chk.min_body_clearance - chk.certified_tol
                    ):
                        label, cand, chk = smoothed
                    if shortcut_used:
                        wider = self._wider_raw(scn, W, normals, start_rot, goal_rot, tol, chk)
                        if wider is not None:
                            label, cand, chk = wider
                    timing["validate"] += time.perf_counter() - tic
                    return self._success(scn, timing, t0, cand, rows, label, chk)
                if chk.ok and fallback is None:
                    fallback = (label, cand, chk)
            if smoothed is not None:
                # Smoothing passed and the base did not: the smoothed path is the better one.
                timing["validate"] += time.perf_counter() - tic
                label, cand, chk = smoothed
                return self._success(scn, timing, t0, cand, rows, label, chk)
            if fallback is not None:
                margin_tries += 1
            if fallback is not None and (
                margin_tries > _MARGIN_RETRIES or _attempt == MAX_REPAIRS - 1
            ):
                # Collision-free but inside the requested margin, and nothing better was found.
                timing["validate"] += time.perf_counter() - tic
                label, cand, chk = fallback
                return self._success(scn, timing, t0, cand, rows, label + ", inside margin", chk)
            timing["validate"] += time.perf_counter() - tic
            if fallback is not None:
                # Smoothing or a fallback cut into the safety margin: keep the raw path's edges
                # and try the next candidate set rather than accept it.
                tol += 0.05 * self.robot.r_min
                continue
            # Even the raw path failed the exact check: the internal estimate missed a contact.
            seg = self._exact_failure_segment(rows, raw_W, chk)
            tol += 0.05 * self.robot.r_min
            if seg is not None:
                hide(*keys[seg])
        if last_raw is not None:
            return self._fail(
                scn,
                timing,
                t0,
                "validation_failed",
                "roadmap paths were found but none passed the exact path check",
                raw=last_raw,
                check=last_check,
            )
        # Structured for the complete stage: a disconnected roadmap misses topology (a hole
        # through merged cells), which the bridges stage looks for.
        return self._fail(
            scn,
            timing,
            t0,
            "no_path",
            "start and goal are not connected on the roadmap",
            details={"roadmap": "disconnected"},
        )

    def _wider_raw(self, scn, W, normals, start_rot, goal_rot, tol, chk):
        """The route without shortcuts, when its exact body clearance is higher than ``chk``'s
        (shortcuts are chosen on the centre line's clearance; a body turned along a shortcut
        can come closer than along the route): ``(label, rows, check)`` or None."""
        rows, _ = self._realize(W, normals, start_rot, goal_rot, tol)
        if rows is None:
            return None
        o = self.options
        raw = check_path(scn, rows, max_step=o.max_step, max_angle=o.max_angle)
        if raw.ok and raw.min_body_clearance > chk.min_body_clearance + chk.certified_tol:
            return "raw (shortcuts lowered the clearance)", rows, raw
        return None

    def _tightened(self, scn, poses, chk):
        """``(poses, check, info)`` of the path pulled tight, where that is shorter and its
        exact body clearance is not lower; ``(poses, chk, None)`` otherwise."""
        tight, info = tighten_path(
            scn,
            poses,
            chk.min_body_clearance,
            self._deadline,
            wall_floor=self.options.safety_margin,
        )
        dim = scn.dim
        before = path_metrics(poses, dim)["arc_length"]
        after = path_metrics(tight, dim)["arc_length"]
        if after >= before:
            return poses, chk, None
        o = self.options
        new = check_path(scn, tight, max_step=o.max_step, max_angle=o.max_angle)
        if new.ok and new.min_body_clearance >= chk.min_body_clearance - chk.certified_tol:
            return tight, new, {"arc_before": before, "arc_after": after, **info}
        return poses, chk, None

    def _margin_floor(self, scn):
        """Body clearance a plan must keep: the safety margin, or less where the start or the
        goal pose itself is closer than that to an obstacle (no path can do better there)."""
        margin = self.options.safety_margin
        if margin <= 0 or not scn.obstacles:
            return 0.0
        ends = [np.asarray(scn.start, float)]
        if scn.goal_orientation is not None:
            ends.append(np.asarray(scn.goal, float))
        end_clear = body_clearances(scn.robot, scn.obstacles, np.array(ends), scn.dim).min()
        return float(min(margin, end_clear))

    def _success(self, scn, timing, t0, poses, raw, label, chk):
        tight = None
        if self.options.tighten:
            tic = time.perf_counter()
            poses, chk, tight = self._tightened(scn, poses, chk)
            timing["tighten"] = time.perf_counter() - tic
        m = path_metrics(poses, scn.dim)
        timing["total"] = timing.get("build_total", 0.0) + time.perf_counter() - t0
        return Plan(
            status="success",
            reason=None,
            message=f"validated path of {len(poses)} poses, smoothing: {label}",
            planner=PLANNER_NAME,
            poses=poses,
            raw_poses=raw,
            arc_length=m["arc_length"],
            total_turning=m["total_turning"],
            min_distance=chk.min_body_clearance,
            min_distance_point=chk.min_point_clearance,
            timing_s=timing,
            diagram=self.diagram(getattr(self, "_last_W", None)),
            smoothing=label if self.options.smoothing or label != "raw" else "off",
            check=chk,
            scenario=scn,
            details={
                "stage": "roadmap",
                "attempts": getattr(self, "_attempts", 1),
                "tightened": tight,
            },
        )

    # -- failure diagnosis -----------------------------------------------------------------


def _load(scenario):
    if not isinstance(scenario, (Scenario, dict, str, os.PathLike)):
        raise ValidationError(
            "scenario", type(scenario).__name__, "expected a Scenario, a mapping, a path or a name"
        )
    return load_scenario(scenario)


def _resolve_options(scenario, options, overrides):
    """One validated :class:`PlannerOptions` from ``options`` and keyword overrides."""
    if options is None:
        options = PlannerOptions()
    elif not isinstance(options, PlannerOptions):
        raise ValidationError("options", type(options).__name__, "expected PlannerOptions")
    valid = tuple(f.name for f in fields(PlannerOptions))
    for k in overrides:
        if k not in valid:
            raise ValidationError(k, overrides[k], f"unknown planner option; valid: {valid}")
    return (replace(options, **overrides) if overrides else options).resolved(scenario)


def build_roadmap(scenario, options=None, **overrides):
    """Build the SQ-Voronoi roadmap of a scenario (its obstacles and robot shape).

    Options as for :func:`plan`. Raises ``ValidationError`` for malformed options. A time
    limit hit during the build raises ``PlanningFailure("time_limit", ...)``.
    """
    scenario = _load(scenario)
    opts = _resolve_options(scenario, options, overrides)
    t0 = time.perf_counter()
    deadline = None if opts.time_limit is None else t0 + opts.time_limit
    rm = Roadmap(scenario, opts, {})
    try:
        rm._build(deadline)
    except _TimeUp:
        raise PlanningFailure("time_limit", "the time limit was reached while building") from None
    rm.build_timing["build_total"] = time.perf_counter() - t0
    return rm


def plan(scenario, options=None, **overrides):
    """Plan an SE(2)/SE(3) path for the scenario's robot SQ with the SQ-Voronoi method.

    Parameters
    ----------
    scenario : Scenario, dict, path or built-in name
    options : PlannerOptions, optional
        Every option in one value (default ``PlannerOptions()``; its fields are documented
        there: ``growth``, ``safety_margin``, ``smoothing``, ``shortcut``,
        ``clearance_floor``, ``cluster_cells``, ``max_step``, ``max_angle``, ``time_limit``,
        ``roadmap_attempts``, ``escalate``, ``route_clearance``, ``tighten``).
    **overrides
        Any of those fields by keyword, e.g. ``plan(scn, safety_margin=0.01, escalate=False)``;
        an unknown name is a ``ValidationError`` listing the valid ones.

    Returns
    -------
    Plan
        Never raises for planning failures; ``status == "failure"`` with a ``reason`` code.
    """
    t0 = time.perf_counter()
    scenario = _load(scenario)
    opts = _resolve_options(scenario, options, overrides)
    try:
        rm = build_roadmap(scenario, opts)
    except PlanningFailure as e:
        empty = np.zeros((0, 3 if scenario.dim == 2 else 7))
        nan = float("nan")
        return Plan(
            status="failure",
            reason=e.reason,
            message=str(e),
            planner=PLANNER_NAME,
            poses=empty,
            raw_poses=empty,
            arc_length=nan,
            total_turning=nan,
            min_distance=nan,
            min_distance_point=nan,
            timing_s={"total": time.perf_counter() - t0},
            diagram=None,
            smoothing="off",
            check=None,
            scenario=scenario,
        )
    tl = opts.time_limit
    remaining = None if tl is None else max(1e-6, tl - (time.perf_counter() - t0))
    return rm.query(scenario.start, scenario.goal, time_limit=remaining)
