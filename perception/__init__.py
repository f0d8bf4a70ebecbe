"""Perception: one depth image of a shelf to superellipse footprints in the world frame.

Pipeline (plain arrays in, superellipses out; no simulator imports):
:func:`depth_to_points` -> :func:`fit_shelf_plane` (Open3D RANSAC) -> :func:`object_points`
(height threshold, statistical outlier removal) -> :func:`build_heightmap` (1 mm top-down grid)
-> :func:`segment_heightmap` (OpenCV morphology, connected components, distance transform and
watershed, height jumps; the level-set tree of the split analysis grown by a compiled
union-find) -> :func:`fit_objects` / :func:`fit_superellipses` (a robust Levenberg-Marquardt
over all objects and starts, compiled with Numba; a vectorized NumPy version and
``scipy.optimize.least_squares`` as references). :func:`perceive` runs them all and times each
stage. The two compiled kernels are built on first use and cached on disk (a few seconds,
once per installation).
"""

from perception._cli import shelf_params
from perception._fit import (
    canonical_params,
    eps_from_area_ratio,
    fit_superellipse,
    fit_superellipses,
)
from perception._heightmap import build_heightmap, points_to_cells
from perception._metrics import footprint_iou, match_objects, object_errors
from perception._pipeline import fit_objects, object_points, perceive
from perception._plane import fit_shelf_plane
from perception._points import depth_to_points, organized_outlier_mask, validate_inputs
from perception._segment import segment_heightmap
from perception._synthetic import (
    WRIST_DEPTH_NOISE,
    Prism,
    add_depth_noise,
    default_intrinsics,
    look_at_pose,
    render_prisms,
)
from perception._types import (
    STATUS_NO_PLANE,
    STATUS_NOTHING_SEEN,
    STATUS_OK,
    FitQuality,
    FittedObject,
    HeightMap,
    PerceptionParams,
    PerceptionResult,
    PlaneModel,
)

__all__ = [
    "perceive",
    "shelf_params",
    "PerceptionParams",
    "PerceptionResult",
    "FittedObject",
    "FitQuality",
    "PlaneModel",
    "HeightMap",
    "STATUS_OK",
    "STATUS_NOTHING_SEEN",
    "STATUS_NO_PLANE",
    "validate_inputs",
    "depth_to_points",
    "organized_outlier_mask",
    "fit_shelf_plane",
    "object_points",
    "build_heightmap",
    "points_to_cells",
    "segment_heightmap",
    "fit_objects",
    "fit_superellipse",
    "fit_superellipses",
    "canonical_params",
    "eps_from_area_ratio",
    "footprint_iou",
    "match_objects",
    "object_errors",
    "Prism",
    "render_prisms",
    "look_at_pose",
    "default_intrinsics",
    "add_depth_noise",
    "WRIST_DEPTH_NOISE",
]
