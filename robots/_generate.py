"""Seeded clutter generator and the exit check it relies on.

Exit check (:func:`check_exit`, a certificate for a disk, a necessary condition for the target):
the target's inscribed disk, of radius ``r = b + margin`` with ``b`` its minor semi-axis, is
swept over a grid of spacing ``h`` covering the workspace; a grid point is free when a lower
bound of its distance to every obstacle (:func:`clearance_field`, within 0.2 mm of the exact
value) and its distance to the walls are at least ``r + h / 2``, so the segment to a 4-neighbour
is collision-free for the disk. The scene passes
when the free component of the target's centre contains a point whose disk lies wholly past the
open front. Any motion of the target carries its inscribed disk along, so no exit for the disk
means none for the target; the converse is not guaranteed (turning may still be impossible),
which is why the generator also demands narrow passages and the planner's own check decides.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse, distances, pairwise_distances
from robots._mesh import (
    BLOB_IDS,
    MESH_KINDS,
    bounding_superellipse,
    footprint_ring,
    mesh_extent,
    mesh_footprint,
)
from robots._scene import SceneObject, ShelfScene, ShelfSpec
from robots._world import BOX_EPS, build_object, build_shelf, mesh_rest_quat, object_color

__all__ = [
    "ExitCheck",
    "check_exit",
    "clearance_field",
    "narrow_passages",
    "generate_scene",
    "settle_scene",
]


@dataclass(frozen=True)
class ExitCheck:
    """Result of :func:`check_exit`.

    Attributes
    ----------
    feasible : bool
    radius : float
        Disk radius used (m).
    resolution : float
        Grid spacing (m).
    exit_point : tuple or None
        A free grid point past the front reachable from the start.
    n_free : int
        Free grid points in the start's component.
    reason : str or None
    """

    feasible: bool
    radius: float
    resolution: float
    exit_point: tuple | None
    n_free: int
    reason: str | None = None


def check_exit(scene, margin=0.0005, resolution=0.001):
    """Flood-fill exit check for the target's inscribed disk (see the module docstring)."""
    t = scene.target_object.footprint
    r = min(t.a, t.b) + float(margin)
    rr = r + resolution / 2
    (x0, y0), (x1, y1) = scene.workspace()
    sh = scene.shelf
    xs = np.arange(x0 + rr, x1 - rr + 1e-12, resolution)
    ys = np.arange(y0 + rr, y1 - rr + 1e-12, resolution)
    if len(xs) < 2 or len(ys) < 1:
        return ExitCheck(False, r, resolution, None, 0, "workspace narrower than the disk")
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pts = np.c_[X.ravel(), Y.ravel()]
    d = clearance_field([o.footprint for o in scene.obstacles], pts, upper=rr + resolution)
    free = (d >= rr).reshape(X.shape)
    labels, _ = ndimage.label(free)
    i = int(np.clip(np.round((t.center[0] - xs[0]) / resolution), 0, len(xs) - 1))
    j = int(np.clip(np.round((t.center[1] - ys[0]) / resolution), 0, len(ys) - 1))
    lab = labels[i, j]
    if lab == 0:
        return ExitCheck(False, r, resolution, None, 0, "the target's centre cell is not free")
    comp = labels == lab
    outside = comp & (X - rr > sh.x_max)
    if not outside.any():
        return ExitCheck(False, r, resolution, None, int(comp.sum()), "no way out for the disk")
    k = np.argwhere(outside)[0]
    return ExitCheck(True, r, resolution, (float(X[tuple(k)]), float(Y[tuple(k)])), int(comp.sum()))


def clearance_field(shapes, points, spacing=2e-4, upper=np.inf):
    """Lower bounds on the distance from each point (n, 2) to the nearest shape, shape (n,).

    Each boundary is sampled every ``spacing`` metres at most (arc-uniform plus normal-uniform
    samples, so corners are kept); the distance to the nearest sample, minus ``spacing``, is a
    lower bound on the true distance (within 0.2 mm of it); points inside a shape get 0. A KD-tree
    makes this fast enough for dense grids (``point_distances`` is exact but runs GJK per point).
    Distances beyond ``upper`` come back as ``inf`` (faster queries when only a threshold
    matters).
    """
    pts = np.asarray(points, float)
    if not shapes:
        return np.full(len(pts), np.inf)
    rings = []
    for s in shapes:
        n = int(np.ceil(4 * (s.a + s.b) / spacing))  # 4 (a + b) bounds the perimeter
        rings.append(s.to_world(footprint_ring(s, n_arc=n, n_normal=512)))
    bound = upper + spacing if np.isfinite(upper) else np.inf
    d, _ = cKDTree(np.concatenate(rings)).query(pts, distance_upper_bound=bound, workers=-1)
    d = np.maximum(d - spacing, 0.0)
    for s in shapes:
        lo, hi = s.bounds()
        near = np.all((pts >= lo) & (pts <= hi), axis=1)
        if near.any():
            idx = np.nonzero(near)[0]
            d[idx[s.contains(pts[idx])]] = 0.0
    return d


def narrow_passages(scene, width=None):
    """Obstacle pairs whose gap is positive but below ``width`` (default: the target's minor
    width ``2 b``), as ``[(name_i, name_j, gap_m), ...]`` sorted by gap."""
    obst = scene.obstacles
    if len(obst) < 2:
        return []
    t = scene.target_object.footprint
    w = 2 * min(t.a, t.b) if width is None else float(width)
    pairs, res = pairwise_distances([o.footprint for o in obst])
    out = [
        (obst[i].name, obst[j].name, float(g))
        for (i, j), g in zip(pairs, res.distance, strict=True)
        if 0 < g < w
    ]
    return sorted(out, key=lambda e: e[2])


def _inside(shape, shelf, gap):
    lo, hi = shape.bounds()
    return (
        lo[0] >= shelf.x_min + gap
        and hi[0] <= shelf.x_max - gap
        and lo[1] >= shelf.y_min + gap
        and hi[1] <= shelf.y_max - gap
    )


def _min_gap(shape, others):
    if not others:
        return np.inf
    res = distances([shape] * len(others), others)
    return float(np.min(res.distance))


def settle_scene(scene, duration=0.5, time_step=1 / 240):
    """Let the objects settle under gravity in PyBullet (no arm); returns the settled scene
    and the largest displacement (m) any object made."""
    import pybullet as p  # heavy optional dependency (sim extra)

    cid = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(time_step, physicsClientId=cid)
        build_shelf(p, cid, scene.shelf)
        bodies = [
            build_object(p, cid, o, scene.shelf.z_board, object_color(i), z_offset=0.001)
            for i, o in enumerate(scene.objects)
        ]
        for _ in range(int(round(duration / time_step))):
            p.stepSimulation(physicsClientId=cid)
        objs, moved = [], 0.0
        for o, b in zip(scene.objects, bodies, strict=True):
            pos, quat = p.getBasePositionAndOrientation(b, physicsClientId=cid)
            x0, y0 = o.pose[:2]
            moved = max(moved, float(np.hypot(pos[0] - x0, pos[1] - y0)))
            if o.kind == "mesh":
                # The full settled pose: a mesh may tilt as it settles, and its footprint is
                # the projection at that pose.
                objs.append(o.with_pose3d(pos, quat))
                continue
            yaw = float(Rotation.from_quat(quat).as_euler("ZYX")[0])
            objs.append(o.with_pose(pos[0], pos[1], yaw))
    finally:
        p.disconnect(physicsClientId=cid)
    return scene.with_objects(objs), moved


def _random_shape(rng, kind):
    if kind == "cylinder":
        r = rng.uniform(0.025, 0.045)
        return r, r, 1.0
    a, b = rng.uniform(0.025, 0.05, size=2)
    eps = BOX_EPS if kind == "box" else rng.uniform(0.1, 1.5)
    return a, b, eps


OBJECT_MIXES = ("sq", "mesh", "mixed")
# Probability that a neighbour is a mesh object, per mix.
_MESH_PROBABILITY = {"sq": 0.0, "mesh": 1.0, "mixed": 0.5}
# Largest horizontal extent of a mesh object (m): the size range of the superellipse
# obstacles (semi-axes 2.5-5 cm, so 5-10 cm across), a little smaller at the top so that
# elongated meshes (jenga block, domino) do not outgrow them.
MESH_EXTENT = (0.05, 0.09)
# The jenga block lies flat (3:1:0.6): at the common extents it would be 1-1.6 cm tall, of
# which the perception height threshold (8-10 mm) leaves almost nothing; drawn longer, it is
# 1.8-2.6 cm tall, like a real block on its side.
_MESH_EXTENT_KIND = {"jenga": (0.09, 0.13)}


def _draw_mesh(rng_m):
    """A mesh name and scale for one neighbour (from the mesh stream ``rng_m``)."""
    kind = MESH_KINDS[int(rng_m.integers(len(MESH_KINDS)))]
    mesh = f"blob/{int(rng_m.choice(BLOB_IDS)):03d}" if kind == "blob" else kind
    rest = mesh_rest_quat(mesh)
    lo, hi = _MESH_EXTENT_KIND.get(kind, MESH_EXTENT)
    scale = float(rng_m.uniform(lo, hi)) / mesh_extent(mesh, rest)
    return mesh, scale, rest


def _mesh_at(name, mesh, scale, rest, centre, theta, z_board):
    """The mesh object whose bounding superellipse at rest (body at the origin, yaw 0),
    turned by ``theta`` and moved to ``centre``, is where the drawn shape was; resting 1 mm
    above the board (it settles onto it)."""
    polys, (z_low, _) = mesh_footprint(mesh, scale, (0.0, 0.0, 0.0), rest)
    e0 = bounding_superellipse(polys)
    yaw = float(theta) - e0.theta
    c, s = np.cos(yaw), np.sin(yaw)
    off = np.array([[c, -s], [s, c]]) @ np.asarray(e0.center)
    xy = np.asarray(centre, float) - off
    quat = (Rotation.from_euler("z", yaw) * Rotation.from_quat(rest)).as_quat()
    return SceneObject.from_mesh(name, mesh, scale, (xy[0], xy[1], z_board - z_low + 0.001), quat)


def generate_scene(
    seed,
    n_objects=8,
    shelf=None,
    narrow_fraction=0.5,
    max_tries=400,
    settle=True,
    name=None,
    objects="mixed",
):
    """A seeded cluttered shelf with a target that has a way out.

    Parameters
    ----------
    seed : int
    n_objects : int
        Obstacles besides the target (1..20).
    shelf : ShelfSpec, optional
        Default: the default scene's shelf.
    narrow_fraction : float
        Probability that a new obstacle is placed next to an existing one with a gap drawn
        below the target's minor width (these make the narrow passages).
    max_tries : int
        Whole-scene attempts before giving up.
    settle : bool
        Settle the objects in PyBullet and keep the settled poses.
    objects : {"sq", "mesh", "mixed"}
        The neighbours: superellipse prisms, boxes and cylinders only (``"sq"``: the scenes
        of earlier versions, draw for draw), ``pybullet_data`` meshes only (``"mesh"``), or
        each a mesh with probability 1/2 (``"mixed"``, the default). Meshes are drawn from
        :data:`robots._mesh.MESH_KINDS` with equal probability (``blob``: random_urdfs
        000-499), scaled to a largest horizontal extent in :data:`MESH_EXTENT`, at their
        resting orientation (:func:`robots._world.mesh_rest_quat`) and a drawn yaw. The
        target is always a superellipse prism.

    Properties guaranteed (checked, else the attempt is redrawn): footprints inside the walls
    and pairwise >= 2 mm apart (>= 4 mm from the target); at least one obstacle pair with a gap
    below the target's minor width (:func:`narrow_passages`); :func:`check_exit` feasible; and
    with ``settle`` the settled scene satisfies all of this again (objects moved < 1 mm).

    Returns
    -------
    ShelfScene
    """
    if int(n_objects) != n_objects or not 1 <= n_objects <= 20:
        raise ValidationError("n_objects", n_objects, "expected an integer in 1..20")
    if not 0 <= narrow_fraction <= 1:
        raise ValidationError("narrow_fraction", narrow_fraction, "expected a probability")
    if objects not in OBJECT_MIXES:
        raise ValidationError("objects", objects, f"expected one of {OBJECT_MIXES}")
    seed = int(seed)
    rng = np.random.default_rng(seed)
    # Meshes come from their own stream, so that "sq" scenes are those of earlier versions.
    rng_m = np.random.default_rng([seed, 1])
    p_mesh = _MESH_PROBABILITY[objects]
    shelf = shelf or ShelfSpec()
    kinds = ("superellipse", "box", "cylinder")
    for _attempt in range(int(max_tries)):
        ta, tb = rng.uniform(0.030, 0.040), rng.uniform(0.009, 0.012)
        teps = rng.uniform(0.4, 1.2)
        tx = rng.uniform(shelf.x_min + ta + 0.005, shelf.x_min + 0.3 * shelf.depth)
        ty = rng.uniform(shelf.y_min + ta + 0.005, shelf.y_max - ta - 0.005)
        target = Superellipse(ta, tb, teps, (tx, ty), rng.uniform(-np.pi, np.pi))
        if not _inside(target, shelf, 0.002):
            continue
        shapes, kinds_out, meshes = [], [], []
        for _ in range(50 * n_objects):
            if len(shapes) == n_objects:
                break
            kind = str(rng.choice(kinds, p=[0.6, 0.2, 0.2]))
            a, b, eps = _random_shape(rng, kind)
            th = 0.0 if kind == "cylinder" else rng.uniform(-np.pi, np.pi)
            mesh = None
            if p_mesh > 0 and rng_m.random() < p_mesh:
                mesh = _draw_mesh(rng_m)
                e0 = _mesh_at("m", *mesh, (0.0, 0.0), 0.0, shelf.z_board).footprint
                a, b, eps, kind = e0.a, e0.b, e0.eps, "mesh"
                th = rng.uniform(-np.pi, np.pi)
            if shapes and rng.random() < narrow_fraction:
                j = int(rng.integers(len(shapes)))
                gap = rng.uniform(0.003, 2 * tb - 0.002)
                ang = rng.uniform(-np.pi, np.pi)
                u = np.array([np.cos(ang), np.sin(ang)])
                c = np.asarray(shapes[j].center) + u * (shapes[j].bounding_radius + max(a, b))
                s = Superellipse(a, b, eps, tuple(c), th)
                for _k in range(4):  # slide along u until the gap is what was drawn
                    g = _min_gap(s, [shapes[j]])
                    c = c + u * (gap - g)
                    s = Superellipse(a, b, eps, tuple(c), th)
            else:
                x = rng.uniform(shelf.x_min + 0.25 * shelf.depth, shelf.x_max)
                y = rng.uniform(shelf.y_min, shelf.y_max)
                s = Superellipse(a, b, eps, (x, y), th)
            if mesh is not None:
                # The mesh placed where the drawn shape is; its own bounding superellipse
                # (recomputed at that pose) is what the gaps are checked on.
                mobj = _mesh_at(f"obj_{len(shapes)}", *mesh, s.center, s.theta, shelf.z_board)
                s = mobj.footprint
            if not _inside(s, shelf, 0.002):
                continue
            if _min_gap(s, shapes) < 0.002 or _min_gap(s, [target]) < 0.004:
                continue
            shapes.append(s)
            kinds_out.append(kind)
            meshes.append(None if mesh is None else mobj)
        if len(shapes) < n_objects:
            continue
        objs = [SceneObject("target", target, 0.33)]
        for i, (s, k, m) in enumerate(zip(shapes, kinds_out, meshes, strict=True)):
            # The height is drawn for every neighbour (meshes too), so that the main stream
            # does not depend on which neighbours are meshes.
            h = float(rng.uniform(0.26, 0.31))
            objs.append(m if m is not None else SceneObject(f"obj_{i}", s, h, k))
        scene = ShelfScene(
            shelf=shelf,
            objects=tuple(objs),
            target="target",
            seed=seed,
            name=name or f"generated-{seed}",
            meta={} if objects == "sq" else {"objects": objects},
        )
        if not narrow_passages(scene) or not check_exit(scene).feasible:
            continue
        if settle:
            settled, moved = settle_scene(scene)
            if moved > 1e-3:
                continue
            settled_obst = [o.footprint for o in settled.obstacles]
            if _min_gap(settled.target_object.footprint, settled_obst) < 0.003:
                continue
            if not narrow_passages(settled) or not check_exit(settled).feasible:
                continue
            scene = settled
        return scene
    raise ValidationError(
        "seed", seed, f"no valid scene with {n_objects} objects in {max_tries} attempts"
    )
