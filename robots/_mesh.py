"""Triangle meshes of superellipse prisms and superquadrics (numpy only).

A convex collision hull built from boundary samples lies *inside* the true shape; its error is
the largest gap between the two support functions (for convex bodies that is the Hausdorff
distance). Samples spaced evenly in arc length leave large gaps at the sharp corners of box-like
superellipses (small ``eps``), samples evenly spaced in *normal angle* (support points of evenly
spaced directions) leave gaps on the flat sides; the union of both keeps the error far below
0.5 mm for the shapes we use (measured in ``tests/test_robots_world.py``).
"""

from __future__ import annotations

import os

import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse, Superquadric

__all__ = [
    "footprint_ring",
    "prism_mesh",
    "superquadric_mesh",
    "hull_support_error",
    "MESH_KINDS",
    "BLOB_IDS",
    "mesh_kind",
    "mesh_file",
    "mesh_frame",
    "mesh_extent",
    "mesh_world_parts",
    "mesh_footprint",
    "bounding_superellipse",
]


def footprint_ring(shape, n_arc=160, n_normal=160):
    """Boundary points of a superellipse in its *local* frame, ordered counter-clockwise.

    Parameters
    ----------
    shape : Superellipse
    n_arc, n_normal : int
        Points evenly spaced in arc length and in outward normal angle.

    Returns
    -------
    ndarray, shape (m, 2)
    """
    local = Superellipse(shape.a, shape.b, shape.eps)
    arc = local.sample_boundary(n_arc)
    phi = np.linspace(-np.pi, np.pi, n_normal, endpoint=False)
    _, nrm = local.support(np.stack([np.cos(phi), np.sin(phi)], -1))
    pts = np.concatenate([arc, nrm])
    ang = np.arctan2(pts[:, 1] / shape.b, pts[:, 0] / shape.a)
    pts = pts[np.argsort(ang)]
    keep = np.ones(len(pts), bool)
    keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-7
    return pts[keep]


def prism_mesh(shape, height, **ring_kw):
    """Closed triangle mesh of the prism over a superellipse, centred at its mid-height.

    Returns
    -------
    vertices : ndarray, shape (2 m, 3)
        Local frame (footprint centre at the origin, z from ``-height/2`` to ``height/2``).
    indices : ndarray, shape (k, 3) of int
        Counter-clockwise (outward) triangles.
    """
    ring = footprint_ring(shape, **ring_kw)
    m = len(ring)
    h = height / 2
    v = np.concatenate([np.c_[ring, np.full(m, -h)], np.c_[ring, np.full(m, h)]])
    i = np.arange(m)
    j = (i + 1) % m
    side = np.concatenate([np.c_[i, j, j + m], np.c_[i, j + m, i + m]])
    fan = np.arange(1, m - 1)
    top = np.c_[np.full(m - 2, m), fan + m, fan + 1 + m]
    bottom = np.c_[np.zeros(m - 2, int), fan + 1, fan]
    return v, np.concatenate([side, top, bottom]).astype(int)


def superquadric_mesh(shape, n_lat=24, n_lon=48):
    """Triangle mesh of a superquadric's surface in its local frame.

    Vertices are support points of directions on a latitude-longitude grid (dense where the
    normal turns fast, so corners of box-like shapes are kept) plus the two poles.

    Returns
    -------
    vertices : ndarray, shape (n_lat * n_lon + 2, 3)
    indices : ndarray, shape (k, 3) of int
    """
    local = Superquadric(shape.semi_axes, shape.eps1, shape.eps2)
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 2)[1:-1]
    lon = np.linspace(-np.pi, np.pi, n_lon, endpoint=False)
    L, G = np.meshgrid(lat, lon, indexing="ij")
    d = np.stack([np.cos(L) * np.cos(G), np.cos(L) * np.sin(G), np.sin(L)], -1).reshape(-1, 3)
    d = np.concatenate([d, [[0, 0, -1.0], [0, 0, 1.0]]])
    _, v = local.support(d)
    tris = []
    for r in range(n_lat - 1):
        a = r * n_lon + np.arange(n_lon)
        b = r * n_lon + (np.arange(n_lon) + 1) % n_lon
        tris += [np.c_[a, b, b + n_lon], np.c_[a, b + n_lon, a + n_lon]]
    south, north = n_lat * n_lon, n_lat * n_lon + 1
    first = np.arange(n_lon)
    last = (n_lat - 1) * n_lon + np.arange(n_lon)
    tris.append(np.c_[np.full(n_lon, south), (first + 1) % n_lon, first])
    tris.append(np.c_[np.full(n_lon, north), last, (n_lat - 1) * n_lon + (first + 1) % n_lon])
    return v, np.concatenate(tris).astype(int)


def hull_support_error(shape, points, n_dirs=4096):
    """Largest support-function gap between a 2D shape and the convex hull of ``points``.

    Parameters
    ----------
    shape : Superellipse
        In the same frame as the points.
    points : ndarray, shape (m, 2)

    Returns
    -------
    float
        ``max_u (h_shape(u) - h_points(u))`` over ``n_dirs`` directions (m).
    """
    phi = np.linspace(-np.pi, np.pi, n_dirs, endpoint=False)
    u = np.stack([np.cos(phi), np.sin(phi)], -1)
    h_true, _ = shape.support(u)
    h_pts = (np.asarray(points) @ u.T).max(axis=0)
    return float(np.max(np.abs(h_true - h_pts)))


# -- mesh objects from pybullet_data ------------------------------------------------------------
# Shelf objects made of triangle meshes that ship with pybullet (``pybullet_data``). Each is
# used as a union of convex parts: the VHACD decomposition where pybullet_data has one (mug,
# duck, lego; teddy and the random_urdfs blobs are stored as such), the mesh itself where it is
# convex (jenga block, domino, soccer ball). The same parts are the collision shape (Bullet
# makes one convex hull per part of an OBJ file) and what the camera sees, so the object that
# is perceived is the object that collides, and its footprint (the vertical projection onto
# the board) is exactly the union of the parts' projected hulls.
MESH_KINDS = ("mug", "duck", "teddy", "lego", "jenga", "domino", "soccerball", "blob")
# random_urdfs 000-499 are the development and test blobs (500-999 stay unseen); blob 168's
# file has NaN vertices.
BLOB_IDS = tuple(i for i in range(500) if i != 168)
_MESH_FILES = {
    "mug": "objects/mug_col.obj",
    "duck": "duck_vhacd.obj",
    "teddy": "teddy2_VHACD_CHs.obj",
    "lego": "lego/lego_vhacd.obj",
    "jenga": "jenga/jenga.obj",
    "domino": "domino/domino.obj",
    "soccerball": "soccerball.obj",
}
# Rotation (roll about x, rad) that stands each mesh up before it is dropped: the duck and
# the lego brick are modelled y-up (the brick's URDF turns it by the same angle).
_UPRIGHT_ROLL = {"duck": np.pi / 2, "lego": np.pi / 2}
# Per-axis factors of the unit-cube jenga mesh (its URDF's scale): a 3:1:0.6 block.
_AXIS_SCALE = {"jenga": (0.15, 0.05, 0.03)}


def mesh_kind(mesh):
    """The kind (one of :data:`MESH_KINDS`) of a mesh name: ``"duck"``, ``"blob/123"``..."""
    if not isinstance(mesh, str):
        raise ValidationError("mesh", mesh, f"expected one of {MESH_KINDS} or 'blob/NNN'")
    if mesh in _MESH_FILES:
        return mesh
    head, _, num = mesh.partition("/")
    if head == "blob" and num.isdigit() and len(num) == 3 and int(num) < 1000:
        return "blob"
    raise ValidationError("mesh", mesh, f"expected one of {MESH_KINDS[:-1]} or 'blob/NNN'")


def mesh_file(mesh):
    """Path of a mesh's OBJ file in ``pybullet_data``."""
    import pybullet_data  # optional (sim extra): mesh files only

    kind = mesh_kind(mesh)
    rel = _MESH_FILES.get(mesh)
    if kind == "blob":
        num = mesh.split("/")[1]
        rel = f"random_urdfs/{num}/{num}.obj"
    return os.path.join(pybullet_data.getDataPath(), rel)


def _read_obj_parts(path):
    """Vertices of each object (``o`` group) of an OBJ file, list of (n_i, 3) arrays.

    A part's vertices are those its faces use (OBJ indices are global to the file, and
    vertex lists need not follow their ``o`` line).
    """
    verts, groups, cur = [], [], []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                verts.append(line.split()[1:4])
            elif line.startswith("f "):
                for tok in line.split()[1:]:
                    i = int(tok.split("/")[0])
                    cur.append(i - 1 if i > 0 else len(verts) + i)
            elif line.startswith("o ") and cur:
                groups.append(cur)
                cur = []
    if cur:
        groups.append(cur)
    V = np.asarray(verts, float)
    parts = [V[np.unique(g)] for g in groups]
    return [p for p in parts if len(p) >= 4]


_PARTS_CACHE = {}


def mesh_frame(mesh):
    """A mesh's parts in its body frame at unit scale, and the frame's placement.

    The body frame is the mesh stood up (:data:`_UPRIGHT_ROLL`), per-axis scaled
    (:data:`_AXIS_SCALE`) and centred on its volume centroid (hull volumes of the parts), so
    that the simulator's base frame (its centre of mass) is the frame the scene stores.

    Returns
    -------
    parts : list of ndarray, each shape (n_i, 3)
        Part vertices in the body frame (unit scale: multiply by the object's scale).
    file_rotation : ndarray, shape (3, 3)
        Rotation of the OBJ file's frame in the body frame.
    file_offset : ndarray, shape (3,)
        Position of the file's origin in the body frame, at unit scale.
    axis_scale : ndarray, shape (3,)
        Per-axis factors applied to the file's coordinates.
    volume : float
        Summed part hull volume at unit scale (m^3).
    """
    if mesh in _PARTS_CACHE:
        return _PARTS_CACHE[mesh]
    raw = _read_obj_parts(mesh_file(mesh))
    k = np.asarray(_AXIS_SCALE.get(mesh_kind(mesh), (1.0, 1.0, 1.0)), float)
    roll = _UPRIGHT_ROLL.get(mesh_kind(mesh), 0.0)
    c, s = np.cos(roll), np.sin(roll)
    R = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    parts = [(p * k) @ R.T for p in raw]
    vols, cents = [], []
    for p in parts:
        try:
            h = ConvexHull(p)
            vols.append(h.volume)
            cents.append(p[h.vertices].mean(axis=0))
        except Exception:  # noqa: BLE001 - a flat part has no volume
            vols.append(0.0)
            cents.append(p.mean(axis=0))
    vols = np.asarray(vols)
    centroid = (
        (vols[:, None] * np.asarray(cents)).sum(0) / vols.sum()
        if vols.sum() > 0
        else np.concatenate(parts).mean(0)
    )
    parts = [p - centroid for p in parts]
    out = (parts, R, -centroid, k, float(vols.sum()))
    _PARTS_CACHE[mesh] = out
    return out


def mesh_extent(mesh, quat=(0.0, 0.0, 0.0, 1.0)):
    """Largest horizontal extent (m) of the unit-scale mesh at body orientation ``quat``.

    The extent is the larger side of the footprint's axis-aligned box.
    """
    parts, *_ = mesh_frame(mesh)
    v = np.concatenate(parts) @ Rotation.from_quat(quat).as_matrix().T
    return float(np.max(v[:, :2].max(0) - v[:, :2].min(0)))


def mesh_world_parts(mesh, scale, position, quat):
    """World vertices of each part of a mesh object, list of (n_i, 3) arrays."""
    parts, *_ = mesh_frame(mesh)
    R = Rotation.from_quat(quat).as_matrix()
    t = np.asarray(position, float)
    return [(float(scale) * p) @ R.T + t for p in parts]


def mesh_footprint(mesh, scale, position, quat):
    """Exact footprint of a mesh object: the vertical projections of its convex parts.

    Returns
    -------
    polygons : list of ndarray, each shape (k_i, 2)
        Counter-clockwise convex polygons (world ``xy``) whose union is the footprint.
    z_range : tuple of float
        Lowest and highest vertex (world z).
    """
    from retrieval.geometry._enclose import hull_points  # pulls numba (0.8 s at import)

    world = mesh_world_parts(mesh, scale, position, quat)
    polys = []
    for w in world:
        h = hull_points(w[:, :2])
        # ConvexHull lists 2D vertices counter-clockwise already.
        polys.append(h)
    allz = np.concatenate([w[:, 2] for w in world])
    return polys, (float(allz.min()), float(allz.max()))


def bounding_superellipse(polygons):
    """The smallest candidate superellipse containing a footprint's polygons
    (:func:`retrieval.geometry._enclose.enclose`)."""
    from retrieval.geometry._enclose import enclose, hull_points  # pulls numba (0.8 s at import)

    return enclose(hull_points(np.concatenate(polygons)), n_angles=36)
