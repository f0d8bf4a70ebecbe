"""Benchmark harness: sq-voronoi against A*, OMPL planners, a GA and a sphere-robot baseline.

``PLANNERS`` maps a name to ``fn(scenario, *, time_limit=10.0, seed=0, **options) ->
PlannerResult``; :func:`run_benchmark` runs planners x scenes x seeded trials and scores every
path with one implementation (:func:`score`, on :func:`retrieval.validation.check_path`);
:func:`render_markdown` lays the results out like the paper's tables, beside the paper's own
numbers. Heavy imports (ompl, pygad, tqdm) happen inside the planners and the runner.
"""

from retrieval.benchmark._metrics import METRIC_KEYS, score
from retrieval.benchmark._paper import PAPER_TABLES
from retrieval.benchmark._registry import PLANNERS, get_planner
from retrieval.benchmark._report import claims, render_csv, render_markdown, write_ompl_logs
from retrieval.benchmark._runner import (
    SUITES,
    machine_info,
    resolve_scenes,
    run_benchmark,
    summarize,
)
from retrieval.benchmark._trials import trial_scenarios
from retrieval.planning._collision import BodyChecker, resolution, sphere_robot
from retrieval.planning._result import PlannerResult

__all__ = [
    "PLANNERS",
    "get_planner",
    "PlannerResult",
    "BodyChecker",
    "resolution",
    "sphere_robot",
    "score",
    "METRIC_KEYS",
    "trial_scenarios",
    "SUITES",
    "resolve_scenes",
    "run_benchmark",
    "summarize",
    "machine_info",
    "render_markdown",
    "render_csv",
    "write_ompl_logs",
    "claims",
    "PAPER_TABLES",
]
