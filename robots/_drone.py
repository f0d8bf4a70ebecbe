"""A rigid ellipsoid "drone" flown kinematically along an SE(3) path through a 3D scenario.

Obstacles are static convex hulls of the scenario's superquadrics; the robot is the
scenario's robot superquadric, meshed the same way. The body is placed at every densified
pose with ``resetBasePositionAndOrientation`` (no dynamics) and queried with
``getClosestPoints`` against every obstacle that can be nearest: a negative distance is a
contact (its depth is reported), the minimum over the flight is the clearance.

Collision hulls
    A hull of boundary points lies *inside* the true shape. Support points of a latitude-
    longitude grid of normals alone (:func:`robots._mesh.superquadric_mesh`) leave the flat
    faces of box-like superquadrics (small exponents) centimetres inside: on ``pillars-3d``
    the simulated clearance came out 11-17 mm above the exact one. The collision hull adds
    the grid's equator (an odd number of latitudes) and area-uniform surface samples, which
    brings it within 2 mm (measured on the densified flight of ``pillars-3d``).
    PyBullet reports hull distances short by a collision margin of 1 mm per hull (measured:
    2.0 mm for box and sphere pairs of 2 cm to 10 m at any gap); it is added back, so the
    reported distances are those of the hulls themselves.

Video
    One frame per ``1 / fps`` seconds of simulated time (a pose held for longer than a frame
    is repeated, so the file's clock is the flight's), the planned path drawn over the render
    where it is in front of the scene (depth-tested against the render's depth buffer), a
    head-up line with time, clearance and tilt, and the last pose held for half a second.
    :class:`ChaseCamera` follows the body from behind and above, three-quarter.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import minimum_filter1d, uniform_filter1d

from retrieval.errors import ValidationError
from retrieval.geometry import SQArray, Superquadric, gauge_local
from retrieval.poses import densify, pose_rotations
from robots._camera import PinholeCamera, ViewCamera, render
from robots._mesh import superquadric_mesh
from robots._video import VideoSpec, VideoWriter, draw_polyline, write_png

__all__ = ["DroneSimulation", "FlightReport", "ChaseCamera", "step_angles"]

HULL_MARGIN = 0.001  # m per convex hull that getClosestPoints subtracts (see module doc)
_HULL_SAMPLES = 2000  # area-uniform surface points added to each collision hull
_PARK = (1.0e4, 1.0e4, 1.0e4)  # where the drone waits while rays are cast past it
_HOLD_END_S = 0.5  # seconds the last frame is held


@dataclass(frozen=True)
class FlightReport:
    """Outcome of :meth:`DroneSimulation.fly`.

    ``contacts`` entries are ``{"body_a": "drone", "body_b": "obstacle_<i>", "obstacle",
    "time", "time_end", "step", "depth", "position"}``: one per contact episode (consecutive
    densified poses touching one obstacle), times in simulated seconds.

    The per-pose series (``poses`` (m, 7), ``times`` (m,), ``clearances`` (m,), ``nearest``
    (m,) obstacle index, -1 when none within the query distance) are left out of
    :meth:`to_dict` unless ``series=True``.
    """

    success: bool
    contacts: tuple
    min_clearance: float
    min_clearance_obstacle: int
    out_of_bounds: bool
    n_poses: int
    sim_time_s: float
    wall_time_s: float
    video: str | None = None
    video_frames: int = 0
    out_of_bounds_time: float | None = None
    min_clearance_time: float | None = None
    render_time_s: float = 0.0
    poses: np.ndarray | None = None
    times: np.ndarray | None = None
    clearances: np.ndarray | None = None
    nearest: np.ndarray | None = None

    def to_dict(self, series=False):
        d = {
            "success": self.success,
            "contacts": [dict(c) for c in self.contacts],
            "min_clearance": self.min_clearance,
            "min_clearance_obstacle": self.min_clearance_obstacle,
            "min_clearance_time": self.min_clearance_time,
            "out_of_bounds": self.out_of_bounds,
            "out_of_bounds_time": self.out_of_bounds_time,
            "n_poses": self.n_poses,
            "sim_time_s": self.sim_time_s,
            "wall_time_s": self.wall_time_s,
            "render_time_s": self.render_time_s,
            "video": self.video,
            "video_frames": self.video_frames,
        }
        if series:
            for k in ("poses", "times", "clearances", "nearest"):
                v = getattr(self, k)
                d[k] = None if v is None else np.asarray(v).tolist()
        return d


@dataclass(frozen=True)
class ChaseCamera:
    """A camera following the body from behind, raised and turned to one side.

    Parameters
    ----------
    distance : float, optional
        Metres from the look-at point; default 7 robot bounding radii. Pulled in (smoothly)
        where an obstacle stands between the body and the camera.
    elevation_deg : float
        Above the horizontal.
    azimuth_deg : float
        Turned from straight behind (positive: to the right of the direction of travel). At
        0 the view looks through the passage; about 30 shows its walls and the body's tilt.
    lookahead : float, optional
        The look-at point runs this far ahead along the path (m), halfway between body and
        lookahead point: the passage comes into view before the body reaches it. Default 3
        bounding radii.
    smoothing : float, optional
        Arc length (m) over which the direction of travel is averaged; default twice
        ``distance``. Keeps the camera from swinging with every turn of the path.
    fov_deg : float
        Vertical field of view.
    """

    distance: float | None = None
    elevation_deg: float = 22.0
    azimuth_deg: float = 30.0
    lookahead: float | None = None
    smoothing: float | None = None
    fov_deg: float = 55.0

    def views(self, positions, radius, raycast=None):
        """Eye and look-at points along a densified path.

        Parameters
        ----------
        positions : ndarray, shape (m, 3)
            Body positions at the densified poses.
        radius : float
            The body's bounding radius (scales the defaults).
        raycast : callable, optional
            ``raycast(start (k, 3), end (k, 3)) -> hit fraction (k,)`` (1 where nothing is
            hit). Where the preferred direction is blocked the camera swings towards the
            freest of a fan of directions (azimuth towards straight behind, elevation
            down to half), smoothly, and is pulled in front of what still blocks it.

        Returns
        -------
        eyes, targets : ndarray, shape (m, 3)
        """
        X = np.asarray(positions, float)
        m = len(X)
        dist = 7.0 * radius if self.distance is None else float(self.distance)
        ahead = 3.0 * radius if self.lookahead is None else float(self.lookahead)
        window = 2.0 * dist if self.smoothing is None else float(self.smoothing)
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(X, axis=0), axis=1))]

        def at(arc):
            return np.column_stack([np.interp(arc, s, X[:, k]) for k in range(3)])

        tangent = at(s + window / 2) - at(s - window / 2)
        horiz = np.linalg.norm(tangent[:, :2], axis=1)
        # Heading of travel in the horizontal plane; where the path runs (nearly) vertically
        # the last horizontal heading is kept (+x before any).
        ok = horiz > 1e-6 * max(window, 1e-9)
        heading = np.arctan2(tangent[:, 1], tangent[:, 0])
        if ok.any():
            last = np.maximum.accumulate(np.where(ok, np.arange(m), -1))
            heading = heading[np.where(last >= 0, last, int(np.argmax(ok)))]
        else:
            heading = np.zeros(m)
        heading = np.unwrap(heading)
        targets = X + 0.5 * (at(s + ahead) - X)
        az = np.full(m, np.deg2rad(self.azimuth_deg))
        el = np.full(m, np.deg2rad(self.elevation_deg))
        # Smoothing length in poses: about one camera distance of travel.
        step = max(s[-1] / max(m - 1, 1), 1e-9)
        w = int(min(max(m, 1), max(1, round(dist / step))))

        def backs(a, e):
            yaw = heading + np.pi + a
            return np.column_stack(
                [np.cos(e) * np.cos(yaw), np.cos(e) * np.sin(yaw), np.sin(e) * np.ones(m)]
            )

        if raycast is not None and m:
            # Narrow passages: the preferred side view is blocked by a passage wall while a
            # view from straight behind (and lower) looks down the passage. Each pose takes
            # the largest free fraction of the preferred azimuth and elevation (in halves,
            # down to straight behind); a running minimum then mean over about half a camera
            # distance of travel swings the camera in before the wall comes between, smoothly.
            fan = [(f_a, f_e) for f_e in (1.0, 0.5) for f_a in (1.0, 0.5, 0.0)]
            free = np.stack(
                [raycast(targets, targets + dist * backs(fa * az, fe * el)) for fa, fe in fan]
            )
            # The first (most preferred) candidate within 1 mm-fraction of the freest one.
            pick = np.argmax(free >= free.max(axis=0) - 1e-3, axis=0)
            fa, fe = np.array(fan).T
            az = az * _smooth_min(fa[pick], max(1, w // 2))
            el = el * _smooth_min(fe[pick], max(1, w // 2))
        back = backs(az, el)
        eyes = targets + dist * back
        if raycast is not None and m:
            frac = np.asarray(raycast(targets, eyes), float)
            # Where even that is blocked (a closed room): in front of the hit (the near plane
            # must not cut the wall), never closer than two body radii, smoothed as above.
            keep = np.clip(frac - 0.15 * radius / dist, 2.0 * radius / dist, 1.0)
            eyes = targets + (dist * _smooth_min(keep, max(1, w // 2)))[:, None] * back
        return eyes, targets


def _smooth_min(x, w):
    """Running minimum, then running mean, both over ``w`` samples: shape of ``x`` (m,)."""
    return uniform_filter1d(minimum_filter1d(x, w, mode="nearest"), w, mode="nearest")


def step_angles(quaternions):
    """Rotation angles between consecutive scalar-last quaternions (radians), shape (n - 1,).

    Parameters
    ----------
    quaternions : array-like, shape (n, 4)
    """
    Q = np.asarray(quaternions, float)
    Q = Q / np.linalg.norm(Q, axis=1, keepdims=True)
    a, b = Q[:-1], Q[1:]
    b = np.where(np.einsum("ij,ij->i", a, b)[:, None] < 0, -b, b)  # q and -q: one rotation
    # The 4D angle between unit quaternions is half the rotation angle; the chord form keeps
    # small angles accurate (arccos of the dot product does not).
    return 4.0 * np.arctan2(np.linalg.norm(b - a, axis=1), np.linalg.norm(b + a, axis=1))


def _collision_vertices(sq):
    """Points whose convex hull is the collision shape of ``sq`` (local frame), shape (k, 3).

    See the module docstring: grid support points with the equator, plus area samples.
    """
    grid, _ = superquadric_mesh(sq, n_lat=25, n_lon=48)
    local = Superquadric(sq.semi_axes, sq.eps1, sq.eps2)
    return np.vstack([grid, local.sample_boundary(_HULL_SAMPLES)])


def visual_mesh(sq, n=8):
    """A render mesh of ``sq`` in its local frame: a cube's faces, each an ``n`` x ``n`` grid,
    projected radially onto the surface (in axis-normalized coordinates).

    Compact triangles (the near-box obstacles' faces are tiled, not spanned by slivers as in
    the support-point mesh) keep TinyRenderer's per-triangle bounding-box rasterization
    near the covered pixel count.

    Returns
    -------
    vertices, normals : ndarray, shape (6 (n + 1)^2, 3)
    indices : ndarray, shape (12 n^2, 3) of int, counter-clockwise seen from outside
    """
    g = np.linspace(-1.0, 1.0, n + 1)
    U, V = (a.reshape(-1) for a in np.meshgrid(g, g, indexing="ij"))
    one = np.ones_like(U)
    # Per face (axis k, side s): the face point, with (u, v) axes chosen so that u x v is the
    # outward normal (counter-clockwise triangles from outside).
    faces = []
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        for side in (1.0, -1.0):
            f = np.empty((len(U), 3))
            f[:, k] = side * one
            f[:, i], f[:, j] = (U, V) if side > 0 else (V, U)
            faces.append(f)
    t = np.concatenate(faces)
    eps = np.broadcast_to([sq.eps1, sq.eps2], (len(t), 2))
    t = t / gauge_local(t, eps)[:, None]
    local = Superquadric(sq.semi_axes, sq.eps1, sq.eps2)
    verts = t * local.axes
    normals = local.normals(verts)
    a = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None]).reshape(-1)
    quad = np.stack([a, a + n + 1, a + n + 2, a + 1], axis=1)
    one_face = np.concatenate([quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]])
    m = (n + 1) ** 2
    idx = np.concatenate([one_face + f * m for f in range(6)])
    return verts, normals, idx


def _mesh_body(p, cid, sq, rgba, mass=0.0):
    v, nrm, idx = visual_mesh(sq, 10)
    col = p.createCollisionShape(
        p.GEOM_MESH, vertices=_collision_vertices(sq).tolist(), physicsClientId=cid
    )
    vis = p.createVisualShape(
        p.GEOM_MESH,
        vertices=v.tolist(),
        indices=idx.reshape(-1).tolist(),
        normals=nrm.tolist(),
        rgbaColor=rgba,
        physicsClientId=cid,
    )
    return p.createMultiBody(
        mass, col, vis, list(sq.center), list(sq.quaternion), physicsClientId=cid
    )


def _floor_body(p, cid, lower, upper):
    """A visual-only quad under the workspace (no collision shape: rays and closest-point
    queries skip it; one face, so the renderer fills its pixels once)."""
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    c, h = 0.5 * (hi[:2] + lo[:2]), 0.75 * (hi[:2] - lo[:2])
    v = [
        [c[0] + sx * h[0], c[1] + sy * h[1], lo[2]]
        for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
    ]
    vis = p.createVisualShape(
        p.GEOM_MESH,
        vertices=v,
        indices=[0, 1, 2, 0, 2, 3],
        rgbaColor=[0.82, 0.84, 0.80, 1],
        physicsClientId=cid,
    )
    return p.createMultiBody(0, -1, vis, [0, 0, 0], physicsClientId=cid)


def _draw_path_depth_tested(rgb, depth, cam, T, xyz, color=(230, 30, 30)):
    """Draw the polyline ``xyz`` (n, 3) into ``rgb`` (H, W, 3): thick where it is in front of
    the rendered scene, thin and pale where the scene hides it (``depth`` (H, W), metric z).
    """
    import cv2  # heavy optional dependency (perception extra)

    uv, z = cam.project(T, xyz)
    h, w = depth.shape
    inside = (z > cam.near) & np.all(np.isfinite(uv), axis=1)
    iu = np.clip(np.round(uv[:, 0]), 0, w - 1).astype(int, copy=False) if len(uv) else uv
    iv = np.clip(np.round(uv[:, 1]), 0, h - 1).astype(int, copy=False) if len(uv) else uv
    scene_z = np.where(inside, depth[iv, iu], np.inf)
    scene_z = np.where(np.isfinite(scene_z), scene_z, np.inf)
    # A point on the drawn path is visible if nothing rendered is clearly in front of it
    # (1 % of the depth for the depth buffer's resolution, plus 5 cm).
    visible = inside & (z <= scene_z * 1.01 + 0.05)
    pale = tuple(int(0.45 * c + 0.55 * 255) for c in color)
    seg_ok = inside[:-1] & inside[1:]
    seg_vis = seg_ok & visible[:-1] & visible[1:]
    for mask, col, thick in ((seg_ok & ~seg_vis, pale, 1), (seg_vis, color, 2)):
        # Runs of consecutive drawable segments become one polyline each.
        edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
        runs = [uv[a : b + 1] for a, b in zip(edges[0::2], edges[1::2], strict=True)]
        pts = [np.round(r).astype(np.int32).reshape(-1, 1, 2) for r in runs if len(r) >= 2]
        if pts:
            cv2.polylines(rgb, pts, False, col, thick, cv2.LINE_AA)
    return rgb


def _hud(rgb, lines, alert=None):
    """Text lines in the top-left corner on a dark band; ``alert`` in red below them."""
    import cv2  # heavy optional dependency (perception extra)

    scale = max(0.4, rgb.shape[0] / 960)
    lh = int(22 * scale / 0.5)
    rows = list(lines) + ([alert] if alert else [])
    band = rgb[: lh * len(rows) + 8, : int(rgb.shape[1] * 0.62)]
    band[:] = (0.45 * band).astype(np.uint8)
    for i, text in enumerate(rows):
        col = (255, 80, 80) if alert and i == len(rows) - 1 else (255, 255, 255)
        cv2.putText(
            rgb, text, (6, lh * (i + 1)), cv2.FONT_HERSHEY_SIMPLEX, scale, col, 1, cv2.LINE_AA
        )
    return rgb


class DroneSimulation:
    """PyBullet world of a 3D :class:`retrieval.scenario.Scenario`; a context manager.

    Parameters
    ----------
    scenario : Scenario
        ``dim == 3``; its robot is the flown body.
    query_distance : float, optional
        Closest-point queries look this far (m); clearances are capped there. Default: the
        workspace diagonal (never capped inside the workspace).
    floor : bool
        Draw a (visual-only) floor under the workspace in renders.
    """

    def __init__(self, scenario, query_distance=None, floor=True):
        if getattr(scenario, "dim", None) != 3:
            raise ValidationError("scenario.dim", getattr(scenario, "dim", None), "expected 3")
        self.scenario = scenario
        if query_distance is None:
            span = np.subtract(scenario.workspace_upper, scenario.workspace_lower)
            query_distance = float(np.linalg.norm(span))
        self.query_distance = float(query_distance)
        self.floor = bool(floor)
        self.cid = None

    def __enter__(self):
        import pybullet as p  # heavy optional dependency (sim extra)

        self._p = p
        self.cid = p.connect(p.DIRECT)
        try:
            s = self.scenario
            self.obstacles = [
                _mesh_body(p, self.cid, o, [0.55, 0.65, 0.80, 1.0]) for o in s.obstacles
            ]
            self.drone = _mesh_body(
                p,
                self.cid,
                s.robot.with_pose(tuple(s.start[:3]), tuple(s.start[3:7])),
                [0.95, 0.3, 0.2, 1.0],
            )
            if self.floor:
                _floor_body(p, self.cid, s.workspace_lower, s.workspace_upper)
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        if self.cid is not None:
            self._p.disconnect(physicsClientId=self.cid)
            self.cid = None

    def set_pose(self, pose):
        pose = np.asarray(pose, float)
        self._p.resetBasePositionAndOrientation(
            self.drone,
            pose[:3].tolist(),
            (pose[3:7] / np.linalg.norm(pose[3:7])).tolist(),
            physicsClientId=self.cid,
        )

    @contextlib.contextmanager
    def parked(self):
        """The drone moved far out of the scene for the block, then put back."""
        pos, orn = self._p.getBasePositionAndOrientation(self.drone, physicsClientId=self.cid)
        self._p.resetBasePositionAndOrientation(
            self.drone, _PARK, (0, 0, 0, 1), physicsClientId=self.cid
        )
        try:
            yield
        finally:
            self._p.resetBasePositionAndOrientation(self.drone, pos, orn, physicsClientId=self.cid)

    def raycast(self, start, end):
        """First-hit fractions of the segments ``start -> end`` (k, 3) against the scene (k,).

        1 where nothing is hit. The drone is part of the scene: see :meth:`parked`.
        """
        p = self._p
        start, end = np.asarray(start, float), np.asarray(end, float)
        out = np.ones(len(start))
        # PyBullet caps one batch (MAX_RAY_INTERSECTION_BATCH_SIZE, 16384 in current builds).
        for a in range(0, len(start), 8192):
            hits = p.rayTestBatch(
                start[a : a + 8192].tolist(), end[a : a + 8192].tolist(), physicsClientId=self.cid
            )
            out[a : a + len(hits)] = [h[2] if h[0] >= 0 else 1.0 for h in hits]
        return out

    def default_view(self):
        lo, hi = np.array(self.scenario.workspace_lower), np.array(self.scenario.workspace_upper)
        c = (lo + hi) / 2
        span = float(np.linalg.norm(hi - lo))
        return ViewCamera(
            eye=tuple(c + np.array([0.9, -1.1, 0.8]) * span), target=tuple(c), fov_deg=40.0
        )

    def render_view(self, width=640, height=480, camera=None, path_xyz=None, depth_test=True):
        """An RGB render (H, W, 3) from ``camera`` (default: :meth:`default_view`), the path
        ``path_xyz`` (n, 3) drawn over it (depth-tested unless ``depth_test`` is False)."""
        spec = camera or self.default_view()
        cam = PinholeCamera(width, height, spec.fov_deg, near=0.05, far=200.0)
        T = spec.pose()
        rgb, depth, _ = render(self._p, self.cid, cam, T, self._p.ER_TINY_RENDERER)
        if path_xyz is not None and len(path_xyz) >= 2:
            if depth_test:
                rgb = _draw_path_depth_tested(rgb, depth, cam, T, np.asarray(path_xyz, float))
            else:
                uv, z = cam.project(T, path_xyz)
                uv[z <= 0] = np.nan
                rgb = draw_polyline(rgb, uv)
        return rgb

    def snapshot_png(self, path, width=640, height=480, camera=None, path_xyz=None):
        return write_png(path, self.render_view(width, height, camera, path_xyz))

    def _out_of_bounds(self, D):
        """Per pose: does the body reach outside the workspace box? Shape (m,) bool."""
        n = len(D)
        # The body's extent along each box axis (closed-form support function; the body is
        # centrally symmetric), as in retrieval.validation.check_path.
        body = SQArray.at_poses(self.scenario.robot, np.zeros((n, 3)), pose_rotations(D, 3))
        lo, hi = self.scenario.lower, self.scenario.upper
        out = np.zeros(n, bool)
        for k in range(3):
            e = np.zeros((n, 3))
            e[:, k] = 1.0
            h = body.support_values(e)
            out |= (D[:, k] + h > hi[k]) | (D[:, k] - h < lo[k])
        return out

    def _candidates(self, D):
        """Per pose, the obstacles that can be the nearest or touch: (m, n_obs) bool.

        Bounding spheres give a lower bound on each distance, the centre distance an upper
        bound (both centres lie inside their bodies); an obstacle whose lower bound exceeds
        the smallest upper bound cannot be the nearest.
        """
        obs = self.scenario.obstacles
        if not obs:
            return np.zeros((len(D), 0), bool)
        c = np.array([o.position for o in obs])
        r = np.array([o.bounding_radius for o in obs])
        gap = np.linalg.norm(D[:, None, :3] - c[None], axis=-1)
        lb = gap - r[None] - self.scenario.robot.bounding_radius
        return (lb <= gap.min(axis=1, keepdims=True)) & (lb <= self.query_distance)

    def fly(
        self,
        poses,
        *,
        speed=0.5,
        angular_speed=np.pi / 2,
        max_step=None,
        max_angle=0.035,
        video=None,
        hud=True,
    ):
        """Fly the body along ``poses`` (n, 7) rows ``[x, y, z, qx, qy, qz, qw]``.

        Parameters
        ----------
        poses : array-like, shape (n, 7)
        speed : float
            m/s along the path.
        angular_speed : float
            rad/s: a step takes the longer of its translation at ``speed`` and its rotation
            at this rate (a turn in place takes time too).
        max_step : float, optional
            Densification (m); default a quarter of the robot's shortest semi-axis.
        max_angle : float
            Densification (rad).
        video : path, dict or VideoSpec, optional
            ``VideoSpec.camera`` may be a :class:`ChaseCamera`.
        hud : bool
            Time, clearance and tilt printed on the video frames.

        Returns
        -------
        FlightReport
        """
        P = np.asarray(poses, float)
        if P.ndim != 2 or P.shape[1] != 7 or len(P) < 1 or not np.all(np.isfinite(P)):
            raise ValidationError("poses", f"shape {P.shape}", "expected finite (n >= 1, 7) rows")
        if np.any(np.linalg.norm(P[:, 3:], axis=1) < 1e-12):
            raise ValidationError("poses", "zero quaternion", "quaternions must be non-zero")
        for name, v in (("speed", speed), ("angular_speed", angular_speed)):
            if not (np.isfinite(v) and v > 0):
                raise ValidationError(name, v, "expected a positive finite rate")
        vspec = VideoSpec.coerce(video)
        t_wall = time.perf_counter()
        robot = self.scenario.robot
        if max_step is None:
            max_step = float(np.min(robot.axes)) / 4
        D = densify(P, 3, max_step=max_step, max_angle=max_angle)
        n = len(D)
        dt = np.maximum(
            np.linalg.norm(np.diff(D[:, :3], axis=0), axis=1) / speed,
            step_angles(D[:, 3:]) / angular_speed,
        )
        t = np.r_[0.0, np.cumsum(dt)]
        oob = self._out_of_bounds(D)
        cand = self._candidates(D)
        clear = np.full(n, self.query_distance)
        nearest = np.full(n, -1)
        contacts, open_ep = [], {}
        p, cid = self._p, self.cid

        writer = frames = views = None
        t_render = 0.0
        if vspec is not None:
            # Frame j shows the first pose at or after j / fps; the last pose is held.
            ft = np.arange(0.0, t[-1] + 1e-12, 1.0 / vspec.fps)
            frames = np.bincount(np.searchsorted(t, ft - 1e-12), minlength=n)[:n]
            frames[-1] += max(1, int(round(_HOLD_END_S * vspec.fps)))
            cam = vspec.camera
            if isinstance(cam, ChaseCamera):
                with self.parked():
                    views = cam.views(D[:, :3], robot.bounding_radius, self.raycast)
            path_xyz = densify(P, 3, max_step=4 * max_step, max_angle=np.pi)[:, :3]
            # Tilt: the angle of the body's shortest axis from the vertical (a flat drone
            # on its edge in a narrow gap: 90 degrees).
            short = int(np.argmin(robot.axes))
            axis_z = np.abs(pose_rotations(D, 3)[:, 2, short])
            tilt = np.degrees(np.arccos(np.clip(axis_z, 0.0, 1.0)))
            writer = VideoWriter(vspec)
        try:
            for k in range(n):
                self.set_pose(D[k])
                seen = set()
                for i in np.flatnonzero(cand[k]).tolist():
                    for c in p.getClosestPoints(
                        self.drone, self.obstacles[i], self.query_distance, physicsClientId=cid
                    ):
                        d = float(c[8]) + 2 * HULL_MARGIN
                        if d < clear[k]:
                            clear[k], nearest[k] = d, i
                        if d < 0:
                            seen.add(i)
                            if i in open_ep:
                                open_ep[i]["time_end"] = float(t[k])
                                open_ep[i]["depth"] = max(open_ep[i]["depth"], -d)
                            else:
                                e = {
                                    "body_a": "drone",
                                    "body_b": f"obstacle_{i}",
                                    "obstacle": i,
                                    "time": float(t[k]),
                                    "time_end": float(t[k]),
                                    "step": k,
                                    "depth": -d,
                                    "position": list(c[5]),
                                }
                                open_ep[i] = e
                                contacts.append(e)
                for i in list(open_ep):
                    if i not in seen:
                        del open_ep[i]
                if writer is not None and frames[k]:
                    t0 = time.perf_counter()
                    camera = cam
                    if views is not None:
                        camera = ViewCamera(tuple(views[0][k]), tuple(views[1][k]), cam.fov_deg)
                    img = self.render_view(
                        vspec.width,
                        vspec.height,
                        camera,
                        path_xyz if vspec.draw_path else None,
                    )
                    if hud:
                        alert = None
                        if seen:
                            alert = "CONTACT " + ", ".join(f"obstacle_{i}" for i in sorted(seen))
                        img = _hud(
                            img,
                            [
                                f"{self.scenario.name}  t {t[k]:5.2f} / {t[-1]:.2f} s",
                                f"clearance {clear[k]:6.3f} m   tilt {tilt[k]:4.1f} deg",
                            ],
                            alert,
                        )
                    for _ in range(int(frames[k])):
                        writer.add(img)
                    t_render += time.perf_counter() - t0
        except BaseException:
            if writer is not None:
                writer.close(keep=False)
            raise
        if writer is not None:
            t0 = time.perf_counter()
            writer.close()
            t_render += time.perf_counter() - t0
        kmin = int(np.argmin(clear)) if n else 0
        first_out = int(np.argmax(oob)) if oob.any() else None
        return FlightReport(
            success=not contacts and not oob.any(),
            contacts=tuple(contacts),
            min_clearance=float(clear[kmin]),
            min_clearance_obstacle=int(nearest[kmin]),
            out_of_bounds=bool(oob.any()),
            n_poses=int(n),
            sim_time_s=float(t[-1]),
            wall_time_s=float(time.perf_counter() - t_wall),
            video=None if writer is None else str(vspec.path),
            video_frames=0 if writer is None else int(writer.n_frames),
            out_of_bounds_time=None if first_out is None else float(t[first_out]),
            min_clearance_time=float(t[kmin]),
            render_time_s=float(t_render),
            poses=D,
            times=t,
            clearances=clear,
            nearest=nearest,
        )
