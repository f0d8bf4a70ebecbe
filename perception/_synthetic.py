"""Analytic depth rendering of superellipse prisms on a shelf plane (NumPy, no simulator).

Used by the tests and the synthetic mode of the benchmark: every pixel ray of a pinhole camera is
intersected exactly with the shelf plane ``z = 0`` and with each prism
``{(x, y, z) : gauge(x, y) <= 1, 0 <= z <= height}``. A prism is convex, so a ray enters it at most
once; the entry is found in closed form for the top face and by bisection on the (convex) gauge
along the ray for the side walls.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse, distance, gauge_local, look_at_pose

__all__ = [
    "Prism",
    "look_at_pose",
    "default_intrinsics",
    "render_prisms",
    "add_depth_noise",
    "random_prisms",
    "WRIST_DEPTH_NOISE",
]


@dataclass(frozen=True)
class Prism:
    """A vertical prism standing on the plane ``z = 0``.

    Parameters
    ----------
    footprint : Superellipse
        Outline in world ``xy``.
    height : float
        Top at ``z = height`` (> 0).
    """

    footprint: Superellipse
    height: float


def default_intrinsics(width=640, height=480, fov_y_deg=60.0):
    """Pinhole intrinsics of a camera with square pixels and a vertical field of view.

    Returns
    -------
    K : ndarray, shape (3, 3)
    """
    f = 0.5 * height / np.tan(0.5 * np.deg2rad(fov_y_deg))
    return np.array([[f, 0.0, 0.5 * width - 0.5], [0.0, f, 0.5 * height - 0.5], [0.0, 0.0, 1.0]])


def _pixel_rays(K, T, width, height):
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    cam = np.stack(
        [(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1
    ).reshape(-1, 3)
    # Directions scaled so that the camera-z component is 1: ray parameter t == z-depth.
    dirs = cam @ T[:3, :3].T
    return dirs, T[:3, 3]


def _gauge_on_ray(fp, o_xy, d_xy, t):
    p = o_xy + t[:, None] * d_xy
    local = (p - fp.position) @ fp.rotation
    return gauge_local(local / fp.axes, np.broadcast_to(fp.eps_array, (len(t), 2)))


def _prism_entry(prism, origin, dirs, t_floor):
    """Entry depth of each ray into the prism (inf where it misses), shape (n,)."""
    fp = prism.footprint
    n = len(dirs)
    t_hit = np.full(n, np.inf)
    dz = dirs[:, 2]
    down = dz < -1e-12
    # Cull: only rays whose xy segment between the top and the floor passes near the shape.
    t_top = np.where(down, (prism.height - origin[2]) / np.where(down, dz, -1.0), np.inf)
    t_top = np.maximum(t_top, 0.0)
    t_bot = np.minimum(t_floor, np.where(down, -origin[2] / np.where(down, dz, -1.0), np.inf))
    ok = down & (t_top < t_bot)
    p0 = origin[:2] + t_top[:, None] * dirs[:, :2]
    p1 = origin[:2] + np.where(np.isfinite(t_bot), t_bot, t_top)[:, None] * dirs[:, :2]
    r = fp.bounding_radius
    c = fp.position
    seg = p1 - p0
    w = np.einsum("ij,ij->i", seg, seg)
    s = np.clip(np.einsum("ij,ij->i", c - p0, seg) / np.maximum(w, 1e-300), 0.0, 1.0)
    closest = p0 + s[:, None] * seg
    ok &= np.linalg.norm(closest - c, axis=1) <= r * 1.001
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return t_hit
    d_xy, ta, tb = dirs[idx, :2], t_top[idx], t_bot[idx]
    o_xy = origin[:2]
    ga = _gauge_on_ray(fp, o_xy, d_xy, ta)
    on_top = ga <= 1.0
    t_hit[idx[on_top]] = ta[on_top]
    rest = ~on_top
    idx, d_xy, ta, tb = idx[rest], d_xy[rest], ta[rest], tb[rest]
    if idx.size == 0:
        return t_hit
    # Minimum of the convex gauge along the segment (golden section), then the entry root.
    lo, hi = ta.copy(), tb.copy()
    g = (np.sqrt(5.0) - 1.0) / 2.0
    for _ in range(48):
        m1 = hi - g * (hi - lo)
        m2 = lo + g * (hi - lo)
        f1 = _gauge_on_ray(fp, o_xy, d_xy, m1)
        f2 = _gauge_on_ray(fp, o_xy, d_xy, m2)
        left = f1 < f2
        hi = np.where(left, m2, hi)
        lo = np.where(left, lo, m1)
    tmin = 0.5 * (lo + hi)
    inside = _gauge_on_ray(fp, o_xy, d_xy, tmin) <= 1.0
    idx, d_xy, ta, tmin = idx[inside], d_xy[inside], ta[inside], tmin[inside]
    lo, hi = ta, tmin
    for _ in range(48):
        mid = 0.5 * (lo + hi)
        outside = _gauge_on_ray(fp, o_xy, d_xy, mid) > 1.0
        lo = np.where(outside, mid, lo)
        hi = np.where(outside, hi, mid)
    t_hit[idx] = hi
    return t_hit


def render_prisms(
    prisms,
    intrinsics,
    camera_pose,
    width=640,
    height=480,
    shelf_lower=(-np.inf, -np.inf),
    shelf_upper=(np.inf, np.inf),
    return_labels=False,
):
    """Metric z-depth image of prisms on the shelf plane ``z = 0``.

    Parameters
    ----------
    prisms : sequence of Prism
    intrinsics : array-like, shape (3, 3)
    camera_pose : array-like, shape (4, 4)
        ``world_from_camera``, OpenCV convention.
    width, height : int
    shelf_lower, shelf_upper : array-like, shape (2,)
        Rectangle of the shelf board in world ``xy``; rays that miss it and every prism are NaN.
    return_labels : bool
        Also return the index of the prism seen by each pixel (-1: shelf, -2: nothing).

    Returns
    -------
    depth : ndarray, shape (height, width), float32
    labels : ndarray, shape (height, width), int32
        Only if ``return_labels``.
    """
    K = np.asarray(intrinsics, float)
    T = np.asarray(camera_pose, float)
    if K.shape != (3, 3) or T.shape != (4, 4):
        raise ValidationError("intrinsics/camera_pose", (K.shape, T.shape), "expected (3,3), (4,4)")
    dirs, origin = _pixel_rays(K, T, int(width), int(height))
    dz = dirs[:, 2]
    down = dz < -1e-12
    t_floor = np.where(down, -origin[2] / np.where(down, dz, -1.0), np.inf)
    floor_xy = origin[:2] + np.where(np.isfinite(t_floor), t_floor, 0.0)[:, None] * dirs[:, :2]
    on_shelf = (
        np.isfinite(t_floor)
        & np.all(floor_xy >= np.asarray(shelf_lower), axis=1)
        & np.all(floor_xy <= np.asarray(shelf_upper), axis=1)
    )
    best = np.where(on_shelf, t_floor, np.inf)
    label = np.where(on_shelf, -1, -2).astype(np.int32)
    for k, prism in enumerate(prisms):
        t = _prism_entry(prism, origin, dirs, t_floor)
        closer = t < best
        best = np.where(closer, t, best)
        label[closer] = k
    depth = np.where(np.isfinite(best), best, np.nan).astype(np.float32)
    depth = depth.reshape(int(height), int(width))
    if return_labels:
        return depth, label.reshape(int(height), int(width))
    return depth


# Depth noise (z, 1 sigma, m) of a wrist RGB-D sensor at shelf range, the default of episodes
# and benchmarks. The Kinova Gen3's wrist module carries an Intel RealSense D410 (active
# stereo, baseline B = 55 mm, f = 640 px at 1280x720); stereo depth RMS error grows as
# z^2 * d / (f * B) with a subpixel disparity error d of about 0.08 px (Intel's figure for
# well-textured scenes), i.e. 1.8 mm at the 0.9 m from the observation pose to the board
# (the shelf's objects are at 0.6-1.1 m): 2 mm, applied uniformly to every pixel (the model
# of add_depth_noise; pessimistic for the nearer tops).
WRIST_DEPTH_NOISE = 0.002


def add_depth_noise(depth, sigma=0.0, dropout=0.0, rng=None):
    """Gaussian z-noise (metres) and random missing pixels (set to NaN).

    Parameters
    ----------
    depth : ndarray, shape (H, W)
    sigma : float
    dropout : float
        Fraction of pixels dropped.
    rng : numpy.random.Generator
    """
    rng = np.random.default_rng(rng)
    out = np.array(depth, dtype=np.float32, copy=True)
    if sigma > 0:
        out += rng.normal(0.0, sigma, out.shape).astype(np.float32)
    if dropout > 0:
        out[rng.random(out.shape) < dropout] = np.nan
    return out


def random_prisms(rng, n_objects=8, lower=(-0.25, -0.15), upper=(0.25, 0.15), gap=0.005):
    """Random non-overlapping prisms (rejection sampling on the exact distance).

    Semi-axes 1-5 cm (aspect up to 5), ``eps`` in [0.1, 1.9], heights 4-15 cm.

    Parameters
    ----------
    rng : numpy.random.Generator
    n_objects : int
    lower, upper : array-like, shape (2,)
        Region of the centres.
    gap : float
        Minimum distance between footprints (m).

    Returns
    -------
    list of Prism
    """
    out = []
    for _ in range(200 * n_objects):
        if len(out) == n_objects:
            break
        a = rng.uniform(0.012, 0.05)
        b = a / rng.uniform(1.0, 5.0)
        b = max(b, 0.01)
        fp = Superellipse(
            a,
            b,
            rng.uniform(0.1, 1.9),
            tuple(rng.uniform(lower, upper)),
            rng.uniform(-np.pi, np.pi),
        )
        if all(distance(fp, o.footprint)[0] >= gap for o in out):
            out.append(Prism(fp, float(rng.uniform(0.04, 0.15))))
    return out
