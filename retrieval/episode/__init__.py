"""End-to-end retrieval episodes: depth image -> superellipses -> SQ-Voronoi plan -> IK execution.

The only package that imports ``robots`` (simulator), ``perception`` and ``retrieval.planning``
together; it adds no geometry of its own. Heavy imports happen inside the functions.
"""

from retrieval.episode._batch import (
    episode_for_seed,
    format_batch_summary,
    read_results,
    run_batch,
    summarize,
)
from retrieval.episode._plot import plot_episode, plot_plan
from retrieval.episode._report import (
    DISPLACEMENT_TOL,
    FAILURE_REASONS,
    STAGES,
    EpisodeReport,
    format_summary,
    report_from_dict,
)
from retrieval.episode._runner import (
    DEFAULT_SAFETY_MARGIN,
    EPISODE_PLAN_OPTIONS,
    build_planning_scenario,
    match_objects,
    run_episode,
)
from retrieval.episode._stats import quantiles, wilson_interval

__all__ = [
    "EPISODE_PLAN_OPTIONS",
    "run_episode",
    "EpisodeReport",
    "report_from_dict",
    "format_summary",
    "FAILURE_REASONS",
    "STAGES",
    "DISPLACEMENT_TOL",
    "DEFAULT_SAFETY_MARGIN",
    "build_planning_scenario",
    "match_objects",
    "run_batch",
    "episode_for_seed",
    "read_results",
    "summarize",
    "format_batch_summary",
    "plot_plan",
    "plot_episode",
    "wilson_interval",
    "quantiles",
]
