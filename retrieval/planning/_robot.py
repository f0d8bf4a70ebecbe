"""Robot SQ model (pipeline step 1): sorted semi-axes, growth radius, travel frame.

The shortest semi-axis is the growth radius (``eq:expand``), the longest the travel direction.
Every convex SQ is point-symmetric in each local axis, so rotating the body by pi about any of
its axes maps it to itself: the planner uses this to avoid needless turns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["RobotModel", "robot_model"]


@dataclass(frozen=True)
class RobotModel:
    """The robot SQ reduced to what the planner needs.

    Attributes
    ----------
    shape : Superellipse or Superquadric
        Shape only (canonical pose).
    dim : int
    sorted_axes : ndarray, shape (d,)
        Semi-axes in ascending order.
    order : ndarray, shape (d,)
        Local axis indices sorted by semi-axis length (``order[0]`` shortest, ``order[-1]``
        longest).
    r_min : float
        Shortest semi-axis: the growth radius.
    body_points : ndarray, shape (n, d)
        Boundary samples in the body frame (internal collision estimate).
    body_spacing : float
        Largest gap between neighbouring body samples.
    body_sag : ndarray, shape (n,)
        Per sample, how far the true surface can bulge out between it and its neighbours
        (a quarter of the neighbours' largest offset from its tangent plane: the chord
        sagitta of a circle through them).
    """

    shape: object
    dim: int
    sorted_axes: np.ndarray
    order: np.ndarray
    r_min: float
    body_points: np.ndarray
    body_spacing: float
    body_sag: np.ndarray

    @property
    def r_max(self):
        return float(self.sorted_axes[-1])

    def heading_to_theta(self, phi):
        """2D body angle that puts the longest axis along travel direction ``phi``."""
        return np.asarray(phi, float) - (np.pi / 2 if self.order[-1] == 1 else 0.0)

    def frame_to_rotation(self, r1, r2, r3):
        """3D body rotation with the longest axis on ``r1``, the middle on ``r2``, the shortest
        on ``r3`` (``eq:ori_3D``); inputs shape (..., 3), orthonormal. Returns (..., 3, 3)."""
        r1, r2, r3 = (np.asarray(v, float) for v in (r1, r2, r3))
        M = np.zeros(r1.shape[:-1] + (3, 3))
        M[..., :, self.order[2]] = r1
        M[..., :, self.order[1]] = r2
        M[..., :, self.order[0]] = r3
        det = np.linalg.det(M)
        # Body symmetry: flipping one axis gives the same occupied set; keep det = +1.
        M[..., :, self.order[1]] *= np.sign(det)[..., None]
        return M


def robot_model(shape, n_body=None):
    """Build a :class:`RobotModel` from the scenario's robot shape."""
    axes = np.asarray(shape.axes, float)
    order = np.argsort(axes, kind="stable")
    sa = axes[order]
    r_min = float(sa[0])
    if shape.dim == 2:
        perim = 4.0 * float(axes.sum())
        n = n_body or int(np.clip(np.ceil(perim / (r_min / 2.0)), 32, 400))
        k = 3
    else:
        area = 4.0 * np.pi * float((axes[0] * axes[1] + axes[1] * axes[2] + axes[0] * axes[2]) / 3)
        n = n_body or int(np.clip(np.ceil(area / (r_min / 1.3) ** 2), 250, 500))
        k = 9
    pts = shape.sample_boundary(n)
    nrm = shape.normals(pts)
    d, j = cKDTree(pts).query(pts, k=k)
    spacing = float(2.0 * d[:, 1].max()) if shape.dim == 3 else float(d[:, 1:].max())
    off = np.abs(np.einsum("nkd,nd->nk", pts[j[:, 1:]] - pts[:, None], nrm))
    sag = off.max(axis=1) / 4.0
    return RobotModel(shape, shape.dim, sa, order, r_min, pts, spacing, sag)
