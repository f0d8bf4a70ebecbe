"""SQ-Voronoi planning in SE(2) and SE(3) (the paper's section III, and past its limits).

``plan(scenario)`` returns a validated :class:`Plan`; ``build_roadmap(scenario)`` builds the
roadmap once and ``Roadmap.query(start, goal)`` answers many queries. When the roadmap cannot
connect start and goal, a complete stage takes over: a certificate of infeasibility
(:func:`infeasibility_certificate`) or the certified, resolution-complete C-space lattice
(:func:`lattice_search`); ``plan.details["stage"]`` names the stage that decided. Built-in
scenes: ``BUILTIN_SCENARIOS`` / ``builtin_scenario(name)``.
"""

from retrieval.planning._certificate import InfeasibilityCertificate, infeasibility_certificate
from retrieval.planning._diagram import Cell, Hyperplane, VoronoiDiagram
from retrieval.planning._graph import H_FRACTION
from retrieval.planning._lattice import LatticeResult, lattice_search
from retrieval.planning._options import PlannerOptions
from retrieval.planning._plan import PLANNER_NAME, REASONS, Plan
from retrieval.planning._planner import Roadmap, build_roadmap, plan
from retrieval.scenes import BUILTIN_SCENARIOS, builtin_scenario

__all__ = [
    "plan",
    "build_roadmap",
    "PlannerOptions",
    "Roadmap",
    "Plan",
    "REASONS",
    "PLANNER_NAME",
    "VoronoiDiagram",
    "Hyperplane",
    "Cell",
    "H_FRACTION",
    "infeasibility_certificate",
    "InfeasibilityCertificate",
    "lattice_search",
    "LatticeResult",
    "BUILTIN_SCENARIOS",
    "builtin_scenario",
]
