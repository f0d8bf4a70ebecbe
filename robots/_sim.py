"""The simulated shelf world: observation with the wrist camera, execution of SE(2) paths.

Grasp model (documented simplification): the arm's suction rod tip is placed on the centre of
the target's top face and a fixed constraint (``createConstraint(JOINT_FIXED)``, max force
500 N) joins tip and object, after the object is lifted ``lift`` metres off the board. The arm is
teleported (``resetJointState``) to the IK solution of the grasp pose; from there on it moves only
through its position-controlled motors, stepped by the physics.

The ceiling is transparent to cameras (it is moved out of the scene for the duration of a render
and put back): the paper's top-down view works while the ceiling still blocks the arm.

Execution speed (issue 19; what is checked per step is unchanged):

* the physics steps at ``time_step`` (1/240 s) wherever anything can touch or move, and can
  merge ``COARSE_FACTOR`` steps into one only where nothing can: no mover within
  ``COARSE_CLEARANCE`` of anything, no contact, every other object at rest. The arm's motor
  gain is scaled to the step (:func:`motor_gain`); simulated time, waypoint timing and video
  frames stay on the 1/240 s grid. ``COARSE_FACTOR`` is 1 now (see there): the kinematic
  waypoints below do that work; ``Simulation(coarse=False)`` steps at 1/240 s throughout;
* where, in addition, no point of the arm or the held object can come within
  ``COARSE_CLEARANCE`` of anything during the move to the next waypoint (a bound from the joint
  angles, :meth:`Simulation._waypoint_moves`) nor within ``KINEMATIC_LEAD_TIME`` of carrying
  of it, the waypoint is *kinematic*: arm and held object are placed, the resting world is not
  stepped, the waypoint's simulated time passes and its state is sampled like any other (see
  ``KINEMATIC``). Free carrying motion, most of a path, costs a few PyBullet calls per
  waypoint instead of ten physics steps;
* the closest-point queries of every step run only for the pairs whose axis-aligned boxes are
  within the query distance (the box gap bounds the distance from below, so a skipped pair had
  no point to report), and per arm link rather than for the whole arm; the solver's contacts
  are read as before (:class:`_ContactMonitor`, tested against the every-pair reference
  :meth:`Simulation._contacts_now`);
* the IK of the whole path is solved before the physics runs (:meth:`IKSolver.solve_path`:
  Newton steps on a numpy copy of the chain), and the tracking errors are computed from the
  recorded poses at the end;
* nothing is rendered, projected or converted for a video unless one is recorded;
* the observation pose of the default shelf is shipped (``OBSERVATION_TABLE``) instead of
  searched in every process.

Not done, and why: letting resting objects *sleep* does not pay in a cluttered shelf (Bullet
simulates a sleeping body as soon as it shares an island with an awake one, and boxes within
twice the 2 cm contact-breaking threshold join islands, so the neighbourhood of the arm stays
awake); making them static instead rebuilds their contact with the board when they are woken,
which moved resting objects by up to 0.2 mm. Fewer solver iterations, a larger residual
threshold or a uniform 1/120 s step each let a mesh ball of batch seed 1 (still rocking after
the set-up settle) tip over and roll 10-14 mm without any contact.

A :class:`Simulation` can be reused for another scene (:meth:`Simulation.reset`: the world is
rebuilt in the open client, which gives the same bodies in the same order as a fresh one);
:func:`shared_simulation` keeps one per process for batch workers (:func:`set_reuse`).
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import json
import pkgutil
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.errors import ValidationError
from retrieval.files import write_atomic
from retrieval.geometry import pairwise_distances, wrap_angle
from retrieval.poses import densify
from robots._camera import PinholeCamera, ViewCamera, look_at_pose, render
from robots._ik import (
    CAMERA_LINK,
    REST_POSE,
    TCP_LINK,
    IKSolver,
    tool_down_matrices,
    tool_down_quat,
)
from robots._report import ExecutionReport, Observation
from robots._scene import CARRY_LIFT
from robots._urdf import JOINT_LOWER, JOINT_UPPER, URDF_PATH
from robots._video import VideoSpec, VideoWriter, draw_polyline, write_png
from robots._world import (
    ARM_BASE_OFFSET,
    arm_base_pose,
    build_object,
    build_shelf,
    load_arm,
    object_color,
)

__all__ = [
    "Observation",
    "ExecutionReport",
    "Simulation",
    "CONTACT_QUERY_DISTANCE",
    "shared_simulation",
    "set_reuse",
    "motor_gain",
]

N_ARM = 7
CONTACT_QUERY_DISTANCE = 0.05  # closest-point queries look this far (m); clearances cap here
MOTOR_FORCE = 300.0
DISPLACEMENT_TOL = 1e-3
# Adaptive execution step ("a coarser step only where the physics allows"). The physics
# steps at ``time_step`` (1/240 s) whenever anything could touch or move: a mover (arm or held
# object) within COARSE_CLEARANCE of an object or shelf part, any contact (sampled or made by
# the solver) at the last step or still open, or another object not at rest (REST_*). Only when
# all of that is clear do COARSE_FACTOR steps merge into one: free carrying motion among resting
# objects, where the position-controlled arm and the held object track the path as closely at
# either step (tests/test_sim_throughput.py). At 0.05 m/s a coarse step moves the object
# 0.42 mm, so a mover reaches COARSE_CLEARANCE only after fine-checked steps. The rest test
# keeps a rocking object (batch seed 1's mesh ball, 2e-3 m/s after the set-up) at the fine step
# until it has stopped; stepped at 1/120 s while rocking, it tipped onto another face and rolled
# 14 mm. Set to 1 since the kinematic waypoints below (which take free motion off the physics
# altogether): at 2, batch seed 91 failed with a resting blob mesh sliding 28 mm without any
# contact (0.02 mm at 1); 1 costs the default episode 0.2 s of CPU. Every physics step of an
# execution is then the 1/240 s step of before issue 19.
COARSE_FACTOR = 1
COARSE_CLEARANCE = 0.002
# Kinematic waypoints: where the coarse step would be allowed and, in addition, every point of
# the arm and the held object stays farther than COARSE_CLEARANCE from everything over the
# move to the next waypoint (bounded from the joint angles per link: its origin's displacement
# plus its rotation times its reach, exact for the two end poses; KINEMATIC_SLACK times it for
# the motion between them; against the board only the vertical bound counts for a mover above
# it, the held object being carried 3 mm over it), the world is not stepped at all: arm and
# held object are put at the waypoint (joint velocities those of the move, so the physics
# resumes in motion), the other objects, at rest, stay where they are, and the waypoint's
# simulated time passes. Nothing can touch there by construction; every waypoint is still
# sampled (clearances, contacts, the rest test), and the physics takes over at least
# COARSE_CLEARANCE plus one move before anything could touch. ``KINEMATIC = False`` or
# ``Simulation(coarse=False)`` turns it off (measured: 2-10x less execution time, same first
# contacts; tests/test_sim_throughput.py).
KINEMATIC = True
KINEMATIC_SLACK = 1.5
# The physics takes over at least this long (at the carrying speed) before anything could
# come within COARSE_CLEARANCE, so that the motors' lag behind the commands, which a kinematic
# waypoint does not have, has formed again: driven into a neighbour at 0.1 m/s, the first
# contact came one 1/240 s step early with no lead and 3 mm of it, and at the step of
# the 1/240 s reference from 6 mm on. The lead (5 mm at 0.05 m/s) also covers that lag where
# the physics hands over to a kinematic waypoint: the arm is placed from where it lagged
# (0.3 mm behind at 0.05 m/s, 1 mm at 0.1), a move the joint-angle bound does not count.
KINEMATIC_LEAD_TIME = 0.1
# "Moving": an object's box centre more than REST_DISPLACEMENT (m) from where it was REST_WINDOW
# seconds before. Resting bodies in PyBullet jitter (instantaneous speeds up to 1e-3 m/s are
# common, a standing domino buzzes at 6e-4 m/s throughout) but go nowhere: their net motion is
# below a few micrometres per window; the rocking ball drifted 40 um per window.
REST_WINDOW = 0.25
REST_DISPLACEMENT = 2e-5
REST_CHECK = 6
# The set-up settle (0.25 s) always runs at the fine step: its poses are what the camera sees.
SETTLE_TIME = 0.25
# Position gain of the arm's motors at the 1/240 s step. PyBullet's position control removes
# this fraction of the joint error per step, so a longer step gets the gain with the same decay
# per second of simulated time (see motor_gain).
MOTOR_GAIN_240 = 0.2
SOLVER_ITERATIONS = 80  # as before issue 19 (fewer let seed 1's ball roll away)
# The box prefilter keeps a pair when its box gap is below the query distance plus this slack
# (m): boxes bound the shapes, the slack covers rounding in their computation.
BOX_SLACK = 1e-4
# Observation joint angles per shelf: the search costs seconds and depends only on the shelf
# (the arm base is placed relative to it). Kept per process, and shipped for the default shelf
# (robots/data/observation_poses.json, keyed by everything the search depends on; see
# observation_table_key): a single `retrieval episode` spent 3.2 of its 3.9 s of simulator
# set-up searching.
_OBS_CACHE = {}
OBSERVATION_TABLE = Path(__file__).parent / "data" / "observation_poses.json"
_OBS_SEARCH_VERSION = 1  # bump when observation_q's search changes
# Side offsets (m) of the views after the main one: from the main view alone, 25 of the 30
# contacts of the mixed 200-seed batch at 653e8c3 were with objects it did not see.
SIDE_VIEWS = (-0.2, 0.2)


def motor_gain(time_step):
    """Position gain at ``time_step`` with the per-second error decay of 0.2 at 1/240 s.

    ``1 - (1 - 0.2) ** (240 dt)``: 0.2 at 1/240 s (exactly), 0.36 at 1/120 s.
    """
    k = float(time_step) * 240.0
    if abs(k - 1.0) < 1e-12:
        return MOTOR_GAIN_240
    return 1.0 - (1.0 - MOTOR_GAIN_240) ** k


class Simulation:
    """PyBullet world of a :class:`robots.ShelfScene`; use as a context manager.

    Parameters
    ----------
    scene : ShelfScene
    gui : bool
        Connect with a GUI (needs a display); default headless DIRECT.
    renderer : {"tiny", "egl"}
        ``"egl"`` loads PyBullet's EGL plugin (GPU/headless OpenGL); falls back to TinyRenderer
        when the plugin cannot load (``sim.renderer_used`` says which).
    time_step : float
        Physics step (s).
    coarse : bool
        Take the execution's shortcuts where nothing can touch or move: kinematic waypoints
        (``KINEMATIC``) and merged steps (``COARSE_FACTOR``, 1 by default); False steps at
        ``time_step`` throughout, as before issue 19.
    """

    def __init__(self, scene, *, gui=False, renderer="tiny", time_step=1 / 240, coarse=True):
        if renderer not in ("tiny", "egl"):
            raise ValidationError("renderer", renderer, "expected 'tiny' or 'egl'")
        if not 1e-4 <= float(time_step) <= 0.05:
            raise ValidationError("time_step", time_step, "expected 1e-4..0.05 s")
        self.scene = scene
        self.gui = bool(gui)
        self.renderer = renderer
        self.time_step = float(time_step)
        self.coarse = bool(coarse)
        self.cid = None
        self.renderer_used = None
        self.ik = None
        self._p = None
        self._egl = None
        self._mesh_dir = None

    # -- lifecycle --------------------------------------------------------------------------
    def __enter__(self):
        import pybullet as p  # heavy optional dependency (sim extra)

        self._p = p
        self.cid = p.connect(p.GUI if self.gui else p.DIRECT)
        self._egl = None
        self._mesh_dir = None
        try:
            self._load_renderer()
            self._setup()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        if getattr(self, "ik", None) is not None:
            self.ik.close()
            self.ik = None
        if self.cid is not None:
            with contextlib.suppress(Exception):
                if self._egl is not None:
                    self._p.unloadPlugin(self._egl, physicsClientId=self.cid)
            self._p.disconnect(physicsClientId=self.cid)
            self.cid = None
        self._drop_mesh_dir()

    def _drop_mesh_dir(self):
        if getattr(self, "_mesh_dir", None) is not None:
            self._mesh_dir.cleanup()
            self._mesh_dir = None

    def reset(self, scene):
        """Load another scene into the open client (a batch worker's next episode).

        ``resetSimulation`` empties the world, which is then rebuilt exactly as
        :meth:`__enter__` builds it (same bodies, same ids, same order: the physics cannot tell
        a reused client from a fresh one); the connection, the renderer plugin and the IK copy
        of the arm (moved to the new shelf's arm base) are kept.
        """
        if self.cid is None:
            raise RuntimeError("reset() needs an open Simulation (use it as a context manager)")
        self.scene = scene
        self._drop_mesh_dir()
        self._setup()
        return self

    def _load_renderer(self):
        p, cid = self._p, self.cid
        self._render_flag = p.ER_TINY_RENDERER
        self.renderer_used = "tiny"
        if self.renderer == "egl":
            with contextlib.suppress(Exception):
                egl = pkgutil.get_loader("eglRenderer")
                pid = p.loadPlugin(egl.get_filename(), "_eglRendererPlugin", physicsClientId=cid)
                if pid >= 0:
                    self._egl = pid
                    self._render_flag = p.ER_BULLET_HARDWARE_OPENGL
                    self.renderer_used = "egl"

    def _setup(self):
        p, cid, sc = self._p, self.cid, self.scene
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(self.time_step, physicsClientId=cid)
        p.setPhysicsEngineParameter(numSolverIterations=SOLVER_ITERATIONS, physicsClientId=cid)
        self.shelf_ids = build_shelf(p, cid, sc.shelf)
        self._mesh_dir = tempfile.TemporaryDirectory(prefix="robots-meshes-")
        self.bodies = {}
        for i, o in enumerate(sc.objects):
            self.bodies[o.name] = build_object(
                p,
                cid,
                o,
                sc.shelf.z_board,
                object_color(i, o.name == sc.target),
                mesh_dir=self._mesh_dir.name,
            )
        self.touching_pairs = self._separate_touching()
        self.arm = load_arm(p, cid, sc.shelf)
        base_pos, base_quat = arm_base_pose(sc.shelf)
        if getattr(self, "ik", None) is None:
            self.ik = IKSolver(base_pos, base_quat)
        elif (self.ik.base_position, self.ik.base_orientation) != (
            tuple(map(float, base_pos)),
            tuple(map(float, base_quat)),
        ):
            self.ik.move_base(base_pos, base_quat)
        self.names = {b: n for n, b in self.bodies.items()}
        self.names.update({b: f"shelf/{k}" for k, b in self.shelf_ids.items()})
        self.names[self.arm] = "arm"
        self.arm_links = [
            j
            for j in range(-1, p.getNumJoints(self.arm, physicsClientId=cid))
            if p.getCollisionShapeData(self.arm, j, physicsClientId=cid)
        ]
        self.time = 0.0
        self.n_steps = 0
        self._q = np.array(REST_POSE)
        self._obs_q = None
        self._ceiling_home = p.getBasePositionAndOrientation(
            self.shelf_ids["ceiling"], physicsClientId=cid
        )
        self._park_arm()
        # Objects rest on the board within the contact margin; let that settle before anything
        # is measured (at the fine step: the settled poses are what the camera sees).
        self.step(int(round(SETTLE_TIME / self.time_step)))

    def _separate_touching(self):
        """Disable collisions between objects whose true footprints touch or overlap.

        The paper's fitted scene has three such pairs; left colliding, the solver would push
        them centimetres apart in the first step. Returns the name pairs.
        """
        objs = self.scene.objects
        if len(objs) < 2:
            return []
        pairs, res = pairwise_distances([o.footprint for o in objs])
        out = []
        for (i, j), d in zip(pairs, res.distance, strict=True):
            if d < 1e-4:
                self._p.setCollisionFilterPair(
                    self.bodies[objs[i].name],
                    self.bodies[objs[j].name],
                    -1,
                    -1,
                    0,
                    physicsClientId=self.cid,
                )
                out.append((objs[i].name, objs[j].name))
        return out

    # -- helpers ----------------------------------------------------------------------------
    def _set_arm(self, q):
        p = self._p
        for j in range(N_ARM):
            p.resetJointState(self.arm, j, float(q[j]), 0.0, physicsClientId=self.cid)
        p.setJointMotorControlArray(
            self.arm,
            list(range(N_ARM)),
            p.POSITION_CONTROL,
            targetPositions=list(map(float, q)),
            forces=[MOTOR_FORCE] * N_ARM,
            physicsClientId=self.cid,
        )
        self._q = np.array(q, float)

    def arm_q(self):
        """Current joint angles, shape (7,)."""
        return np.array(
            [s[0] for s in self._p.getJointStates(self.arm, range(N_ARM), physicsClientId=self.cid)]
        )

    def link_pose(self, link):
        """World position (3,) and quaternion (4,) of an arm link."""
        ls = self._p.getLinkState(
            self.arm, link, computeForwardKinematics=True, physicsClientId=self.cid
        )
        return np.array(ls[4]), np.array(ls[5])

    def _park_arm(self):
        """Put the arm in the observation pose (out of the shelf) before anything moves."""
        q = self.observation_q()
        self._set_arm(q)

    @contextlib.contextmanager
    def _ceiling_hidden(self):
        p, cid = self._p, self.cid
        c = self.shelf_ids["ceiling"]
        p.resetBasePositionAndOrientation(c, [0, 0, -50.0], [0, 0, 0, 1], physicsClientId=cid)
        try:
            yield
        finally:
            pos, quat = self._ceiling_home
            p.resetBasePositionAndOrientation(c, pos, quat, physicsClientId=cid)

    def step(self, n=1):
        """Advance the physics by ``n`` steps of ``time_step``."""
        p, cid = self._p, self.cid
        for _ in range(int(n)):
            p.stepSimulation(physicsClientId=cid)
            self.time += self.time_step
            self.n_steps += 1

    # -- ground truth -----------------------------------------------------------------------
    def object_pose(self, name):
        """``[x, y, z, qx, qy, qz, qw]`` of an object's body from the simulator."""
        pos, quat = self._p.getBasePositionAndOrientation(
            self.bodies[name], physicsClientId=self.cid
        )
        return np.array([*pos, *quat])

    def ground_truth(self):
        """Current :class:`robots.SceneObject` values (poses read from the simulator)."""
        out = []
        for o in self.scene.objects:
            P = self.object_pose(o.name)
            yaw = Rotation.from_quat(P[3:]).as_euler("ZYX")[0]
            # Keep the scene's branch of the angle (the simulator returns it in (-pi, pi]).
            th = o.footprint.theta + wrap_angle(yaw - o.footprint.theta)
            out.append(o.with_pose(P[0], P[1], float(th)))
        return out

    # -- observation ------------------------------------------------------------------------
    def observation_q(self, max_height=None, tol=0.01, lateral=0.0):
        """Joint angles of the highest reachable camera pose looking down at the shelf.

        The Gen3's wrist cannot fold far enough to look straight down from above the ceiling
        (joint 6 would need about 2.5 rad, its limit is 2.05), so the camera looks down and
        back at the interior centre on the board from a point above the open front: for
        ``x`` in ``x_max + {0, 0.1, 0.2}`` m on the centre line, the largest height
        (bisection to ``tol``, at most ``max_height`` above the board, default 1.5 m) with IK
        success (1 mm, 0.5 deg) and no contact with the shelf; the highest of these wins.
        ``lateral``: a side view (:data:`SIDE_VIEWS`, to see behind what hides objects from
        the main view), ``lateral`` metres off the centre line, from ``x_max + {0.15, 0.25}``
        and between the side walls' top and the ceiling's underside (the arm cannot reach
        above the ceiling off the centre line). None where a side view is unreachable; the
        main view raises ValidationError.
        """
        lateral = float(lateral)
        if self._obs_q is not None and max_height is None and lateral == 0.0:
            return self._obs_q
        key = (self.scene.shelf, max_height, tol, lateral)
        if key not in _OBS_CACHE:
            shipped = _observation_table().get(observation_table_key(*key))
            if shipped is not None:
                _OBS_CACHE[key] = None if shipped == "unreachable" else np.array(shipped, float)
        if key not in _OBS_CACHE:
            _OBS_CACHE[key] = self._search_observation_q(max_height, tol, lateral)
        if max_height is None and lateral == 0.0:
            self._obs_q = _OBS_CACHE[key]
        return _OBS_CACHE[key]

    def _search_observation_q(self, max_height=None, tol=0.01, lateral=0.0):
        sh = self.scene.shelf
        cx, cy = sh.center
        aim = (cx, cy, sh.z_board)
        y = cy + float(lateral)
        if lateral == 0.0:
            z_lo = sh.z_board + sh.ceiling_height + sh.wall_thickness + 0.05
            z_hi = sh.z_board + (1.5 if max_height is None else float(max_height))
            xs = sh.x_max + np.array([0.0, 0.1, 0.2])
        else:
            # Off the centre line the arm cannot reach above the ceiling: a side view looks in
            # through the open front from below the ceiling's underside (every ray to the board
            # then descends, so the ceiling hides nothing of it) and above the side walls.
            z_lo = sh.z_board + sh.wall_height + 0.1
            z_hi = sh.z_board + sh.ceiling_height - 0.01
            if max_height is not None:
                z_hi = min(z_hi, sh.z_board + float(max_height))
            xs = sh.x_max + np.array([0.15, 0.25])
        # The look-down pose folds the wrist far from the rest pose: a few fixed restarts.
        seeds = [(0.0, 0.26, np.pi, -2.27, 0.0, -0.96, np.pi / 2), REST_POSE]
        seeds += list(np.random.default_rng(0).uniform(-2, 2, (12, N_ARM)))
        if lateral != 0.0 and self._obs_q is not None:
            seeds.insert(0, self._obs_q)  # a side view is a short move from the main one

        def attempt(x, z):
            T = look_at_pose((x, y, z), aim, up=(-1.0, 0.0, 0.0))
            quat = Rotation.from_matrix(T[:3, :3]).as_quat()
            for seed in seeds:
                r = self.ik.solve(
                    [x, y, z],
                    quat,
                    seed=np.clip(seed, JOINT_LOWER, JOINT_UPPER),
                    link=CAMERA_LINK,
                    max_iter=10,
                )
                if r.ok and self._arm_free(r.q):
                    return r.q
            return None

        best, best_z = None, -np.inf
        for x in xs:
            q_lo = attempt(x, z_lo)
            if q_lo is None:
                continue
            lo, hi, q_best = z_lo, z_hi, q_lo
            if (q := attempt(x, hi)) is not None:
                lo, q_best = hi, q
            else:
                while hi - lo > tol:
                    mid = (lo + hi) / 2
                    q = attempt(x, mid)
                    if q is None:
                        hi = mid
                    else:
                        lo, q_best = mid, q
            if lo > best_z:
                best, best_z = q_best, lo
        if best is None and lateral == 0.0:
            raise ValidationError("shelf", sh, "no collision-free camera pose over the shelf")
        return best

    @contextlib.contextmanager
    def _arm_at(self, q):
        """The arm's joints at ``q`` inside the block, put back afterwards (no physics step)."""
        p, cid = self._p, self.cid
        saved = self.arm_q()
        for j in range(N_ARM):
            p.resetJointState(self.arm, j, float(q[j]), physicsClientId=cid)
        try:
            yield
        finally:
            for j in range(N_ARM):
                p.resetJointState(self.arm, j, float(saved[j]), physicsClientId=cid)

    def _arm_free(self, q):
        """No shelf part (the pedestal aside) within 5 mm of the arm at joint angles ``q``."""
        p, cid = self._p, self.cid
        with self._arm_at(q):
            return not any(
                p.getClosestPoints(self.arm, b, 0.005, physicsClientId=cid)
                for k, b in self.shelf_ids.items()
                if k != "pedestal"
            )

    def camera_pose(self):
        pos, quat = self.link_pose(CAMERA_LINK)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(quat).as_matrix()
        T[:3, 3] = pos
        return T

    def observe(self, width=640, height=480, fov_deg=60.0, max_height=None, lateral=0.0):
        """Move to an observation pose (see :meth:`observation_q`) and render the wrist camera.

        Returns
        -------
        Observation or None
            None for a side view (``lateral != 0``) that the arm cannot reach.
        """
        q = self.observation_q(max_height, lateral=lateral)
        if q is None:
            return None
        self._set_arm(q)
        cam = PinholeCamera(width, height, fov_deg)
        T = self.camera_pose()
        with self._ceiling_hidden():
            rgb, depth, seg = render(self._p, self.cid, cam, T, self._render_flag)
        return Observation(
            depth=depth,
            rgb=rgb,
            segmentation=seg,
            seg_names=dict(self.names),
            intrinsics=cam.intrinsics,
            camera_pose=T,
            width=cam.width,
            height=cam.height,
        )

    def observe_views(self, width=640, height=480, fov_deg=60.0, laterals=None):
        """The main view, then each reachable side view; the arm ends in the main pose.

        Parameters
        ----------
        laterals : sequence of float, optional
            Side offsets (m) of the views after the main one (default :data:`SIDE_VIEWS`).

        Returns
        -------
        list of Observation
            The main view first; unreachable side views are left out.
        """
        laterals = SIDE_VIEWS if laterals is None else tuple(float(v) for v in laterals)
        views = [self.observe(width, height, fov_deg)]
        for dy in laterals:
            if dy == 0.0:
                continue
            o = self.observe(width, height, fov_deg, lateral=dy)
            if o is not None:
                views.append(o)
        self._set_arm(self.observation_q())
        return views

    # -- external views ---------------------------------------------------------------------
    def default_view(self):
        sh = self.scene.shelf
        cx, cy = sh.center
        z = sh.z_board
        return ViewCamera(
            eye=(sh.x_max + 0.75, cy - 0.85, z + 1.25),
            target=(cx + 0.05, cy, z + 0.05),
            fov_deg=45.0,
        )

    def render_view(self, width=640, height=480, camera=None, path_xyz=None):
        """RGB frame (H, W, 3) from an external camera, optional path overlay (n, 3)."""
        cam_spec = camera or self.default_view()
        cam = PinholeCamera(width, height, cam_spec.fov_deg)
        T = cam_spec.pose()
        with self._ceiling_hidden():
            rgb, _, _ = render(self._p, self.cid, cam, T, self._render_flag)
        if path_xyz is not None and len(path_xyz) >= 2:
            uv, z = cam.project(T, path_xyz)
            uv[z <= 0] = np.nan
            rgb = draw_polyline(rgb, uv)
        return rgb

    def snapshot_png(self, path, width=640, height=480, camera=None, path_xyz=None):
        """Write a still of the scene (atomic PNG); returns the path."""
        return write_png(path, self.render_view(width, height, camera, path_xyz))

    # -- execution --------------------------------------------------------------------------
    def _movers_and_others(self):
        target = self.bodies[self.scene.target]
        others = [b for n, b in self.bodies.items() if n != self.scene.target]
        others += [b for k, b in self.shelf_ids.items() if k != "pedestal"]
        return target, others

    def _contacts_now(self, target, others, query=CONTACT_QUERY_DISTANCE):
        """(min distance, its pair, list of penetrations) for {arm, target} x others now.

        Every pair queried: the reference :class:`_ContactMonitor` is tested against.
        """
        p, cid = self._p, self.cid
        dmin, pair, dshelf, hits = np.inf, ("", ""), np.inf, []
        shelf = set(self.shelf_ids.values())
        other_set = set(others)
        for mover, mname in ((self.arm, "arm"), (target, "target")):
            for b in others:
                for c in p.getClosestPoints(mover, b, query, physicsClientId=cid):
                    if b in shelf:
                        dshelf = min(dshelf, c[8])
                    elif c[8] < dmin:
                        dmin, pair = c[8], (mname, self.names[b])
                    if c[8] < 0:
                        hits.append((mname, c[3], self.names[b], -c[8], c[5]))
            # Contacts the solver made this step (one query per mover, filtered).
            for c in p.getContactPoints(bodyA=mover, physicsClientId=cid):
                if c[2] in other_set and (c[8] <= 0 or c[9] > 0):
                    hits.append((mname, c[3], self.names[c[2]], max(-c[8], 0.0), c[5]))
        return dmin, pair, dshelf, hits

    def execute_se2_path(
        self,
        poses,
        *,
        lift=CARRY_LIFT,
        video=None,
        speed=0.05,
        angular_speed=0.5,
        max_step=0.002,
        max_angle=0.0175,
        joint_jump_bound=0.25,
        settle_time=0.5,
        stop_on_ik_failure=True,
    ):
        """Grasp the target and carry it along an SE(2) path in the shelf plane.

        Parameters
        ----------
        poses : array-like, shape (n, 3)
            Rows ``[x, y, theta]`` of the target footprint's centre. The grasp is made at the
            target's actual pose in the simulator; if the first row differs from it, the
            actual pose is prepended (the offset is in ``report.extra["start_offset_mm"]``).
        lift : float
            Height above the board at which the object is carried (m).
        video : str, dict or VideoSpec, optional
            Record an mp4 (see :class:`robots.VideoSpec`).
        speed, angular_speed : float
            Carrying speed (m/s, rad/s); the densified path is timed by the slower of the two.
        max_step, max_angle : float
            Densification of the path into IK waypoints.
        joint_jump_bound : float
            Largest allowed change of any joint between consecutive waypoints (rad); a larger
            jump counts as an IK failure (the arm would have to swing through another branch).
        settle_time : float
            Simulated seconds after the last waypoint before displacements are measured.
        stop_on_ik_failure : bool
            Abort at the first IK failure (the report says where).

        Returns
        -------
        ExecutionReport
        """
        P = np.asarray(poses, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 1 or not np.all(np.isfinite(P)):
            raise ValidationError("poses", f"shape {P.shape}", "expected finite (n >= 1, 3) rows")
        if not 0 <= float(lift) <= 0.05:
            raise ValidationError("lift", lift, "expected 0..0.05 m")
        vspec = VideoSpec.coerce(video)
        t_wall = time.perf_counter()
        p, cid, sc = self._p, self.cid, self.scene
        tobj = sc.target_object
        target, others = self._movers_and_others()
        start_objects = {n: self.object_pose(n)[:3] for n in self.bodies if n != sc.target}

        # The grasp is made where the target really is (never teleported in the plane): the
        # path is prefixed with that pose, the heading taken on the path's branch. A
        # superellipse is symmetric under a half turn, so the heading is matched modulo pi:
        # matched modulo 2 pi, a heading off by pi made the held object spin a half turn in
        # place before the path began, sweeping into its neighbours (batch seed 103).
        g = self.ground_truth()[[o.name for o in sc.objects].index(sc.target)].footprint
        half = 0.5 * wrap_angle(2.0 * (g.theta - P[0, 2]))
        actual = np.array([g.center[0], g.center[1], P[0, 2] + half])
        start_offset = (float(np.linalg.norm(actual[:2] - P[0, :2])), abs(actual[2] - P[0, 2]))
        if start_offset[0] > 1e-6 or start_offset[1] > 1e-6:
            P = np.vstack([actual, P])
        D = densify(P, 2, max_step=max_step, max_angle=max_angle)
        z_carry = sc.shelf.z_board + tobj.height + float(lift)
        steps = np.linalg.norm(np.diff(D[:, :2], axis=0), axis=1)
        turns = np.abs(np.diff(D[:, 2]))
        dur = np.maximum(steps / speed, turns / angular_speed)
        n_sub = np.maximum(1, np.ceil(dur / self.time_step).astype(int))

        # Grasp: IK at the first waypoint, arm teleported there, object lifted and attached.
        ik_fail, ik_msg, jump_max = 0, None, 0.0
        r0 = self.ik.solve([D[0, 0], D[0, 1], z_carry], tool_down_quat(D[0, 2]), seed=REST_POSE)
        if not r0.ok:
            return self._abort_report(
                "ik_unreachable",
                f"grasp pose {D[0].tolist()} unreachable "
                f"({1e3 * r0.pos_error:.2f} mm, {np.rad2deg(r0.ang_error):.2f} deg)",
                start_objects,
                t_wall,
            )
        self._set_arm(r0.q)
        # Lift straight up by ``lift`` (xy and heading untouched) before attaching.
        pos, quat = p.getBasePositionAndOrientation(target, physicsClientId=cid)
        p.resetBasePositionAndOrientation(
            target,
            [pos[0], pos[1], sc.shelf.z_board + tobj.height / 2 + lift],
            quat,
            physicsClientId=cid,
        )
        for j in range(-1, p.getNumJoints(self.arm, physicsClientId=cid)):
            p.setCollisionFilterPair(self.arm, target, j, -1, 0, physicsClientId=cid)
        cons = p.createConstraint(
            self.arm,
            TCP_LINK,
            target,
            -1,
            p.JOINT_FIXED,
            [0, 0, 0],
            [0, 0, 0],
            [0, 0, tobj.height / 2],
            # Tool down (a half turn about x), plus the yaw between wrist and object: 0 or pi
            # (see the heading above), so attaching does not twist the object.
            childFrameOrientation=(
                Rotation.from_euler("z", D[0, 2] - g.theta) * Rotation.from_euler("x", np.pi)
            )
            .as_quat()
            .tolist(),
            physicsClientId=cid,
        )
        p.changeConstraint(cons, maxForce=500.0, physicsClientId=cid)

        # The IK of every waypoint, before the physics runs: the seeds are the previous
        # solutions, never the simulated arm, so nothing here depends on the stepping.
        pos_k = np.c_[D[1:, :2], np.full(len(D) - 1, z_carry)]
        ik_fallbacks0 = self.ik.n_fallbacks
        ik_res, ik_jumps = self.ik.solve_path(
            pos_k,
            tool_down_matrices(D[1:, 2]),
            r0.q,
            jump_bound=joint_jump_bound,
            stop_on_failure=stop_on_ik_failure,
        )

        writer = VideoWriter(vspec) if vspec is not None else None
        frame_every = (
            max(1, int(round(1.0 / (vspec.fps * self.time_step)))) if vspec is not None else 0
        )
        frame = None
        if writer is not None:
            # Only a recorded video pays for the overlay and the renders.
            path_xyz = np.c_[D[:, :2], np.full(len(D), z_carry - tobj.height / 2)]
            overlay = path_xyz if vspec.draw_path else None

            def frame():
                writer.add(self.render_view(vspec.width, vspec.height, vspec.camera, overlay))

        contacts, open_ep = [], {}
        dmin, dpair, dshelf_min = np.inf, ("", ""), np.inf
        done_k, tcp_pose, obj_pose = [], [], []
        lower, upper = np.array(JOINT_LOWER), np.array(JOINT_UPPER)
        limit_margin = np.inf
        local_step = 0
        t0_sim = self.time
        n0 = self.n_steps
        monitor = _ContactMonitor(self, target, others)
        kinematic = self.coarse and KINEMATIC
        if kinematic:
            moves, moves_z = self._waypoint_moves(r0.q, ik_res, ik_jumps, joint_jump_bound, target)
        still = (np.zeros(N_ARM), np.zeros(N_ARM))
        lead = KINEMATIC_LEAD_TIME * float(speed)

        def record(k, h):
            # Sample the step just taken (length h); True when the next may be coarse.
            nonlocal dmin, dpair, dshelf_min
            d, pair, dshelf, hits = monitor.sample(h)
            dshelf_min = min(dshelf_min, dshelf)
            if d < dmin:
                dmin, dpair = d, pair
            if not hits and not open_ep:
                # The common case: nothing touches. Coarse only when nothing is close either,
                # and no other object moves.
                return d > COARSE_CLEARANCE and dshelf > COARSE_CLEARANCE and monitor.resting
            seen = set()
            for mname, link, bname, depth, pos in hits:
                key = (mname, link, bname)
                seen.add(key)
                if key in open_ep:
                    e = open_ep[key]
                    e["time_end"] = self.time
                    e["depth"] = max(e["depth"], float(depth))
                else:
                    e = {
                        "body_a": mname,
                        "link_a": int(link),
                        "body_b": bname,
                        "time": self.time,
                        "time_end": self.time,
                        "step": int(k),
                        "depth": float(depth),
                        "position": [float(v) for v in pos],
                    }
                    open_ep[key] = e
                    contacts.append(e)
            for key in list(open_ep):
                if key not in seen:
                    del open_ep[key]
            return False

        joints = list(range(N_ARM))
        forces = [MOTOR_FORCE] * N_ARM
        dt = self.time_step
        step_state = {
            "m": 1,
            "q": None,
            "coarse_ok": False,
            "physics_steps": 0,
            "coarse": 0,
            "kinematic": 0,
            "q_prev": np.asarray(r0.q, float),
            "rel": None,
        }

        def command(q, m):
            # Motor targets, with the gain for a step of m * dt (one call for all joints).
            p.setJointMotorControlArray(
                self.arm,
                joints,
                p.POSITION_CONTROL,
                targetPositions=q,
                forces=forces,
                positionGains=[motor_gain(m * dt)] * N_ARM,
                physicsClientId=cid,
            )
            step_state["q"] = q

        def place(q, secs):
            # A kinematic waypoint: the arm at q moving as it moved to it, the held object
            # where the grasp holds it relative to the tool (as it was when the physics
            # stopped), with the matching velocity.
            st = step_state
            if st["rel"] is None:
                ls = p.getLinkState(self.arm, TCP_LINK, physicsClientId=cid)
                pos_t, quat_t = p.getBasePositionAndOrientation(target, physicsClientId=cid)
                inv = p.invertTransform(ls[4], ls[5])
                st["rel"] = p.multiplyTransforms(*inv, pos_t, quat_t)
                st["obj"] = (np.array(pos_t), Rotation.from_quat(quat_t))
            qd = (np.asarray(q, float) - st["q_prev"]) / secs
            p.resetJointStatesMultiDof(
                self.arm,
                joints,
                targetValues=[[v] for v in q],
                targetVelocities=[[float(v)] for v in qd],
                physicsClientId=cid,
            )
            ls = p.getLinkState(
                self.arm, TCP_LINK, computeForwardKinematics=True, physicsClientId=cid
            )
            pos_o, quat_o = p.multiplyTransforms(ls[4], ls[5], *st["rel"])
            p.resetBasePositionAndOrientation(target, pos_o, quat_o, physicsClientId=cid)
            x0, r0_ = st["obj"]
            r1 = Rotation.from_quat(quat_o)
            p.resetBaseVelocity(
                target,
                ((np.array(pos_o) - x0) / secs).tolist(),
                ((r1 * r0_.inv()).as_rotvec() / secs).tolist(),
                physicsClientId=cid,
            )
            st["obj"] = (np.array(pos_o), r1)

        def advance(n, k, move=None):
            # n steps of dt: each physics step covers one or COARSE_FACTOR of them, then its
            # contact sample, then a video frame for every 1/fps of simulated time passed. Or,
            # where everything stays clear over the move (see KINEMATIC), no physics at all.
            nonlocal local_step
            st = step_state
            left = int(n)
            if move is not None and st["coarse_ok"] and monitor.kinematic_ok(*move, lead):
                place(st["q"], left * dt)
                for _ in range(left):
                    self.time += dt
                self.n_steps += left
                st["kinematic"] += 1
                before = local_step
                local_step += left
                st["coarse_ok"] = record(k, left * dt)
                if frame_every:
                    for _ in range(local_step // frame_every - before // frame_every):
                        frame()
                left = 0
            elif st["rel"] is not None:
                st["rel"] = None  # the physics holds the object again
            while left > 0:
                m = COARSE_FACTOR if (st["coarse_ok"] and left >= COARSE_FACTOR) else 1
                if m != st["m"]:
                    p.setTimeStep(m * dt, physicsClientId=cid)
                    command(st["q"], m)
                    st["m"] = m
                p.stepSimulation(physicsClientId=cid)
                for _ in range(m):
                    self.time += dt  # on the fine grid, summed as fine steps would sum
                self.n_steps += m
                st["physics_steps"] += 1
                st["coarse"] += m > 1
                left -= m
                before = local_step
                local_step += m
                st["coarse_ok"] = record(k, m * dt) and self.coarse
                if frame_every:
                    for _ in range(local_step // frame_every - before // frame_every):
                        frame()

        try:
            if frame is not None:
                frame()
            for k in range(1, len(ik_res) + 1):
                r, jump = ik_res[k - 1], float(ik_jumps[k - 1])
                if not r.ok or jump > joint_jump_bound:
                    ik_fail += 1
                    if ik_msg is None:
                        why = "jump" if r.ok else "unreachable"
                        ik_msg = (
                            f"waypoint {k} {D[k].round(4).tolist()}: {why} "
                            f"({1e3 * r.pos_error:.2f} mm, jump {jump:.3f} rad)"
                        )
                    if stop_on_ik_failure:
                        break
                    continue
                jump_max = max(jump_max, jump)
                limit_margin = min(limit_margin, float(np.min(np.r_[r.q - lower, upper - r.q])))
                command(r.q.tolist(), step_state["m"])
                advance(int(n_sub[k - 1]), k, (moves[k - 1], moves_z[k - 1]) if kinematic else None)
                step_state["q_prev"] = r.q
                # Raw poses now, errors at the end (vectorized).
                ls = p.getLinkState(
                    self.arm, TCP_LINK, computeForwardKinematics=True, physicsClientId=cid
                )
                done_k.append(k)
                tcp_pose.append((*ls[4], *ls[5]))
                pos_t, quat_t = p.getBasePositionAndOrientation(target, physicsClientId=cid)
                obj_pose.append((*pos_t, *quat_t))
            # Hold still, then measure what moved.
            advance(
                int(round(settle_time / self.time_step)), len(D) - 1, still if kinematic else None
            )
            if frame is not None:
                frame()
        except BaseException:
            if writer is not None:
                writer.close(keep=False)
            raise
        finally:
            # The world keeps its fine step (and the arm the gain for it) after an execution.
            if step_state["m"] != 1:
                p.setTimeStep(dt, physicsClientId=cid)
                if step_state["q"] is not None:
                    command(step_state["q"], 1)
        if writer is not None:
            writer.close()
        err_p, err_a, err_t, err_ty = _tracking_errors(D, done_k, z_carry, tcp_pose, obj_pose)

        disp = {
            n: float(np.linalg.norm(self.object_pose(n)[:3] - start_objects[n]))
            for n in start_objects
        }
        op = self.object_pose(sc.target)
        yaw = float(Rotation.from_quat(op[3:]).as_euler("ZYX")[0])
        out = bool(op[0] - tobj.footprint.bounding_radius > sc.shelf.x_max)

        def stats(v, scale):
            v = np.asarray(v, float) * scale
            if v.size == 0:
                return {"max": None, "rms": None}
            return {"max": float(v.max()), "rms": float(np.sqrt(np.mean(v**2)))}

        success = (
            ik_fail == 0
            and not contacts
            and max(disp.values(), default=0.0) <= DISPLACEMENT_TOL
            and out
        )
        return ExecutionReport(
            success=bool(success),
            ik_failed=ik_fail > 0,
            ik_failures=int(ik_fail),
            ik_message=ik_msg,
            contacts=tuple(contacts),
            min_clearance=float(dmin) if np.isfinite(dmin) else CONTACT_QUERY_DISTANCE,
            min_clearance_pair=tuple(dpair),
            min_clearance_shelf=(
                float(dshelf_min) if np.isfinite(dshelf_min) else CONTACT_QUERY_DISTANCE
            ),
            displacements=disp,
            tracking_error_mm=stats(err_p, 1e3),
            tracking_error_deg=stats(err_a, 180 / np.pi),
            target_tracking_error_mm=stats(err_t, 1e3),
            target_tracking_error_deg=stats(err_ty, 180 / np.pi),
            target_final_pose=(float(op[0]), float(op[1]), yaw),
            target_out_of_shelf=out,
            joint_jump_max=float(jump_max),
            joint_limit_margin=float(limit_margin) if np.isfinite(limit_margin) else 0.0,
            sim_time_s=float(self.time - t0_sim),
            wall_time_s=float(time.perf_counter() - t_wall),
            n_steps=int(self.n_steps - n0),
            n_waypoints=int(len(D)),
            video=None if writer is None else str(vspec.path),
            video_frames=0 if writer is None else int(writer.n_frames),
            extra={
                "start_offset_mm": 1e3 * start_offset[0],
                "start_offset_deg": float(np.rad2deg(start_offset[1])),
                "touching_pairs_without_collision": [list(t) for t in self.touching_pairs],
                # n_steps counts steps of time_step (simulated time); these the solver's calls.
                "physics_steps": int(step_state["physics_steps"]),
                "coarse_steps": int(step_state["coarse"]),
                "kinematic_waypoints": int(step_state["kinematic"]),
                "closest_point_queries": int(monitor.n_queries),
                "ik_fallbacks": int(self.ik.n_fallbacks - ik_fallbacks0),
            },
        )

    def _waypoint_moves(self, q0, ik_res, ik_jumps, jump_bound, target):
        """Bounds (m) on how far the points of each moving link travel from the last accepted
        waypoint (the grasp for the first) to each waypoint of ``ik_res``.

        A rigid link whose origin moves by ``dO`` and turns from ``R`` to ``R'`` moves none of
        its points ``r`` (link frame) farther than ``|dO| + theta |r|`` (``theta`` the angle
        of ``R^T R'``), and none of them vertically farther than
        ``|dO_z| + |(R' - R)^T e_z| |r|``; ``|r|`` is bounded by ``rho``, the farthest corner
        of the link's box from its origin, measured once here (the held object counts as part
        of the last link, as do the fixed tool links).

        Returns
        -------
        move, move_z : ndarray, shape (n, 7)
            Per waypoint and joint link: the bound on any displacement and on the vertical one.
        """
        p, cid = self._p, self.cid
        rho = np.zeros(N_ARM)
        origin = np.array(
            [p.getLinkState(self.arm, j, physicsClientId=cid)[4] for j in range(N_ARM)]
        )
        boxes = [
            (min(j, N_ARM - 1), p.getAABB(self.arm, j, physicsClientId=cid))
            for j in self.arm_links
            if j >= 0
        ]
        boxes.append((N_ARM - 1, p.getAABB(target, physicsClientId=cid)))
        for f, (lo, hi) in boxes:
            corners = np.array(np.meshgrid(*zip(lo, hi, strict=True))).reshape(3, -1).T
            rho[f] = max(rho[f], float(np.linalg.norm(corners - origin[f], axis=1).max()))
        Q = np.array([q0] + [r.q for r in ik_res], float)
        prev = np.zeros(len(Q), int)
        last = 0
        for k, r in enumerate(ik_res, start=1):
            prev[k] = last
            if r.ok and ik_jumps[k - 1] <= jump_bound:
                last = k
        O, R = self.ik.kin.frames(Q)
        Op, Rp = O[prev], R[prev]
        # trace(Ra^T Rb) = 1 + 2 cos(theta)
        cos_t = 0.5 * (np.einsum("nfij,nfij->nf", Rp, R) - 1.0)
        theta = np.arccos(np.clip(cos_t, -1.0, 1.0))
        move = np.linalg.norm(O - Op, axis=-1) + theta * rho
        move_z = (
            np.abs(O[..., 2] - Op[..., 2])
            + np.linalg.norm(R[..., 2, :] - Rp[..., 2, :], axis=-1) * rho
        )
        return move[1:], move_z[1:]

    def _abort_report(self, code, msg, start_objects, t_wall):
        op = self.object_pose(self.scene.target)
        yaw = float(Rotation.from_quat(op[3:]).as_euler("ZYX")[0])
        none = {"max": None, "rms": None}
        return ExecutionReport(
            success=False,
            ik_failed=True,
            ik_failures=1,
            ik_message=f"{code}: {msg}",
            contacts=(),
            min_clearance=CONTACT_QUERY_DISTANCE,
            min_clearance_pair=("", ""),
            min_clearance_shelf=CONTACT_QUERY_DISTANCE,
            displacements={n: 0.0 for n in start_objects},
            tracking_error_mm=none,
            tracking_error_deg=none,
            target_tracking_error_mm=none,
            target_tracking_error_deg=none,
            target_final_pose=(float(op[0]), float(op[1]), yaw),
            target_out_of_shelf=False,
            joint_jump_max=0.0,
            joint_limit_margin=0.0,
            sim_time_s=0.0,
            wall_time_s=float(time.perf_counter() - t_wall),
            n_steps=0,
            n_waypoints=0,
        )


def _tracking_errors(D, done_k, z_carry, tcp_pose, obj_pose):
    """Per executed waypoint: TCP position (m) and orientation (rad) error against the command,
    held object position (m) and heading (rad, modulo its half-turn symmetry) against the path.
    """
    if not done_k:
        return [], [], [], []
    k = np.asarray(done_k)
    W = D[k]
    T = np.asarray(tcp_pose, float)
    O = np.asarray(obj_pose, float)
    err_p = np.linalg.norm(T[:, :3] - np.c_[W[:, :2], np.full(len(W), z_carry)], axis=1)
    cmd = Rotation.from_euler("z", W[:, 2, None]) * Rotation.from_euler("x", np.pi)  # tool down
    err_a = (Rotation.from_quat(T[:, 3:]) * cmd.inv()).magnitude()
    err_t = np.linalg.norm(O[:, :2] - W[:, :2], axis=1)
    yaw = Rotation.from_quat(O[:, 3:]).as_euler("ZYX")[:, 0]
    err_ty = np.abs(0.5 * wrap_angle(2.0 * (yaw - W[:, 2])))
    return err_p, err_a, err_t, err_ty


class _ContactMonitor:
    """What one physics step made of {arm, held object} x the other bodies; wakes objects.

    :meth:`sample` returns exactly what :meth:`Simulation._contacts_now` returns, in the same
    order, with fewer queries: the arm links' and the held object's axis-aligned boxes are
    compared with the other bodies' boxes (the shelf's once, the objects' every step) in one
    numpy expression, and ``getClosestPoints`` runs only for a mover and a body whose boxes are
    within the query distance (the gap between boxes is a lower bound of the distance between
    the shapes inside them, so a skipped pair has no point within the query distance). The
    solver's contacts are read for each mover as before (one call, filtered by body).
    """

    def __init__(self, sim, target, others, query=CONTACT_QUERY_DISTANCE):
        p, cid = sim._p, sim.cid
        self.sim, self.p, self.cid = sim, p, cid
        self.arm, self.target = sim.arm, target
        self.others = list(others)
        self.query = float(query)
        shelf = set(sim.shelf_ids.values())
        self.is_shelf = [b in shelf for b in self.others]
        self.other_set = set(self.others)
        self.names = [sim.names[b] for b in self.others]
        n = len(self.others)
        self.lo = np.empty((n, 3))
        self.hi = np.empty((n, 3))
        # Shelf parts are static: their boxes once (the ceiling is away only inside a render).
        for i, b in enumerate(self.others):
            if self.is_shelf[i]:
                lo, hi = p.getAABB(b, physicsClientId=cid)
                self.lo[i], self.hi[i] = lo, hi
        self.obj_idx = [i for i in range(n) if not self.is_shelf[i]]
        self.arm_links = list(sim.arm_links)
        # Movers (arm links, then the held object) by the joint link that carries them (-1:
        # the fixed base), for the kinematic test; the horizontal slabs among the others
        # (+1: movers above the board, -1: below the ceiling).
        self.mover_frame = np.array([min(j, N_ARM - 1) for j in self.arm_links] + [N_ARM - 1])
        self.slabs = [
            (i, {"shelf/board": 1, "shelf/ceiling": -1}[self.names[i]])
            for i in range(n)
            if self.names[i] in ("shelf/board", "shelf/ceiling")
        ]
        self.dist = np.full((len(self.arm_links) + 1, n), np.inf)
        self.M = None
        self.n_samples = 0
        self.n_queries = 0
        self.t = 0.0
        self.resting = not self.obj_idx
        self._history = collections.deque()
        self._since_check = REST_CHECK
        self._object_boxes()
        if self.obj_idx:
            self._track_rest()

    def _object_boxes(self):
        p, cid = self.p, self.cid
        for i in self.obj_idx:
            self.lo[i], self.hi[i] = p.getAABB(self.others[i], physicsClientId=cid)

    def _boxes(self, h):
        """Gaps (m, n) between the mover boxes (arm links, then the held object) and the
        other bodies' boxes, negative where they overlap; and ``object_speed``, the fastest
        corner of an object's box over the last ``h`` seconds (m/s)."""
        p, cid = self.p, self.cid
        arm = self.arm
        boxes = [p.getAABB(arm, j, physicsClientId=cid) for j in self.arm_links]
        boxes.append(p.getAABB(self.target, physicsClientId=cid))
        M = np.array(boxes)  # (m, 2, 3): lower and upper corners
        self.M = M
        self.t += h
        if self.obj_idx:
            self._object_boxes()
            self._track_rest()
        return np.maximum(self.lo[None] - M[:, 1, None], M[:, 0, None] - self.hi[None]).max(-1)

    def _track_rest(self):
        """``resting``: no object's box centre moved more than REST_DISPLACEMENT within the
        last REST_WINDOW seconds (False until a full window has been seen). The centres are
        recorded every sample, the test made every REST_CHECK samples: it only gates the
        coarse step, and anything pushed shows as a contact at once."""
        idx = self.obj_idx
        c = 0.5 * (self.lo[idx] + self.hi[idx])
        hist = self._history
        hist.append((self.t, c))
        while len(hist) > 1 and hist[1][0] <= self.t - REST_WINDOW + 1e-9:
            hist.popleft()
        self._since_check += 1
        if self._since_check >= REST_CHECK:
            self.rest_test()

    def rest_test(self):
        """Run the rest test on the recorded window now (the kinematic waypoints ask before
        each one rather than every REST_CHECK samples); returns ``resting``."""
        if not self.obj_idx:
            return self.resting
        self._since_check = 0
        hist = self._history
        if hist[0][0] > self.t - REST_WINDOW + 1e-9:
            self.resting = False  # not a full window yet
            return False
        ref = np.stack([h[1] for h in hist])
        self.resting = bool(np.abs(ref - hist[-1][1]).max() <= REST_DISPLACEMENT)
        return self.resting

    def sample(self, h):
        """(min distance to objects, its pair, min distance to the shelf, penetrations) after a
        step of ``h`` seconds."""
        p, cid = self.p, self.cid
        gap = self._boxes(h)
        reach = self.query + BOX_SLACK
        near = gap <= reach
        # Per arm link: a query for the whole arm runs the narrow phase for every link; one
        # per near link, in link order, returns the same points in the same order.
        links = self.arm_links
        near_arm = near[:-1]
        near_links = [()] * len(self.others)
        for i in np.flatnonzero(near_arm.any(axis=0)).tolist():
            near_links[i] = [links[j] for j in np.flatnonzero(near_arm[:, i]).tolist()]
        near_target = near[-1].tolist()
        dmin, pair, dshelf, hits = np.inf, ("", ""), np.inf, []
        others, names, is_shelf = self.others, self.names, self.is_shelf
        query = self.query
        dist = self.dist
        dist.fill(np.inf)
        row = {j: r for r, j in enumerate(links)}
        t_row = len(links)
        for mover, mname in ((self.arm, "arm"), (self.target, "target")):
            for i, b in enumerate(others):
                if mover == self.target:
                    if not near_target[i]:
                        continue
                    points = p.getClosestPoints(mover, b, query, physicsClientId=cid)
                    self.n_queries += 1
                else:
                    if not near_links[i]:
                        continue
                    points = []
                    for j in near_links[i]:
                        points += p.getClosestPoints(
                            mover, b, query, linkIndexA=j, physicsClientId=cid
                        )
                    self.n_queries += len(near_links[i])
                for c in points:
                    d = c[8]
                    r = t_row if mover == self.target else row[c[3]]
                    if d < dist[r, i]:
                        dist[r, i] = d
                    if is_shelf[i]:
                        dshelf = min(dshelf, d)
                    elif d < dmin:
                        dmin, pair = d, (mname, names[i])
                    if d < 0:
                        hits.append((mname, c[3], names[i], -d, c[5]))
            # Contacts the solver made this step (one query per mover, filtered).
            for c in p.getContactPoints(bodyA=mover, physicsClientId=cid):
                if c[2] in self.other_set and (c[8] <= 0 or c[9] > 0):
                    hits.append((mname, c[3], self.sim.names[c[2]], max(-c[8], 0.0), c[5]))
        self.n_samples += 1
        return dmin, pair, dshelf, hits

    def kinematic_ok(self, move, move_z, lead=0.0):
        """True when no mover can come within COARSE_CLEARANCE of anything over a move whose
        points travel at most ``move`` (and vertically ``move_z``; per joint link, shape (7,))
        from the state of the last sample, nothing is within ``lead`` (m) of that either
        (see KINEMATIC_LEAD_TIME), and every other object rests.

        Per mover and body: the sampled distance (the query distance where the pair was not
        queried: its boxes are farther apart) must exceed COARSE_CLEARANCE plus
        KINEMATIC_SLACK times the mover's bound. Against the board (ceiling), for a mover
        whose box lies above (below) the slab's top (bottom) face and within its extent in x
        and y, the sampled distance is the vertical gap and only the vertical bound counts:
        the held object is carried 3 mm above the board.
        """
        f = self.mover_frame
        bound = np.where(f >= 0, np.asarray(move, float)[f], 0.0)
        bound_z = np.where(f >= 0, np.asarray(move_z, float)[f], 0.0)
        need = (
            lead
            + COARSE_CLEARANCE
            + KINEMATIC_SLACK * np.repeat(bound[:, None], len(self.others), 1)
        )
        M = self.M
        for i, side in self.slabs:
            lo, hi = self.lo[i], self.hi[i]
            inside = np.all((M[:, 0, :2] >= lo[:2]) & (M[:, 1, :2] <= hi[:2]), axis=1)
            clear_side = M[:, 0, 2] >= hi[2] if side > 0 else M[:, 1, 2] <= lo[2]
            sel = inside & clear_side
            need[sel, i] = COARSE_CLEARANCE + KINEMATIC_SLACK * bound_z[sel]
        d = np.minimum(self.dist, self.query)
        return bool(np.all(d > need)) and self.rest_test()


# -- one simulator per process, reused across episodes ----------------------------------------
_REUSE = {"enabled": False, "sims": {}}


def set_reuse(enabled=True):
    """Keep a process's simulators open across :func:`shared_simulation` calls.

    A batch worker calls this once: each episode then resets the world in the open client
    (:meth:`Simulation.reset`) instead of connecting, loading the IK copy of the arm and
    disconnecting again. ``False`` closes the kept simulators.
    """
    _REUSE["enabled"] = bool(enabled)
    if not enabled:
        for sim in _REUSE["sims"].values():
            sim.close()
        _REUSE["sims"].clear()


@contextlib.contextmanager
def shared_simulation(scene, **options):
    """``with shared_simulation(scene) as sim``: a :class:`Simulation` of ``scene``.

    Without :func:`set_reuse` it is ``with Simulation(scene, **options)``. With it, the
    process's simulator for these options is reset to the scene (a fresh one the first time),
    and kept open afterwards; an exception inside the block closes it instead, so a failed
    episode never leaves its state to the next.
    """
    if not _REUSE["enabled"]:
        with Simulation(scene, **options) as sim:
            yield sim
        return
    key = tuple(sorted(options.items()))
    sim = _REUSE["sims"].pop(key, None)
    try:
        sim = Simulation(scene, **options).__enter__() if sim is None else sim.reset(scene)
    except BaseException:
        if sim is not None:
            sim.close()
        raise
    ok = False
    try:
        yield sim
        ok = True
    finally:
        if ok and sim.cid is not None and _REUSE["enabled"]:
            _REUSE["sims"][key] = sim
        else:
            sim.close()


def observation_table_key(shelf, max_height=None, tol=0.01, lateral=0.0):
    """Key of a shipped observation pose: a hash of everything the search depends on (the
    shelf, the arm's URDF and base offset, the search's arguments and version, PyBullet's API
    version, whose IK and collision queries the search runs)."""
    import pybullet as p  # heavy optional dependency (sim extra)

    d = {
        "shelf": shelf.to_dict(),
        "urdf": hashlib.sha256(URDF_PATH.read_bytes()).hexdigest(),
        "arm_base_offset": list(ARM_BASE_OFFSET),
        "max_height": max_height,
        "tol": tol,
        "search": _OBS_SEARCH_VERSION,
        "pybullet": p.getAPIVersion(),
    }
    if lateral:  # the main view's key predates side views
        d["lateral"] = float(lateral)
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:32]


_OBS_TABLE = {}


def _observation_table():
    if "t" not in _OBS_TABLE:
        try:
            _OBS_TABLE["t"] = json.loads(OBSERVATION_TABLE.read_text())["poses"]
        except (OSError, ValueError, KeyError):
            _OBS_TABLE["t"] = {}
    return _OBS_TABLE["t"]


def write_observation_table(scenes=None):
    """Search the observation pose of each scene's shelf and write the shipped table.

    Default: the default scene (its shelf is also every generated scene's). Run
    ``python -c "import robots._sim as s; s.write_observation_table()"`` after changing the
    arm, the shelf defaults or the search (``tests/test_sim_throughput.py`` checks the table).
    """
    import robots  # the package root imports this module: at call time only

    scenes = [robots.default_scene()] if scenes is None else list(scenes)
    poses = {}
    for sc in scenes:
        with Simulation(sc) as sim:
            q = sim._search_observation_q()
            sim._obs_q = q
            poses[observation_table_key(sc.shelf)] = [float(v) for v in q]
            for dy in SIDE_VIEWS:
                qs = sim._search_observation_q(lateral=dy)
                key = observation_table_key(sc.shelf, lateral=dy)
                poses[key] = "unreachable" if qs is None else [float(v) for v in qs]
    text = json.dumps({"about": "robots._sim.write_observation_table", "poses": poses}, indent=1)
    write_atomic(OBSERVATION_TABLE, text + "\n")
    _OBS_TABLE.clear()
    return poses


if __name__ == "__main__":  # pragma: no cover - regeneration helper
    print(write_observation_table())
