"""Perception: one depth image of a shelf to obstacles (superellipse footprints) in the world frame.

A frame passes the stages once, in order, each one module (plain arrays in, superellipses out;
no simulator imports):

* points (:mod:`perception._points`): :func:`validate_inputs`, :func:`depth_to_points`,
  :func:`object_points` (height threshold, organized statistical outlier removal);
* plane (:mod:`perception._plane`): :func:`fit_shelf_plane` (RANSAC, total least squares);
* height map (:mod:`perception._heightmap`): :func:`build_heightmap` (1 mm top-down grid);
* segment (:mod:`perception._segment`, kernels in :mod:`perception._segment_kernels`):
  :func:`segment_heightmap` (OpenCV morphology and watershed, height jumps, the split tree of
  the distance transform, fragments merged into one segment per object);
* fit (:mod:`perception._edges` for the sub-pixel outlines, :mod:`perception._fit`, LM kernel
  in :mod:`perception._fit_kernels`): :func:`fit_superellipses`;
* check (:mod:`perception._quality`, :mod:`perception._obstacles` with
  :mod:`retrieval.geometry._enclose`): the fit's quality flags, and obstacles that contain what was
  seen of each object by construction.
* unseen (:mod:`perception._unseen`): where the view saw the board (``PerceptionResult.coverage``,
  OR-ed over further views with :func:`view_coverage`), and :func:`unseen_obstacles`, which
  covers the rest of the shelf: what no view saw may hold an object.

:func:`perceive` (:mod:`perception._pipeline`) runs them all and times each stage. Accuracy
measures for tests and benchmarks: :mod:`perception._metrics`, and the containment of true
footprints in the obstacles, :mod:`perception._containment`. The per-pixel and per-point loops
are compiled with Numba and cached on disk (``python -m perception._warmup``, run by
``scripts/setup.sh``). Importing this package stays light: the stage modules (NumPy, OpenCV,
Numba) load on first use of their names.
"""

import importlib

from perception._metrics import footprint_iou, match_objects, object_errors
from perception._synthetic import (
    WRIST_DEPTH_NOISE,
    Prism,
    add_depth_noise,
    default_intrinsics,
    look_at_pose,
    render_prisms,
)
from perception._types import (
    ROI_MARGIN,
    STATUS_NO_PLANE,
    STATUS_NOTHING_SEEN,
    STATUS_OK,
    FitQuality,
    FittedObject,
    HeightMap,
    PerceptionParams,
    PerceptionResult,
    PlaneModel,
    canonical_params,
    shelf_params,
)

# Names of the stage modules, loaded on first access (PEP 562): ``import perception`` must not
# load OpenCV and Numba (tests/test_imports.py), the stages import them at their top.
_LAZY = {
    "perceive": "perception._pipeline",
    "fit_objects": "perception._pipeline",
    "validate_inputs": "perception._points",
    "depth_to_points": "perception._points",
    "object_points": "perception._points",
    "organized_outlier_mask": "perception._points",
    "fit_shelf_plane": "perception._plane",
    "build_heightmap": "perception._heightmap",
    "points_to_cells": "perception._heightmap",
    "segment_heightmap": "perception._segment",
    "fit_superellipse": "perception._fit",
    "fit_superellipses": "perception._fit",
    "eps_from_area_ratio": "perception._fit",
    "FloorCoverage": "perception._unseen",
    "floor_coverage": "perception._unseen",
    "view_coverage": "perception._unseen",
    "unseen_obstacles": "perception._unseen",
    "RECT_EPS": "perception._unseen",
}

__all__ = [
    "perceive",
    "FloorCoverage",
    "floor_coverage",
    "view_coverage",
    "unseen_obstacles",
    "RECT_EPS",
    "shelf_params",
    "ROI_MARGIN",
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


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'perception' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
