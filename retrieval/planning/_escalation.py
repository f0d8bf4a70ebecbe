"""The complete stage behind the roadmap: proofs and paths, one stage function per line.

When the SQ-Voronoi roadmap cannot connect start and goal, :func:`escalate` runs the stages of
:data:`STAGES` in order, each with the query's deadline, until one of them decides:

* ``quick_certificate``: the certificate of infeasibility with a small cell budget
  (:mod:`retrieval.planning._certificate`; milliseconds on a plainly closed passage);
* ``bridges`` (3D, where the roadmap is disconnected): straight crossings of the tightest
  gaps at a fitted attitude, joined to start and goal by roadmap sub-queries
  (:mod:`retrieval.planning._bridge`; tunnels through clusters of overlapping obstacles,
  which have no Voronoi edge);
* ``lattice``: the certified, resolution-complete C-space lattice
  (:mod:`retrieval.planning._lattice`);
* ``certificate``: the certificate with the remaining time (it gives up quickly where start
  and goal are joined by provably free cells);
* ``sampling``: OMPL's RRT-Connect on SE(2)/SE(3) with the certified body checker
  (:mod:`retrieval.planning._ompl`), probabilistically complete: the probability of missing an
  existing path with positive clearance decays exponentially with the time given (10 s when
  the query has no time limit).

In 3D the bridges (at most 5 s, only where the roadmap is disconnected: tunnels neither the
roadmap nor sampling enters) and a short sampling run go before the lattice: the attitude
lattice is coarse there, and sampling is fast on most scenes. A stage returns a
:class:`~retrieval.planning.Plan` when it decides (a validated path, or a certified failure)
and None to hand over. Adding a stage is one function and one entry in :data:`STAGES`. If no
stage decides, the failure is ``no_path`` (or ``time_limit``) with the bounds reached in its
message, never a cause.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

from retrieval.planning._bridge import chain_bridges, find_bridges
from retrieval.planning._certificate import infeasibility_certificate
from retrieval.planning._collision import resolution
from retrieval.planning._lattice import lattice_search
from retrieval.planning._ompl import plan_ompl
from retrieval.planning._shortcut import shortcut_path
from retrieval.validation import check_path

__all__ = ["escalate", "STAGES"]

_QUICK_CERT_CELLS = 20_000  # cells of the quick certificate (milliseconds on a closed passage)
_SAMPLING_DEFAULT_S = 10.0  # sampling time when the query has no time limit
_SAMPLING_QUICK_S = 2.0  # 3D: the short sampling run before the lattice
_CERT_S = {2: 3.0, 3: 2.0}  # time of the full certificate
_BRIDGE_S = 5.0  # time of the bridges stage (finding and joining)
_BRIDGE_LEG_S = 1.0  # time limit of each roadmap sub-query joining bridges
_BRIDGE_LEG_ATTEMPTS = 2  # its route attempts (a leg between open regions needs one)


@dataclass
class Query:
    """One escalated query: what every stage reads, and what the stages found so far.

    Attributes
    ----------
    roadmap : Roadmap
    scenario : Scenario
        With this query's start and goal.
    timing : dict
        Seconds per stage (the query's timing, extended in place).
    t0 : float
        ``time.perf_counter()`` at the query's start.
    deadline : float or None
    first : Plan
        The roadmap stage's failure.
    notes : list of str
        What each stage that did not decide searched (for the final message).
    details : dict
        ``details`` entries of the final Plan (the lattice's resolution, ...).
    """

    roadmap: object
    scenario: object
    timing: dict
    t0: float
    deadline: float | None
    first: object
    notes: list = field(default_factory=list)
    details: dict = field(default_factory=dict)

    def remaining(self, default=None):
        if self.deadline is None:
            return default
        return max(1e-3, self.deadline - time.perf_counter())

    def timed(self, key, tic):
        self.timing[key] = self.timing.get(key, 0.0) + time.perf_counter() - tic

    def fail(self, reason, message, **details):
        base = {
            "stage": details.pop("stage", "escalation"),
            "roadmap_failure": {"reason": self.first.reason, "message": self.first.message},
        }
        return self.roadmap._fail(
            self.scenario,
            self.timing,
            self.t0,
            reason,
            message,
            details={**base, **self.details, **details},
        )

    def validated(self, stage, candidates, raw):
        """The first candidate path passing the exact check, as a success of ``stage``; a
        ``validation_failed`` failure when none does (no stage's certificate was violated so
        far: each move they return is certified)."""
        o = self.roadmap.options
        tic = time.perf_counter()
        chk = None
        for label, cand in candidates:
            chk = check_path(self.scenario, cand, max_step=o.max_step, max_angle=o.max_angle)
            if chk.ok:
                self.timed("validate", tic)
                out = self.roadmap._success(
                    self.scenario, self.timing, self.t0, cand, raw, label, chk
                )
                extra = {
                    "roadmap_failure": {"reason": self.first.reason, "message": self.first.message}
                }
                return replace(
                    out, details={**out.details, **extra, **self.details, "stage": stage}
                )
        self.timed("validate", tic)
        return self.fail(
            "validation_failed",
            f"the {stage} path failed the exact path check ({chk.reason})",
            stage=stage,
        )


def quick_certificate(q):
    tic = time.perf_counter()
    cert = infeasibility_certificate(q.scenario, max_cells=_QUICK_CERT_CELLS)
    q.timed("certify", tic)
    return None if cert is None else _certified(q, cert)


def certificate(q):
    tic = time.perf_counter()
    # Bounded: on a passage within a hair of the disk's width the certificate refines to its
    # resolution floor and then gives up, which in 3D costs seconds.
    budget = _CERT_S[q.scenario.dim]
    cert = infeasibility_certificate(q.scenario, time_limit=min(q.remaining(budget), budget))
    q.timed("certify", tic)
    return None if cert is None else _certified(q, cert)


def _certified(q, cert):
    return q.fail(
        "passage_too_narrow", cert.message, stage="certificate", certificate=cert.to_dict()
    )


def lattice(q):
    scn, o = q.scenario, q.roadmap.options
    tic = time.perf_counter()
    res = lattice_search(scn, deadline=q.deadline, margin=o.safety_margin)
    q.details["lattice"] = {
        "spacing": res.spacing,
        "orientations": res.orientations,
        "levels": res.levels,
        "exhausted": res.exhausted,
    }
    if res.poses is None:
        q.timed("lattice", tic)
        q.notes.append(res.bound_message)
        return None
    poses = shortcut_path(scn, res.poses, res.spacing, q.deadline, res.margin)
    q.timed("lattice", tic)
    return q.validated("lattice", [("lattice+shortcut", poses), ("lattice", res.poses)], res.poses)


def _sampling(q, budget):
    scn = q.scenario
    tic = time.perf_counter()
    limit = q.remaining(budget)
    limit = budget if limit is None else min(limit, budget)
    step, _ = resolution(scn)
    # The checker's margin: the query's safety margin (the path must keep it, as the lattice's
    # do), at least half a validation step (what the benchmark's OMPL runs keep).
    margin = max(q.roadmap.options.safety_margin, 0.5 * step)
    res = plan_ompl(scn, planner="rrtconnect", time_limit=limit, seed=0, margin=margin)
    q.details["sampling"] = {
        "planner": "rrtconnect",
        "time_s": res.time_s,
        "status": res.status,
        "checks": res.info.get("checks"),
    }
    if not res.ok:
        q.timed("sampling", tic)
        q.notes.append(f"RRT-Connect found no path in {res.time_s:.1f} s")
        return None
    poses = shortcut_path(scn, res.poses, 2.0 * step, q.deadline, q.roadmap.options.safety_margin)
    q.timed("sampling", tic)
    return q.validated(
        "sampling", [("rrtconnect+shortcut", poses), ("rrtconnect", res.poses)], res.poses
    )


def bridges(q):
    # Only where the roadmap is disconnected: where it has routes that the body fails, the
    # topology is there and the other stages are the ones to refine it.
    if (q.first.details or {}).get("roadmap") != "disconnected":
        return None
    scn, rm = q.scenario, q.roadmap
    margin = rm.options.safety_margin
    tic = time.perf_counter()
    stop = tic + _BRIDGE_S if q.deadline is None else min(q.deadline, tic + _BRIDGE_S)
    found = find_bridges(scn, margin=margin, deadline=stop)
    q.details["bridges"] = {"found": len(found)}
    if not found:
        q.timed("bridges", tic)
        q.notes.append("no straight bridge through the tightest gaps")
        return None

    def leg(a, b):
        limit = min(_BRIDGE_LEG_S, max(1e-3, stop - time.perf_counter()))
        # The raw roadmap route: the joined path is tightened as a whole (q.validated).
        sub = rm.query(
            a,
            b,
            time_limit=limit,
            escalate=False,
            smoothing=False,
            tighten=False,
            roadmap_attempts=_BRIDGE_LEG_ATTEMPTS,
        )
        return sub.poses if sub.ok else None

    rows = chain_bridges(
        leg, scn.start, scn.goal, found, scn.dim, stop, components=rm.link_components
    )
    # The sub-queries reset the roadmap's per-query deadline: restore this query's.
    rm._deadline = q.deadline
    q.timed("bridges", tic)
    if rows is None:
        q.notes.append(f"{len(found)} bridge(s) found, not joined to start and goal")
        return None
    return q.validated("bridges", [("bridges", rows)], rows)


def sampling(q):
    return _sampling(q, _SAMPLING_DEFAULT_S)


def quick_sampling(q):
    return _sampling(q, _SAMPLING_QUICK_S)


STAGES = {
    2: (quick_certificate, lattice, certificate, sampling),
    3: (quick_certificate, bridges, quick_sampling, lattice, certificate, sampling),
}


def escalate(roadmap, scenario, timing, t0, deadline, first):
    """Run :data:`STAGES` after the roadmap's failure ``first``; the final Plan."""
    q = Query(roadmap, scenario, timing, t0, deadline, first)
    for stage in STAGES[scenario.dim]:
        if deadline is not None and time.perf_counter() >= deadline:
            break
        out = stage(q)
        if out is not None:
            return out
    searched = "; ".join([f"roadmap: {first.message}"] + q.notes)
    if deadline is not None and time.perf_counter() >= deadline:
        return q.fail("time_limit", f"the time limit was reached; {searched}")
    return q.fail("no_path", f"no path found, none proven impossible: {searched}")
