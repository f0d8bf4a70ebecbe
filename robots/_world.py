"""Building the PyBullet world: shelf, object prisms, the arm. Every call names its client.

Layout (default scene numbers; all relative to the shelf, so generated scenes use the same):

* Objects are tall (bottles, cereal boxes: obstacles 0.26-0.31 m); the target is the tallest
  (0.33 m), held by a suction cup on its top face, so the arm (flange 0.356 m up, wrist axis
  0.523 m, wrist top 0.559 m) stays above every obstacle and above the walls (0.34 m high).
* The ceiling is ``ceiling_height = 0.80`` m above the board: lifting the target by more than
  0.241 m would push the wrist through it, less than the shortest obstacle (0.26 m), so the held
  object cannot be lifted over others (the paper's height restriction); the arm still has
  0.23 m of head-room to bend its elbow inside the shelf.
* Back and side walls are 0.34 m high, below the arm's flange, so a target carried along a wall
  does not bring the wrist into it (the 20 mm suction cup on a 0.33 m target is at wall height:
  ``ShelfScene.tool_keepout`` insets the planning box for it); the ceiling rests on four posts
  80 mm outside the side walls (``POST_OFFSET``).
* The arm base stands on a pedestal 0.28 m in front of the open front, on the shelf's centre
  line, 0.10 m above the board (``ARM_BASE_OFFSET``), facing into the shelf. With these numbers
  the IK reaches the whole interior at carrying height, no link closer than 12 mm to the
  shelf (72 poses: 9 x 4 grid over the interior and the exit, yaw 0 and 90 deg).
* Superellipse prisms get collision margin 0: Bullet would otherwise inflate the convex hull by
  1 mm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from robots._mesh import mesh_extent, mesh_file, mesh_frame, mesh_world_parts, prism_mesh
from robots._urdf import URDF_PATH

__all__ = [
    "ARM_BASE_OFFSET",
    "BOX_EPS",
    "arm_base_pose",
    "build_shelf",
    "build_object",
    "load_arm",
    "object_color",
    "mesh_rest_quat",
]

# Arm base relative to (x_max, y centre, z_board).
ARM_BASE_OFFSET = (0.28, 0.0, 0.10)
BOX_EPS = 0.05
POST_OFFSET = 0.08
DENSITY = 400.0  # kg/m^3: light household objects
FRICTION = 0.5
MESH_ROLLING_FRICTION = 0.002  # Bullet rolling friction of mesh objects (a toy ball rests)

_PALETTE = np.array(
    [
        [0.90, 0.36, 0.27],
        [0.30, 0.60, 0.85],
        [0.45, 0.75, 0.40],
        [0.95, 0.75, 0.25],
        [0.65, 0.45, 0.80],
        [0.35, 0.80, 0.80],
        [0.85, 0.50, 0.65],
        [0.60, 0.60, 0.35],
    ]
)


def object_color(i, target=False):
    if target:
        return [0.95, 0.15, 0.15, 1.0]
    return [*_PALETTE[i % len(_PALETTE)], 1.0]


def arm_base_pose(shelf):
    """World position and quaternion of the arm base for a shelf (facing -x)."""
    ox, oy, oz = ARM_BASE_OFFSET
    pos = (shelf.x_max + ox, (shelf.y_min + shelf.y_max) / 2 + oy, shelf.z_board + oz)
    quat = (0.0, 0.0, 1.0, 0.0)  # yaw pi
    return pos, quat


def _box(p, cid, half, pos, rgba, mass=0.0, visual=True):
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
    vis = (
        p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=cid)
        if visual
        else -1
    )
    return p.createMultiBody(mass, col, vis, pos, physicsClientId=cid)


def build_shelf(p, cid, shelf):
    """Static bodies of the shelf.

    Returns
    -------
    dict
        ``{"board": id, "back": id, "left": id, "right": id, "ceiling": id, "pedestal": id}``.
    """
    t = shelf.wall_thickness
    x0, x1, y0, y1, z0 = shelf.x_min, shelf.x_max, shelf.y_min, shelf.y_max, shelf.z_board
    H = shelf.ceiling_height
    Hw = shelf.wall_height
    wood = [0.72, 0.58, 0.42, 1.0]
    xb = x1 + shelf.front_lip
    ids = {
        "board": _box(
            p,
            cid,
            [(xb - x0) / 2 + t, (y1 - y0) / 2 + t, t / 2],
            [(x0 - t + xb) / 2, (y0 + y1) / 2, z0 - t / 2],
            [0.80, 0.70, 0.55, 1.0],
        ),
        "back": _box(
            p,
            cid,
            [t / 2, (y1 - y0) / 2 + t, Hw / 2],
            [x0 - t / 2, (y0 + y1) / 2, z0 + Hw / 2],
            wood,
        ),
        "left": _box(
            p, cid, [(x1 - x0) / 2, t / 2, Hw / 2], [(x0 + x1) / 2, y0 - t / 2, z0 + Hw / 2], wood
        ),
        "right": _box(
            p, cid, [(x1 - x0) / 2, t / 2, Hw / 2], [(x0 + x1) / 2, y1 + t / 2, z0 + Hw / 2], wood
        ),
        "ceiling": _box(
            p,
            cid,
            [(x1 - x0) / 2 + t, (y1 - y0) / 2 + POST_OFFSET + t / 2, t / 2],
            [(x0 - t + x1) / 2, (y0 + y1) / 2, z0 + H + t / 2],
            [0.70, 0.80, 0.90, 1.0],
        ),
    }
    # The ceiling rests on four corner posts set POST_OFFSET outside the side walls, clear of
    # the wrist when a target is held near a wall.
    g = POST_OFFSET
    for k, (px, py) in enumerate([(x0 - t, y0 - g), (x0 - t, y1 + g), (x1, y0 - g), (x1, y1 + g)]):
        ids[f"post_{k}"] = _box(
            p,
            cid,
            [t / 2, t / 2, H / 2],
            [px + (t / 2 if px < x1 else -t / 2), py, z0 + H / 2],
            wood,
        )
    (bx, by, bz), _ = arm_base_pose(shelf)
    ids["pedestal"] = _box(
        p,
        cid,
        [0.08, 0.08, (bz - (z0 - 0.5)) / 2],
        [bx, by, (bz + z0 - 0.5) / 2],
        [0.3, 0.3, 0.3, 1.0],
    )
    for b in ids.values():
        p.changeDynamics(b, -1, lateralFriction=FRICTION, physicsClientId=cid)
    return ids


def write_obj(path, vertices, indices):
    """Write a triangle mesh as a Wavefront OBJ file (1-based faces)."""
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in indices]
    Path(path).write_text("\n".join(lines) + "\n")
    return str(path)


def build_object(p, cid, obj, z_board, rgba, mass=None, z_offset=0.0, mesh_dir=None):
    """One dynamic prism standing on the board; returns the body id.

    ``kind="superellipse"``: convex hull of the footprint ring (see :mod:`robots._mesh`) for
    collision and the triangulated prism for display; ``"box"``/``"cylinder"``: primitives.
    With ``mesh_dir`` the display mesh is written there as OBJ and loaded by file name (the
    EGL renderer draws only file meshes; TinyRenderer draws both).
    """
    if obj.kind == "mesh":
        return _build_mesh_object(p, cid, obj, rgba, mass)
    f = obj.footprint
    h = obj.height
    if obj.kind == "box":
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[f.a, f.b, h / 2], physicsClientId=cid)
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[f.a, f.b, h / 2], rgbaColor=rgba, physicsClientId=cid
        )
        volume = 8 * f.a * f.b * h / 2
    elif obj.kind == "cylinder":
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=f.a, height=h, physicsClientId=cid)
        vis = p.createVisualShape(
            p.GEOM_CYLINDER, radius=f.a, length=h, rgbaColor=rgba, physicsClientId=cid
        )
        volume = np.pi * f.a**2 * h
    else:
        v, idx = prism_mesh(f, h)
        col = p.createCollisionShape(p.GEOM_MESH, vertices=v.tolist(), physicsClientId=cid)
        if mesh_dir is not None:
            fn = write_obj(Path(mesh_dir) / f"{obj.name}.obj", v, idx)
            vis = p.createVisualShape(p.GEOM_MESH, fileName=fn, rgbaColor=rgba, physicsClientId=cid)
        else:
            vis = p.createVisualShape(
                p.GEOM_MESH,
                vertices=v.tolist(),
                indices=idx.reshape(-1).tolist(),
                rgbaColor=rgba,
                physicsClientId=cid,
            )
        volume = f.area() * h
    m = DENSITY * volume if mass is None else mass
    pos = [f.center[0], f.center[1], z_board + h / 2 + z_offset]
    quat = p.getQuaternionFromEuler([0, 0, f.theta])
    body = p.createMultiBody(m, col, vis, pos, quat, physicsClientId=cid)
    p.changeDynamics(
        body,
        -1,
        lateralFriction=FRICTION,
        rollingFriction=0.0,
        spinningFriction=0.001,
        physicsClientId=cid,
    )
    if obj.kind == "superellipse":
        # Bullet inflates convex hulls by their collision margin (1 mm by default): with it the
        # collision shape would be 1 mm too large. The hull itself is within 0.01 mm.
        p.changeDynamics(body, -1, collisionMargin=0.0, physicsClientId=cid)
    return body


def _mesh_shapes(p, cid, mesh, scale, rgba=None):
    """Collision and visual shape ids of a mesh object in its body frame
    (:func:`robots._mesh.mesh_frame`; ``rgba=None``: no visual shape)."""
    _parts, R_file, offset, axis_scale, _vol = mesh_frame(mesh)
    fn = mesh_file(mesh)
    frame = {
        "meshScale": (float(scale) * axis_scale).tolist(),
        "physicsClientId": cid,
    }
    pos = (float(scale) * offset).tolist()
    quat = Rotation.from_matrix(R_file).as_quat().tolist()
    col = p.createCollisionShape(
        p.GEOM_MESH,
        fileName=fn,
        collisionFramePosition=pos,
        collisionFrameOrientation=quat,
        **frame,
    )
    vis = -1
    if rgba is not None:
        vis = p.createVisualShape(
            p.GEOM_MESH,
            fileName=fn,
            rgbaColor=rgba,
            visualFramePosition=pos,
            visualFrameOrientation=quat,
            **frame,
        )
    return col, vis


def _build_mesh_object(p, cid, obj, rgba, mass=None, pose=None):
    """A dynamic mesh object (``kind="mesh"``) at its stored body pose; returns the body id.

    The OBJ file's parts become a compound of convex hulls (Bullet's handling of a
    multi-object OBJ), drawn from the same file: what the camera sees collides.
    """
    col, vis = _mesh_shapes(p, cid, obj.mesh, obj.scale, rgba)
    vol = mesh_frame(obj.mesh)[4] * float(obj.scale) ** 3
    m = DENSITY * vol if mass is None else mass
    x, y, z, *quat = obj.pose3d if pose is None else pose
    body = p.createMultiBody(m, col, vis, [x, y, z], quat, physicsClientId=cid)
    p.changeDynamics(
        body,
        -1,
        lateralFriction=FRICTION,
        # Without rolling resistance a ball (the soccer ball) dropped by the settling keeps
        # rolling: the 7 object_displaced failures of the mixed 200-seed batch at 653e8c3
        # were balls that moved 4-15 mm while nothing touched them.
        rollingFriction=MESH_ROLLING_FRICTION,
        spinningFriction=0.001,
        # Bullet would inflate every hull by its collision margin: the shape is the mesh.
        collisionMargin=0.0,
        physicsClientId=cid,
    )
    return body


_REST_CACHE = {}
# Extent (m) at which a mesh is dropped to find its resting orientation: the orientation a
# rigid body comes to rest in does not depend on its size (gravity and friction scale alike).
_REST_EXTENT = 0.08


def mesh_rest_quat(mesh):
    """Body orientation (quaternion, zero yaw) in which a mesh comes to rest on a board.

    The mesh is dropped alone, upright (:func:`robots._mesh.mesh_frame`), 1 mm above a board
    and simulated for 2 s; the yaw it turned by is removed. Cached per mesh; deterministic.
    """
    if mesh in _REST_CACHE:
        return _REST_CACHE[mesh]
    import pybullet as p  # heavy optional dependency (sim extra)

    scale = _REST_EXTENT / mesh_extent(mesh)
    low = min(float(w[:, 2].min()) for w in mesh_world_parts(mesh, scale, (0, 0, 0), (0, 0, 0, 1)))
    cid = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(1 / 240, physicsClientId=cid)
        board = _box(p, cid, [0.5, 0.5, 0.01], [0, 0, -0.01], [1, 1, 1, 1], visual=False)
        p.changeDynamics(board, -1, lateralFriction=FRICTION, physicsClientId=cid)
        col, _ = _mesh_shapes(p, cid, mesh, scale)
        body = p.createMultiBody(
            1.0, col, -1, [0, 0, 0.001 - low], [0, 0, 0, 1], physicsClientId=cid
        )
        p.changeDynamics(
            body, -1, lateralFriction=FRICTION, collisionMargin=0.0, physicsClientId=cid
        )
        for _ in range(480):
            p.stepSimulation(physicsClientId=cid)
        _, quat = p.getBasePositionAndOrientation(body, physicsClientId=cid)
    finally:
        p.disconnect(physicsClientId=cid)
    r = Rotation.from_quat(quat)
    yaw = r.as_euler("ZYX")[0]
    q = (Rotation.from_euler("z", -yaw) * r).as_quat()
    _REST_CACHE[mesh] = tuple(float(v) for v in q)
    return _REST_CACHE[mesh]


def load_arm(p, cid, shelf):
    """Load the Gen3 URDF at the shelf's arm base; returns the body id."""
    pos, quat = arm_base_pose(shelf)
    return p.loadURDF(str(URDF_PATH), pos, quat, useFixedBase=True, flags=0, physicsClientId=cid)
