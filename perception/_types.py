"""Value objects of the perception pipeline: parameters, plane, fits, and the overall result."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from retrieval.errors import ValidationError

__all__ = [
    "PerceptionParams",
    "PlaneModel",
    "HeightMap",
    "FitQuality",
    "FittedObject",
    "PerceptionResult",
    "STATUS_OK",
    "STATUS_NOTHING_SEEN",
    "STATUS_NO_PLANE",
    "shelf_params",
    "ROI_MARGIN",
    "canonical_params",
]

STATUS_OK = "ok"
STATUS_NOTHING_SEEN = "nothing_seen"
STATUS_NO_PLANE = "no_plane"


@dataclass(frozen=True)
class PerceptionParams:
    """Tunable parameters (SI units: metres, radians).

    Parameters
    ----------
    resolution : float
        Cell size of the top-down height map (default 1 mm/px).
    plane_threshold : float
        RANSAC inlier distance to the shelf plane.
    plane_samples : int
        Points sub-sampled for RANSAC (the plane is then refined on all inliers).
    plane_iterations : int
        Most RANSAC iterations; fewer run when the inlier ratio found by a short first run
        makes them unnecessary (see :func:`perception._plane._ransac`).
    up : tuple of 3 floats or None
        Expected world direction of the shelf normal; planes tilted more than ``max_tilt_deg``
        from it are rejected (``None``: accept the largest plane).
    max_tilt_deg : float
    min_height : float
        Object points are higher than ``max(min_height, height_sigmas * plane noise)`` above the
        shelf.
    height_sigmas : float
    outlier_neighbors : int
        Statistical outlier removal: mean distance to this many nearest of the 8 pixel
        neighbours (organized cloud), compared with ``mean + outlier_std_ratio * std``.
    outlier_std_ratio : float
    min_blob_area : float
        Blobs (and segments) with a smaller footprint area (m^2) are dropped and counted.
    split_ratio : float
        Touching blobs are split where the neck's inscribed radius is below
        ``split_ratio`` times the smaller part's inscribed radius.
    min_core_radius : float
        Distance-transform maxima below this (m) do not seed segments.
    height_jump : float
        A height step larger than ``max(height_jump, 2.5 sigma)`` between neighbouring cells
        of the (5x5 median-filtered) height map separates two objects (``sigma``: the
        measured height noise of the shelf).
    top_band : float
        Cells within ``max(top_band, 6 sigma)`` of an object's top height form its top face
        (the fitted footprint); keep it at least ``height_jump`` so that touching objects
        differ either by a height step or in separate top faces.
    fit_loss : str
        Robust loss of the fit (one of ``scipy.optimize.least_squares``'s: ``linear``,
        ``huber``, ``soft_l1``, ``cauchy``, ``arctan``).
    fit_scale : float
        Soft inlier scale of the robust loss (m).
    occluded_weight : float
        Weight of outline points on an occlusion edge (the pixel outside is markedly closer to
        the camera: something in front hides the object there).
    max_fit_points : int
        Outline points per object used by the fit (evenly sub-sampled).
    rms_max : float
        Fits with a larger residual RMS (m, trimmed: best 95 %) on reliable outline points are
        flagged; the bound is raised to twice the measured height noise of the shelf.
    coverage_min : float
        Fits whose boundary is supported by reliable outline points on a smaller fraction are
        flagged.
    mask_iou_min : float
        Fits whose region IoU with the observed top face is lower are flagged.
    roi : tuple or None
        ``((x_min, y_min), (x_max, y_max))`` in world ``xy``: only points above this rectangle
        can be object points (e.g. the shelf interior, which keeps its walls out). ``None``:
        everything above the plane.
    max_height : float
        Points higher than this above the plane are not object points (m).
    hidden_priors : bool
        Extend each obstacle over what the view may hide of its object (the unseen back and
        the part behind an occluding neighbour, :mod:`perception._obstacles`). Off when the
        caller covers the unseen shelf itself (:func:`perception.unseen_obstacles`): the
        hidden parts are then inside that cover, by construction.
    seed : int
        Seeds RANSAC and the sub-sampling.
    """

    resolution: float = 0.001
    plane_threshold: float = 0.005
    plane_samples: int = 3000
    plane_iterations: int = 200
    up: tuple | None = (0.0, 0.0, 1.0)
    max_tilt_deg: float = 30.0
    min_height: float = 0.008
    height_sigmas: float = 5.0
    outlier_neighbors: int = 4
    outlier_std_ratio: float = 3.0
    min_blob_area: float = 1.5e-4
    split_ratio: float = 0.6
    min_core_radius: float = 0.004
    height_jump: float = 0.005
    top_band: float = 0.01
    fit_loss: str = "soft_l1"
    fit_scale: float = 0.0015
    occluded_weight: float = 0.05
    max_fit_points: int = 160
    rms_max: float = 0.0025
    coverage_min: float = 0.85
    mask_iou_min: float = 0.85
    roi: tuple | None = None
    max_height: float = 1.0
    hidden_priors: bool = True
    seed: int = 0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("up", "fit_loss", "roi"):
                continue
            if f.name == "hidden_priors":
                if not isinstance(v, bool | np.bool_):
                    raise ValidationError(f"params.{f.name}", v, "expected True or False")
                continue
            if not np.isfinite(v) or v < 0:
                raise ValidationError(f"params.{f.name}", v, "expected a finite value >= 0")
        positive = ("resolution", "plane_threshold", "plane_samples", "plane_iterations")
        for name in positive + ("fit_scale", "max_fit_points"):
            if getattr(self, name) <= 0:
                raise ValidationError(f"params.{name}", getattr(self, name), "expected > 0")
        if self.fit_loss not in ("linear", "huber", "soft_l1", "cauchy", "arctan"):
            raise ValidationError("params.fit_loss", self.fit_loss, "not a least_squares loss")
        if self.up is not None:
            up = np.asarray(self.up, float)
            if up.shape != (3,) or not np.all(np.isfinite(up)) or np.linalg.norm(up) == 0:
                raise ValidationError("params.up", self.up, "expected 3 finite numbers, not 0")
        if self.roi is not None:
            roi = np.asarray(self.roi, float)
            if roi.shape != (2, 2) or not np.all(np.isfinite(roi)) or np.any(roi[1] <= roi[0]):
                raise ValidationError(
                    "params.roi", self.roi, "expected ((x0, y0), (x1, y1)), x1>x0, y1>y0"
                )
            object.__setattr__(self, "roi", tuple(map(tuple, roi.tolist())))
        if not 0 < self.split_ratio < 1:
            raise ValidationError("params.split_ratio", self.split_ratio, "expected in (0, 1)")


def minus_rows(points, v):
    """``points - v`` for points as rows, shape (n, k) minus (k,), column by column: the same
    values, at half the time of the broadcast (whose inner loop runs over the k columns)."""
    points = np.asarray(points, float)
    if points.ndim != 2:
        return points - v
    out = np.empty_like(points)
    for k in range(points.shape[1]):
        np.subtract(points[:, k], v[k], out=out[:, k])
    return out


@dataclass(frozen=True)
class PlaneModel:
    """The shelf plane ``normal . x + offset = 0`` (world frame), normal towards the camera.

    ``origin``, ``e1``, ``e2`` define the plane frame of the height map: ``e1`` is world x
    projected on the plane, ``e2 = normal x e1``.
    """

    normal: np.ndarray
    offset: float
    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    n_inliers: int
    noise_sigma: float
    tilt_deg: float

    def height(self, points):
        """Signed height above the plane of world points, shape (n, 3) -> (n,)."""
        return np.asarray(points, float) @ self.normal + self.offset

    def to_plane(self, points):
        """World points, shape (n, 3), to plane coordinates ``(u, v)``, shape (n, 2)."""
        d = minus_rows(np.asarray(points, float), self.origin)
        return np.stack([d @ self.e1, d @ self.e2], axis=-1)

    def to_world(self, uv, h=0.0):
        """Plane coordinates, shape (n, 2), at height ``h`` to world points, shape (n, 3)."""
        uv = np.asarray(uv, float)
        h = np.asarray(h, float)
        return (
            self.origin
            + uv[..., :1] * self.e1
            + uv[..., 1:2] * self.e2
            + h[..., None] * self.normal
        )

    @property
    def yaw(self):
        """World yaw of the plane axis ``e1`` (adds to plane-frame angles)."""
        return float(np.arctan2(self.e1[1], self.e1[0]))

    def to_dict(self):
        return {
            "normal": self.normal.tolist(),
            "offset": self.offset,
            "n_inliers": self.n_inliers,
            "noise_sigma": self.noise_sigma,
            "tilt_deg": self.tilt_deg,
        }


@dataclass(frozen=True)
class HeightMap:
    """Top-down orthographic grid in the plane frame.

    Cell ``(row, col)`` covers ``u in [u0 + col*res, u0 + (col+1)*res)``, same for ``v`` and rows.
    ``height`` is the maximum object-point height per cell (NaN: no object point), ``count`` the
    number of object points per cell.
    """

    height: np.ndarray
    count: np.ndarray
    u0: float
    v0: float
    resolution: float

    @property
    def shape(self):
        return self.height.shape

    def cell_to_plane(self, cols, rows):
        """Cell-centre plane coordinates ``(u, v)``, shape (n, 2)."""
        cols = np.asarray(cols, float)
        rows = np.asarray(rows, float)
        return np.stack(
            [self.u0 + (cols + 0.5) * self.resolution, self.v0 + (rows + 0.5) * self.resolution],
            axis=-1,
        )


@dataclass(frozen=True)
class FitQuality:
    """How well a superellipse explains an object's outline.

    Parameters
    ----------
    rms : float
        Trimmed (best 95 %) RMS geometric residual (m) over the reliable outline points.
    coverage : float
        Fraction of the fitted boundary within a few millimetres of a reliable outline point.
    flagged : bool
        True when the fit should not be trusted (see ``reason``).
    reason : str
        ``""`` or ``;``-separated codes: ``rms``, ``coverage``, ``shape_mismatch``,
        ``not_converged``, ``too_few_points``.
    mask_iou : float
        IoU of the fitted footprint with the observed top face, on the height-map grid.
    n_points, n_reliable : int
        Outline points used, and how many of them are reliable (not on an occlusion edge).
    """

    rms: float
    coverage: float
    flagged: bool
    reason: str
    mask_iou: float = float("nan")
    n_points: int = 0
    n_reliable: int = 0

    def to_dict(self):
        return {
            "rms": self.rms,
            "coverage": self.coverage,
            "flagged": self.flagged,
            "reason": self.reason,
            "mask_iou": self.mask_iou,
            "n_points": self.n_points,
            "n_reliable": self.n_reliable,
        }


@dataclass(frozen=True)
class FittedObject:
    """One object on the shelf.

    Parameters
    ----------
    sq : retrieval.geometry.Superellipse
        Footprint in world ``xy``; canonical ``a >= b``, ``theta in [-pi/2, pi/2)``.
    height : float
        Top height above the shelf plane (m).
    quality : FitQuality
    mask : ndarray, shape (H, W), bool
        Depth-image pixels of the object.
    contour : ndarray, shape (n, 2)
        Observed outline (world ``xy``) the fit used.
    reliable : ndarray, shape (n,), bool
        Outline points not on an occlusion edge.
    parts : tuple of Superellipse
        The obstacles this object hands the planner (world ``xy``): together they contain
        every observed point of the object, grown by the bounds of
        :mod:`perception._obstacles` (one part, or a few where one superellipse is a poor
        model). ``sq`` is the top-face estimate (accuracy, the grasped object's shape);
        ``parts`` are what is safe to plan around.
    """

    sq: object
    height: float
    quality: FitQuality
    mask: np.ndarray = field(repr=False)
    contour: np.ndarray = field(repr=False)
    reliable: np.ndarray = field(repr=False)
    parts: tuple = ()

    def to_dict(self):
        return {
            "sq": self.sq.to_dict(),
            "height": self.height,
            "quality": self.quality.to_dict(),
            "parts": [p.to_dict() for p in self.parts],
        }


@dataclass(frozen=True)
class PerceptionResult:
    """Output of :func:`perception.perceive`.

    Parameters
    ----------
    status : str
        ``"ok"``; ``"nothing_seen"`` (a plane but no object on it: ``objects`` is empty);
        ``"no_plane"`` (no admissible shelf plane in view).
    objects : tuple of FittedObject
    plane : PlaneModel or None
    n_dropped_blobs : int
        Blobs dropped as smaller than ``params.min_blob_area``.
    timings : dict of str -> float
        Seconds per stage (``backproject``, ``plane``, ``filter``, ``heightmap``, ``segment``,
        ``fit``, ``obstacles``, ``total``).
    label_image : ndarray, shape (H, W), int32
        ``-1`` no data, ``0`` shelf or ignored, ``k + 1`` object ``k``.
    heightmap : HeightMap or None
    n_points : int
        Valid depth pixels.
    message : str
    coverage : perception._unseen.FloorCoverage or None
        Where the view saw the shelf surface (over ``params.roi``; None without one): the
        input of :func:`perception.unseen_obstacles`.
    """

    status: str
    objects: tuple
    plane: PlaneModel | None
    n_dropped_blobs: int
    timings: dict
    label_image: np.ndarray = field(repr=False)
    heightmap: HeightMap | None = field(default=None, repr=False)
    n_points: int = 0
    message: str = ""
    coverage: object = field(default=None, repr=False)

    @property
    def superellipses(self):
        """The fitted footprints, list of Superellipse."""
        return [o.sq for o in self.objects]

    @property
    def obstacles(self):
        """What the planner must avoid: every part of every object, tuple of Superellipse
        (see :attr:`FittedObject.parts`; ``obstacle_owner`` gives each one's object)."""
        return tuple(p for o in self.objects for p in o.parts)

    @property
    def obstacle_owner(self):
        """Index into ``objects`` of each of :attr:`obstacles`, tuple of int."""
        return tuple(i for i, o in enumerate(self.objects) for _ in o.parts)

    @property
    def nothing_seen(self):
        return self.status == STATUS_NOTHING_SEEN

    def to_dict(self):
        return {
            "status": self.status,
            "message": self.message,
            "objects": [o.to_dict() for o in self.objects],
            "plane": None if self.plane is None else self.plane.to_dict(),
            "n_dropped_blobs": self.n_dropped_blobs,
            "n_points": self.n_points,
            "timings": dict(self.timings),
        }


ROI_MARGIN = 0.003  # keep the inner faces of the shelf walls out of the object points (m)


def shelf_params(scene, **overrides):
    """PerceptionParams whose region of interest is the scene's shelf interior.

    Parameters
    ----------
    scene : object
        Anything with a ``shelf`` that has ``x_min``, ``x_max``, ``y_min``, ``y_max`` (m),
        e.g. ``robots.ShelfScene``.
    **overrides
        Further PerceptionParams fields.
    """
    sh = scene.shelf
    m = ROI_MARGIN
    roi = ((sh.x_min + m, sh.y_min + m), (sh.x_max - m, sh.y_max - m))
    return PerceptionParams(roi=roi, **overrides)


def canonical_params(a, b, theta):
    """Fold the symmetries: ``(a, b, theta)`` with ``a >= b`` and ``theta in [-pi/2, pi/2)``."""
    if b > a:
        a, b, theta = b, a, theta + 0.5 * np.pi
    theta = (theta + 0.5 * np.pi) % np.pi - 0.5 * np.pi
    return float(a), float(b), float(theta)
