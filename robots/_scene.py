"""Shelf scenes as plain values: the shelf geometry, the objects on it, the target to retrieve.

Frames and units: world frame, metres, radians. The shelf board's top face is the plane
``z = z_board``; the interior is the box ``[x_min, x_max] x [y_min, y_max]`` above it, closed by a
back wall at ``x_min``, side walls at ``y_min`` and ``y_max`` and a ceiling ``ceiling_height``
above the board; the front ``x = x_max`` is open (``open_side = "+x"``). An object is a right
prism over its footprint (a :class:`retrieval.geometry.Superellipse`, ground truth) standing on the
board, or a mesh from ``pybullet_data`` at a settled 3D pose (``kind="mesh"``), whose ground
truth is the vertical projection of its parts (:meth:`SceneObject.footprint_polygons`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.errors import ValidationError
from retrieval.files import read_mapping, write_mapping
from retrieval.geometry import Superellipse, sq_from_dict
from retrieval.scenario import Scenario
from robots._mesh import bounding_superellipse, mesh_footprint, mesh_kind
from robots._urdf import CUP_RADIUS, TOOL_LENGTH

# Carrying lift of the target above the board (m); Simulation.execute_se2_path's default.
CARRY_LIFT = 0.003
# Clearance kept between the tool and the walls (m): IK tracking error (max 0.31 mm measured on
# the default episode) plus the walls' mesh tolerance, with room to spare.
TOOL_CLEARANCE = 0.003
# Radius of the vertical wrist links above the flange (bracelet, m; robots._urdf._LINKS). Used
# only for targets whose top is more than TOOL_LENGTH below the wall tops, a layout the built-in
# and generated scenes never have (robots._world keeps the flange above the walls).
WRIST_RADIUS = 0.036

__all__ = [
    "OBJECT_KINDS",
    "SceneObject",
    "ShelfSpec",
    "ShelfScene",
    "load_scene",
    "save_scene",
]

OBJECT_KINDS = ("superellipse", "box", "cylinder", "mesh")
SCENE_FORMAT = "robots.shelf_scene"
SCENE_VERSION = 1


def _positive(name, value):
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise ValidationError(name, value, "must be a finite number > 0")
    return v


@dataclass(frozen=True)
class SceneObject:
    """One object on the shelf.

    Parameters
    ----------
    name : str
    footprint : Superellipse
        World-frame xy footprint (ground truth). For ``kind="box"`` it is the superellipse with
        ``eps = BOX_EPS`` inscribed in the box (corners rounded by at most 1.7 % of the half
        diagonal); for ``kind="cylinder"`` it is the exact circle (``a == b``, ``eps == 1``).
        For ``kind="mesh"`` it is the smallest candidate superellipse containing the mesh's
        footprint (:func:`robots._mesh.bounding_superellipse`): what placement, the exit check
        and the reference plan use; the footprint itself is :meth:`footprint_polygons`.
    height : float
        Prism height above the board (m); for a mesh, its vertical extent.
    kind : str
        ``"superellipse"`` (convex mesh prism), ``"box"`` or ``"cylinder"`` (primitive shapes),
        ``"mesh"`` (a ``pybullet_data`` object, see :mod:`robots._mesh`).
    mesh : str or None
        ``kind="mesh"`` only: the mesh (``"mug"``, ``"duck"``, ..., ``"blob/NNN"``).
    scale : float
        ``kind="mesh"`` only: uniform scale of the mesh's body frame.
    pose3d : tuple of 7 floats or None
        ``kind="mesh"`` only: body pose ``(x, y, z, qx, qy, qz, qw)`` (its volume centroid).
    """

    name: str
    footprint: Superellipse
    height: float
    kind: str = "superellipse"
    mesh: str | None = None
    scale: float = 1.0
    pose3d: tuple | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValidationError("name", self.name, "must be a non-empty string")
        if not isinstance(self.footprint, Superellipse):
            raise ValidationError(
                f"{self.name}.footprint", self.footprint, "expected a Superellipse"
            )
        object.__setattr__(self, "height", _positive(f"{self.name}.height", self.height))
        if self.kind not in OBJECT_KINDS:
            raise ValidationError(f"{self.name}.kind", self.kind, f"expected one of {OBJECT_KINDS}")
        if self.kind == "mesh":
            mesh_kind(self.mesh)
            object.__setattr__(self, "scale", _positive(f"{self.name}.scale", self.scale))
            pose = np.asarray(self.pose3d if self.pose3d is not None else [], float).ravel()
            if pose.size != 7 or not np.all(np.isfinite(pose)) or np.linalg.norm(pose[3:]) == 0:
                raise ValidationError(
                    f"{self.name}.pose3d", self.pose3d, "expected (x, y, z, qx, qy, qz, qw)"
                )
            pose[3:] /= np.linalg.norm(pose[3:])
            object.__setattr__(self, "pose3d", tuple(float(v) for v in pose))
        elif self.mesh is not None or self.pose3d is not None:
            raise ValidationError(f"{self.name}.mesh", self.mesh, "only for kind 'mesh'")
        if self.kind == "cylinder" and (
            abs(self.footprint.a - self.footprint.b) > 1e-12 or abs(self.footprint.eps - 1) > 1e-12
        ):
            raise ValidationError(
                f"{self.name}.footprint", self.footprint, "a cylinder needs a == b and eps == 1"
            )

    @classmethod
    def from_mesh(cls, name, mesh, scale, position, quat):
        """A mesh object at a body pose: its bounding superellipse and height computed."""
        polys, (z0, z1) = mesh_footprint(mesh, scale, position, quat)
        pose = (*(float(v) for v in position), *(float(v) for v in quat))
        return cls(str(name), bounding_superellipse(polys), z1 - z0, "mesh", str(mesh), scale, pose)

    @property
    def pose(self):
        """``[x, y, theta]`` of the footprint, shape (3,); of the body for a mesh (its
        centroid and the yaw of its orientation, ZYX), as the simulator reports it."""
        if self.kind == "mesh":
            yaw = Rotation.from_quat(self.pose3d[3:]).as_euler("ZYX")[0]
            return np.array([self.pose3d[0], self.pose3d[1], yaw])
        f = self.footprint
        return np.array([f.center[0], f.center[1], f.theta])

    def with_pose(self, x, y, theta):
        """The object moved in the plane to the pose ``[x, y, theta]`` (see :attr:`pose`); a
        mesh keeps its height and tilt and turns about the vertical by the yaw difference."""
        if self.kind == "mesh":
            yaw0 = self.pose[2]
            r = Rotation.from_euler("z", float(theta) - yaw0) * Rotation.from_quat(self.pose3d[3:])
            return self.with_pose3d((x, y, self.pose3d[2]), r.as_quat())
        return replace(self, footprint=self.footprint.with_pose((x, y), theta))

    def with_pose3d(self, position, quat):
        """A mesh object at another body pose (footprint and height recomputed)."""
        if self.kind != "mesh":
            raise ValidationError(f"{self.name}.kind", self.kind, "with_pose3d needs a mesh")
        return SceneObject.from_mesh(self.name, self.mesh, self.scale, position, quat)

    def footprint_polygons(self, n=256):
        """The true footprint as convex polygons (world ``xy``) whose union it is.

        A mesh: its parts' projections (:func:`robots._mesh.mesh_footprint`); a box: its
        rectangle (the collision primitive); a cylinder or superellipse prism: ``n``
        boundary points (the prism's hull is within 0.5 mm, see :mod:`robots._mesh`).

        Returns
        -------
        list of ndarray, each shape (k_i, 2)
        """
        if self.kind == "mesh":
            return mesh_footprint(self.mesh, self.scale, self.pose3d[:3], self.pose3d[3:])[0]
        f = self.footprint
        if self.kind == "box":
            corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], float) * [f.a, f.b]
            return [f.to_world(corners)]
        return [f.sample_boundary(int(n))]

    def to_dict(self):
        d = {
            "name": self.name,
            "kind": self.kind,
            "height": self.height,
            "footprint": self.footprint.to_dict(),
        }
        if self.kind == "mesh":
            d.update(mesh=self.mesh, scale=self.scale, pose3d=list(self.pose3d))
        return d

    @classmethod
    def from_dict(cls, d, where="object"):
        if not isinstance(d, dict):
            raise ValidationError(where, d, "expected a mapping")
        for key in ("name", "height", "footprint"):
            if key not in d:
                raise ValidationError(f"{where}.{key}", None, "missing")
        fp = sq_from_dict(d["footprint"], where=f"{where}.footprint")
        if not isinstance(fp, Superellipse):
            raise ValidationError(f"{where}.footprint", d["footprint"], "expected a superellipse")
        kind = d.get("kind", "superellipse")
        if kind == "mesh":
            return cls(
                str(d["name"]),
                fp,
                d["height"],
                kind,
                d.get("mesh"),
                d.get("scale", 1.0),
                d.get("pose3d"),
            )
        return cls(str(d["name"]), fp, d["height"], kind)


@dataclass(frozen=True)
class ShelfSpec:
    """Shelf geometry (world frame, metres).

    Parameters
    ----------
    x_min, x_max, y_min, y_max : float
        Interior limits in the board plane; the back wall's inner face is at ``x_min``, the side
        walls' inner faces at ``y_min``/``y_max``; ``x_max`` is the open front.
    z_board : float
        Height of the board's top face.
    ceiling_height : float
        Clear height between the board and the ceiling's lower face.
    wall_height : float
        Height of the back and side walls. They stop below the arm's flange (the ceiling rests
        on four corner posts), so only the suction cup can reach them; the planning box keeps
        the cup clear (:meth:`ShelfScene.tool_keepout`).
    wall_thickness : float
        Thickness of board, walls and ceiling.
    front_lip : float
        How far the board extends past the open front (the retrieved object leaves over it).
    open_side : str
        Only ``"+x"`` is supported.
    """

    x_min: float = 0.0
    x_max: float = 0.455
    y_min: float = -0.300
    y_max: float = 0.060
    z_board: float = 0.0
    ceiling_height: float = 0.80
    wall_height: float = 0.34
    wall_thickness: float = 0.02
    front_lip: float = 0.12
    open_side: str = "+x"

    def __post_init__(self):
        for k in ("x_min", "x_max", "y_min", "y_max", "z_board"):
            v = float(getattr(self, k))
            if not np.isfinite(v):
                raise ValidationError(f"shelf.{k}", v, "must be finite")
            object.__setattr__(self, k, v)
        if self.x_max <= self.x_min:
            raise ValidationError("shelf.x_max", self.x_max, f"must exceed x_min={self.x_min}")
        if self.y_max <= self.y_min:
            raise ValidationError("shelf.y_max", self.y_max, f"must exceed y_min={self.y_min}")
        for k in ("ceiling_height", "wall_height", "wall_thickness"):
            object.__setattr__(self, k, _positive(f"shelf.{k}", getattr(self, k)))
        if self.wall_height > self.ceiling_height:
            raise ValidationError(
                "shelf.wall_height", self.wall_height, "must not exceed ceiling_height"
            )
        lip = float(self.front_lip)
        if not np.isfinite(lip) or lip < 0:
            raise ValidationError("shelf.front_lip", self.front_lip, "must be >= 0")
        object.__setattr__(self, "front_lip", lip)
        if self.open_side != "+x":
            raise ValidationError("shelf.open_side", self.open_side, "only '+x' is supported")

    @property
    def center(self):
        """Centre of the interior in the board plane, shape (2,)."""
        return np.array([(self.x_min + self.x_max) / 2, (self.y_min + self.y_max) / 2])

    @property
    def width(self):
        return self.y_max - self.y_min

    @property
    def depth(self):
        return self.x_max - self.x_min

    def to_dict(self):
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, d, where="shelf"):
        if not isinstance(d, dict):
            raise ValidationError(where, d, "expected a mapping")
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValidationError(f"{where}.{sorted(unknown)[0]}", None, "unknown field")
        return cls(**d)


@dataclass(frozen=True)
class ShelfScene:
    """A shelf, the objects on it and the one to retrieve.

    Parameters
    ----------
    shelf : ShelfSpec
    objects : tuple of SceneObject
        All objects, the target included; names are unique.
    target : str
        Name of the object to retrieve.
    seed : int or None
        Generator seed (None for hand-made scenes).
    goal : tuple of 2 floats or None
        Where the target's centre must end up (outside the open front). None: the default goal,
        ``x = x_max + bounding radius of the target + 10 mm`` at the target's current ``y``.
    name : str
    """

    shelf: ShelfSpec
    objects: tuple
    target: str
    seed: int | None = None
    goal: tuple | None = None
    name: str = "shelf-scene"
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        objs = tuple(self.objects)
        for i, o in enumerate(objs):
            if not isinstance(o, SceneObject):
                raise ValidationError(f"objects[{i}]", o, "expected a SceneObject")
        names = [o.name for o in objs]
        if len(set(names)) != len(names):
            raise ValidationError("objects", names, "object names must be unique")
        if self.target not in names:
            raise ValidationError("target", self.target, f"not one of the objects {names}")
        object.__setattr__(self, "objects", objs)
        if self.goal is not None:
            g = np.asarray(self.goal, float).reshape(-1)
            if g.size != 2 or not np.all(np.isfinite(g)):
                raise ValidationError("goal", self.goal, "expected [x, y]")
            object.__setattr__(self, "goal", (float(g[0]), float(g[1])))
        if self.seed is not None:
            object.__setattr__(self, "seed", int(self.seed))

    # -- views ------------------------------------------------------------------------------
    @property
    def target_object(self):
        return next(o for o in self.objects if o.name == self.target)

    @property
    def obstacles(self):
        """All objects but the target, in scene order."""
        return tuple(o for o in self.objects if o.name != self.target)

    def object(self, name):
        for o in self.objects:
            if o.name == name:
                return o
        raise ValidationError("name", name, f"no such object in {[o.name for o in self.objects]}")

    @property
    def goal_xy(self):
        """The goal point, shape (2,) (see ``goal``)."""
        if self.goal is not None:
            return np.array(self.goal)
        t = self.target_object.footprint
        return np.array([self.shelf.x_max + t.bounding_radius + 0.01, t.center[1]])

    def tool_keepout(self, lift=CARRY_LIFT):
        """How far the planning box is inset from the walls so the suction tool clears them (m).

        The planner moves only the held footprint, but the suction cup (radius ``CUP_RADIUS``)
        sits on the target's top face; when that face is below the wall tops, a target
        carried along a wall brings the cup into the wall although the footprint clears it
        (the failure behind ``test_cup_clears_side_wall_regression``). The cup's centre must
        stay ``CUP_RADIUS + TOOL_CLEARANCE`` from a wall; the footprint itself keeps its centre
        at least its smallest support value ``h_min`` away, so insetting the box by the
        difference is enough at every heading (conservative by ``h(theta) - h_min``). If even
        the flange is below the wall tops, the whole wrist is in the way: the largest wrist
        link radius (``WRIST_RADIUS``) is used instead.

        Parameters
        ----------
        lift : float
            Carrying height of the target's base above the board (m).
        """
        t = self.target_object
        top = t.height + float(lift)
        if top >= self.shelf.wall_height:
            return 0.0
        reach = CUP_RADIUS if top + TOOL_LENGTH >= self.shelf.wall_height else WRIST_RADIUS
        phi = np.linspace(0.0, np.pi, 181)
        h, _ = t.footprint.with_pose((0.0, 0.0), 0.0).support(np.c_[np.cos(phi), np.sin(phi)])
        return float(max(0.0, reach + TOOL_CLEARANCE - float(np.min(h))))

    def workspace(self):
        """``(lower, upper)`` of the 2D planning box: the interior, extended past the front.

        The box bounds the held footprint. It is inset by :meth:`tool_keepout` from the back and
        side walls, so the tool on the target clears them too.
        """
        t = self.target_object.footprint
        s = self.tool_keepout()
        x_hi = max(self.goal_xy[0] + t.bounding_radius + 0.01, self.shelf.x_max + 0.01)
        lo = (self.shelf.x_min + s, self.shelf.y_min + s)
        hi = (float(x_hi), self.shelf.y_max - s)
        return lo, hi

    # -- scenario conversion ----------------------------------------------------------------
    def to_scenario(self, name=None):
        """The 2D planning problem (:class:`retrieval.scenario.Scenario`).

        Workspace: the interior box extended past the open front to beyond the goal (the walls
        bound the box, so they are not obstacles); robot: the target's footprint shape; start:
        the target's pose ``[x, y, theta]``; goal: ``goal_xy`` (orientation free); obstacles:
        the other footprints in scene order. ``meta["robots"]`` carries what the 2D problem
        lacks (shelf, names, heights, kinds, seed) so :meth:`from_scenario` restores the scene.
        """
        lo, hi = self.workspace()
        t = self.target_object
        f = t.footprint
        obst = self.obstacles
        meta = {
            "robots": {
                "shelf": self.shelf.to_dict(),
                "target": {"name": t.name, "height": t.height, "kind": t.kind},
                "objects": [{"name": o.name, "height": o.height, "kind": o.kind} for o in obst],
                "seed": self.seed,
                "goal_explicit": self.goal is not None,
            }
        }
        return Scenario(
            name=name or self.name,
            dim=2,
            workspace_lower=lo,
            workspace_upper=hi,
            robot=Superellipse(f.a, f.b, f.eps),
            start=(f.center[0], f.center[1], f.theta),
            goal=tuple(self.goal_xy),
            obstacles=tuple(o.footprint for o in obst),
            meta=meta,
        )

    @classmethod
    def from_scenario(cls, scn, shelf=None, heights=None, target_height=None, kinds=None):
        """A scene from a 2D scenario (the inverse of :meth:`to_scenario`).

        Parameters
        ----------
        scn : retrieval.scenario.Scenario
            ``dim == 2``.
        shelf : ShelfSpec, optional
            Default: from ``scn.meta["robots"]`` if present, else the box
            ``[lower, upper]`` of the workspace with the front at the largest obstacle extent
            (or the start) plus 10 mm.
        heights : float or sequence of float, optional
            Obstacle heights (m), one per obstacle or one for all. Default: from the meta, else
            0.28.
        target_height : float, optional
            Default: from the meta, else 0.33.
        kinds : sequence of str, optional
        """
        if scn.dim != 2:
            raise ValidationError("scenario.dim", scn.dim, "a shelf scene needs a 2D scenario")
        meta = (scn.meta or {}).get("robots") or {}
        n = len(scn.obstacles)
        mobj = meta.get("objects") or []
        if len(mobj) != n:
            mobj = [{"name": f"obj_{i}"} for i in range(n)]
        if shelf is None:
            if "shelf" in meta:
                shelf = ShelfSpec.from_dict(meta["shelf"])
            else:
                ext = [o.bounds()[1][0] for o in scn.obstacles] + [scn.start[0]]
                shelf = ShelfSpec(
                    x_min=scn.workspace_lower[0],
                    x_max=min(max(ext) + 0.01, scn.workspace_upper[0]),
                    y_min=scn.workspace_lower[1],
                    y_max=scn.workspace_upper[1],
                )
        if heights is None:
            hs = [m.get("height", 0.28) for m in mobj]
        elif np.ndim(heights) == 0:
            hs = [float(heights)] * n
        else:
            hs = [float(h) for h in heights]
            if len(hs) != n:
                raise ValidationError("heights", heights, f"expected {n} heights")
        ks = list(kinds) if kinds is not None else [m.get("kind", "superellipse") for m in mobj]
        # A 2D scenario carries footprints only: a mesh comes back as its bounding prism.
        ks = ["superellipse" if k == "mesh" else k for k in ks]
        if len(ks) != n:
            raise ValidationError("kinds", kinds, f"expected {n} kinds")
        tmeta = meta.get("target") or {}
        th = target_height if target_height is not None else tmeta.get("height", 0.33)
        r = scn.robot
        fp = Superellipse(r.a, r.b, r.eps, tuple(scn.start[:2]), scn.start[2])
        target = SceneObject(tmeta.get("name", "target"), fp, th, tmeta.get("kind", "superellipse"))
        objs = [
            SceneObject(m.get("name", f"obj_{i}"), o, hs[i], ks[i])
            for i, (m, o) in enumerate(zip(mobj, scn.obstacles, strict=True))
        ]
        goal_explicit = meta.get("goal_explicit", True)
        return cls(
            shelf=shelf,
            objects=(target, *objs),
            target=target.name,
            seed=meta.get("seed"),
            goal=tuple(scn.goal[:2]) if goal_explicit else None,
            name=scn.name,
        )

    # -- serialization ----------------------------------------------------------------------
    def to_dict(self):
        return {
            "format": SCENE_FORMAT,
            "format_version": SCENE_VERSION,
            "name": self.name,
            "units": "m",
            "shelf": self.shelf.to_dict(),
            "target": self.target,
            "seed": self.seed,
            "goal": None if self.goal is None else list(self.goal),
            "objects": [o.to_dict() for o in self.objects],
            "meta": dict(self.meta),
        }

    @classmethod
    def from_dict(cls, d):
        if not isinstance(d, dict):
            raise ValidationError("scene", type(d).__name__, "expected a mapping")
        if d.get("format", SCENE_FORMAT) != SCENE_FORMAT:
            raise ValidationError("format", d.get("format"), f"expected {SCENE_FORMAT!r}")
        if d.get("format_version", SCENE_VERSION) != SCENE_VERSION:
            raise ValidationError("format_version", d.get("format_version"), "supported: 1")
        for key in ("shelf", "objects", "target"):
            if key not in d:
                raise ValidationError(key, None, "missing")
        if not isinstance(d["objects"], list):
            raise ValidationError("objects", d["objects"], "expected a list")
        objs = tuple(
            SceneObject.from_dict(o, where=f"objects[{i}]") for i, o in enumerate(d["objects"])
        )
        return cls(
            shelf=ShelfSpec.from_dict(d["shelf"]),
            objects=objs,
            target=d["target"],
            seed=d.get("seed"),
            goal=d.get("goal"),
            name=str(d.get("name", "shelf-scene")),
            meta=dict(d.get("meta") or {}),
        )

    def save(self, path):
        save_scene(self, path)

    @classmethod
    def load(cls, path):
        return load_scene(path)

    def with_objects(self, objects):
        return replace(self, objects=tuple(objects))


def save_scene(scene, path):
    """Write ``scene`` as JSON (or YAML for ``.yaml``/``.yml``), atomically."""
    write_mapping(path, scene.to_dict())


def load_scene(path):
    """Read a scene written by :func:`save_scene`."""
    path = Path(path)
    if not path.exists():
        raise ValidationError("path", str(path), "no such scene file")
    d = read_mapping(path, "path")
    return ShelfScene.from_dict(d)
