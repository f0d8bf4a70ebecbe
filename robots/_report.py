"""Value objects returned by the simulation: camera observations and execution reports."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["Observation", "ExecutionReport"]


@dataclass(frozen=True)
class Observation:
    """One wrist-camera frame.

    Attributes
    ----------
    depth : ndarray, shape (H, W), float32
        Metric z-depth along the optical axis (m); NaN where no surface was hit.
    rgb : ndarray, shape (H, W, 3), uint8
    segmentation : ndarray, shape (H, W), int32
        PyBullet body id per pixel (-1: background). Ground truth only.
    seg_names : dict
        Body id -> name (objects by scene name, ``"shelf/<part>"``, ``"arm"``).
    intrinsics : ndarray, shape (3, 3)
        ``K`` in pixels; pixel centres at integer coordinates.
    camera_pose : ndarray, shape (4, 4)
        world_from_camera, OpenCV axes (x right, y down, z forward).
    width, height : int
    """

    depth: np.ndarray
    rgb: np.ndarray
    segmentation: np.ndarray
    seg_names: dict
    intrinsics: np.ndarray
    camera_pose: np.ndarray
    width: int
    height: int

    def point_cloud(self):
        """World points (n, 3) of all pixels with a depth, row-major order."""
        v, u = np.nonzero(np.isfinite(self.depth))
        z = self.depth[v, u].astype(float)
        K = self.intrinsics
        pc = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], -1)
        T = self.camera_pose
        return pc @ T[:3, :3].T + T[:3, 3]


@dataclass(frozen=True)
class ExecutionReport:
    """Outcome of :meth:`Simulation.execute_se2_path` (all lengths in m unless named _mm).

    ``contacts`` holds one entry per contiguous contact episode of a pair:
    ``{"body_a", "link_a", "body_b", "time", "time_end", "step", "depth", "position"}`` with
    ``body_a`` in {"arm", "target"} and ``depth`` the largest penetration seen (m, >= 0).
    ``min_clearance`` is the smallest distance between {arm, held target} and the other
    *objects* (comparable with the planner's clearance), capped at the query distance;
    ``min_clearance_shelf`` the same against the shelf parts (the board included, so it is at
    most the carrying ``lift``).
    """

    success: bool
    ik_failed: bool
    ik_failures: int
    ik_message: str | None
    contacts: tuple
    min_clearance: float
    min_clearance_pair: tuple
    min_clearance_shelf: float
    displacements: dict
    tracking_error_mm: dict
    tracking_error_deg: dict
    target_tracking_error_mm: dict
    target_tracking_error_deg: dict
    target_final_pose: tuple
    target_out_of_shelf: bool
    joint_jump_max: float
    joint_limit_margin: float
    sim_time_s: float
    wall_time_s: float
    n_steps: int
    n_waypoints: int
    video: str | None = None
    video_frames: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def max_displacement(self):
        return max(self.displacements.values(), default=0.0)

    def to_dict(self):
        d = asdict(self)
        d["contacts"] = [dict(c) for c in self.contacts]
        d["min_clearance_pair"] = list(self.min_clearance_pair)
        d["target_final_pose"] = list(self.target_final_pose)
        d["max_displacement"] = self.max_displacement
        return d
