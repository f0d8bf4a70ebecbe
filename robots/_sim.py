"""The simulated shelf world: observation with the wrist camera, execution of SE(2) paths.

Grasp model (documented simplification): the arm's suction rod tip is placed on the centre of
the target's top face and a fixed constraint (``createConstraint(JOINT_FIXED)``, max force
500 N) joins tip and object, after the object is lifted ``lift`` metres off the board. The arm is
teleported (``resetJointState``) to the IK solution of the grasp pose; from there on it moves only
through its position-controlled motors, stepped by the physics.

The ceiling is transparent to cameras (it is moved out of the scene for the duration of a render
and put back): the paper's top-down view works while the ceiling still blocks the arm.
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.errors import ValidationError
from retrieval.geometry import wrap_angle
from robots._camera import PinholeCamera, ViewCamera, render
from robots._ik import CAMERA_LINK, REST_POSE, TCP_LINK, IKSolver, tool_down_quat
from robots._report import ExecutionReport, Observation
from robots._scene import CARRY_LIFT
from robots._urdf import JOINT_LOWER, JOINT_UPPER
from robots._video import VideoSpec, VideoWriter, draw_polyline, write_png
from robots._world import arm_base_pose, build_object, build_shelf, load_arm, object_color

__all__ = ["Observation", "ExecutionReport", "Simulation", "CONTACT_QUERY_DISTANCE"]

N_ARM = 7
CONTACT_QUERY_DISTANCE = 0.05  # closest-point queries look this far (m); clearances cap here
MOTOR_FORCE = 300.0
DISPLACEMENT_TOL = 1e-3
# Observation joint angles per shelf: the search costs seconds and depends only on the shelf
# (the arm base is placed relative to it).
_OBS_CACHE = {}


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
    """

    def __init__(self, scene, *, gui=False, renderer="tiny", time_step=1 / 240):
        if renderer not in ("tiny", "egl"):
            raise ValidationError("renderer", renderer, "expected 'tiny' or 'egl'")
        if not 1e-4 <= float(time_step) <= 0.05:
            raise ValidationError("time_step", time_step, "expected 1e-4..0.05 s")
        self.scene = scene
        self.gui = bool(gui)
        self.renderer = renderer
        self.time_step = float(time_step)
        self.cid = None
        self.renderer_used = None
        self._p = None

    # -- lifecycle --------------------------------------------------------------------------
    def __enter__(self):
        import pybullet as p

        self._p = p
        self.cid = p.connect(p.GUI if self.gui else p.DIRECT)
        try:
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
        if getattr(self, "_mesh_dir", None) is not None:
            self._mesh_dir.cleanup()
            self._mesh_dir = None

    def _setup(self):
        p, cid, sc = self._p, self.cid, self.scene
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(self.time_step, physicsClientId=cid)
        p.setPhysicsEngineParameter(numSolverIterations=80, physicsClientId=cid)
        self._egl = None
        self._render_flag = p.ER_TINY_RENDERER
        self.renderer_used = "tiny"
        if self.renderer == "egl":
            with contextlib.suppress(Exception):
                import pkgutil

                egl = pkgutil.get_loader("eglRenderer")
                pid = p.loadPlugin(egl.get_filename(), "_eglRendererPlugin", physicsClientId=cid)
                if pid >= 0:
                    self._egl = pid
                    self._render_flag = p.ER_BULLET_HARDWARE_OPENGL
                    self.renderer_used = "egl"
        self.shelf_ids = build_shelf(p, cid, sc.shelf)
        import tempfile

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
        self.ik = IKSolver(base_pos, base_quat)
        self.names = {b: n for n, b in self.bodies.items()}
        self.names.update({b: f"shelf/{k}" for k, b in self.shelf_ids.items()})
        self.names[self.arm] = "arm"
        self.time = 0.0
        self.n_steps = 0
        self._q = np.array(REST_POSE)
        self._obs_q = None
        self._ceiling_home = p.getBasePositionAndOrientation(self.shelf_ids["ceiling"], cid)
        self._park_arm()
        # Objects rest on the board within the contact margin; let that settle before anything
        # is measured.
        self.step(int(round(0.25 / self.time_step)))

    def _separate_touching(self):
        """Disable collisions between objects whose true footprints touch or overlap.

        The paper's fitted scene has three such pairs; left colliding, the solver would push
        them centimetres apart in the first step. Returns the name pairs.
        """
        from retrieval.geometry import pairwise_distances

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
        for _ in range(int(n)):
            self._p.stepSimulation(physicsClientId=self.cid)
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
    def observation_q(self, max_height=None, tol=0.01):
        """Joint angles of the highest reachable camera pose looking down at the shelf.

        The Gen3's wrist cannot fold far enough to look straight down from above the ceiling
        (joint 6 would need about 2.5 rad, its limit is 2.05), so the camera looks down and
        back at the interior centre on the board from a point above the open front: for
        ``x`` in ``x_max + {0, 0.1, 0.2}`` m on the centre line, the largest height (bisection
        to ``tol``, at most ``max_height`` above the board, default 1.5 m) with IK success
        (1 mm, 0.5 deg) and no contact with the shelf; the highest of these wins.
        """
        if self._obs_q is not None and max_height is None:
            return self._obs_q
        key = (self.scene.shelf, max_height, tol)
        if key in _OBS_CACHE:
            self._obs_q = _OBS_CACHE[key]
            return self._obs_q
        from robots._camera import look_at_pose

        sh = self.scene.shelf
        cx, cy = sh.center
        aim = (cx, cy, sh.z_board)
        z_lo = sh.z_board + sh.ceiling_height + sh.wall_thickness + 0.05
        z_hi = sh.z_board + (1.5 if max_height is None else float(max_height))
        # The look-down pose folds the wrist far from the rest pose: a few fixed restarts.
        seeds = [(0.0, 0.26, np.pi, -2.27, 0.0, -0.96, np.pi / 2), REST_POSE]
        seeds += list(np.random.default_rng(0).uniform(-2, 2, (12, N_ARM)))

        def attempt(x, z):
            T = look_at_pose((x, cy, z), aim, up=(-1.0, 0.0, 0.0))
            quat = Rotation.from_matrix(T[:3, :3]).as_quat()
            for seed in seeds:
                r = self.ik.solve(
                    [x, cy, z],
                    quat,
                    seed=np.clip(seed, JOINT_LOWER, JOINT_UPPER),
                    link=CAMERA_LINK,
                    max_iter=10,
                )
                if r.ok and self._arm_free(r.q):
                    return r.q
            return None

        best, best_z = None, -np.inf
        for x in sh.x_max + np.array([0.0, 0.1, 0.2]):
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
        if best is None:
            raise ValidationError("shelf", sh, "no collision-free camera pose over the shelf")
        _OBS_CACHE[key] = best
        if max_height is None:
            self._obs_q = best
        return best

    def _arm_free(self, q):
        p, cid = self._p, self.cid
        saved = self.arm_q()
        for j in range(N_ARM):
            p.resetJointState(self.arm, j, float(q[j]), physicsClientId=cid)
        free = True
        for k, b in self.shelf_ids.items():
            if k == "pedestal":
                continue
            if p.getClosestPoints(self.arm, b, 0.005, physicsClientId=cid):
                free = False
                break
        for j in range(N_ARM):
            p.resetJointState(self.arm, j, float(saved[j]), physicsClientId=cid)
        return free

    def camera_pose(self):
        pos, quat = self.link_pose(CAMERA_LINK)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(quat).as_matrix()
        T[:3, 3] = pos
        return T

    def observe(self, width=640, height=480, fov_deg=60.0, max_height=None):
        """Move to the observation pose and render the wrist camera.

        Returns
        -------
        Observation
        """
        q = self.observation_q(max_height)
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
        """(min distance, its pair, list of penetrations) for {arm, target} x others now."""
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
        from retrieval.validation import densify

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

        writer = VideoWriter(vspec) if vspec is not None else None
        frame_every = (
            max(1, int(round(1.0 / (vspec.fps * self.time_step)))) if vspec is not None else 0
        )
        path_xyz = np.c_[D[:, :2], np.full(len(D), z_carry - tobj.height / 2)]
        vcam = vspec.camera if vspec is not None else None

        def frame():
            if writer is not None:
                writer.add(
                    self.render_view(
                        vspec.width, vspec.height, vcam, path_xyz if vspec.draw_path else None
                    )
                )

        contacts, open_ep = [], {}
        dmin, dpair, dshelf_min = np.inf, ("", ""), np.inf
        err_p, err_a, err_t, err_ty = [], [], [], []
        lower, upper = np.array(JOINT_LOWER), np.array(JOINT_UPPER)
        limit_margin = np.inf
        q_prev = r0.q
        local_step = 0
        t0_sim = self.time
        n0 = self.n_steps

        def record(k):
            nonlocal dmin, dpair, dshelf_min
            d, pair, dshelf, hits = self._contacts_now(target, others)
            dshelf_min = min(dshelf_min, dshelf)
            if d < dmin:
                dmin, dpair = d, pair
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

        try:
            frame()
            for k in range(1, len(D)):
                x, y, th = D[k]
                quat_k = tool_down_quat(th)
                r = self.ik.solve([x, y, z_carry], quat_k, seed=q_prev)
                jump = float(np.max(np.abs(r.q - q_prev)))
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
                p.setJointMotorControlArray(
                    self.arm,
                    list(range(N_ARM)),
                    p.POSITION_CONTROL,
                    targetPositions=r.q.tolist(),
                    forces=[MOTOR_FORCE] * N_ARM,
                    positionGains=[0.2] * N_ARM,
                    physicsClientId=cid,
                )
                for _ in range(n_sub[k - 1]):
                    self.step()
                    local_step += 1
                    record(k)
                    if frame_every and local_step % frame_every == 0:
                        frame()
                q_prev = r.q
                tp, tq = self.link_pose(TCP_LINK)
                err_p.append(np.linalg.norm(tp - [x, y, z_carry]))
                err_a.append(
                    (Rotation.from_quat(tq) * Rotation.from_quat(quat_k).inv()).magnitude()
                )
                op = self.object_pose(sc.target)
                err_t.append(np.linalg.norm(op[:2] - [x, y]))
                # Heading of the held object against the path, modulo its half-turn symmetry.
                yaw_k = Rotation.from_quat(op[3:]).as_euler("ZYX")[0]
                err_ty.append(abs(0.5 * wrap_angle(2.0 * (yaw_k - th))))
            # Hold still, then measure what moved.
            for _ in range(int(round(settle_time / self.time_step))):
                self.step()
                local_step += 1
                record(len(D) - 1)
                if frame_every and local_step % frame_every == 0:
                    frame()
            frame()
        except BaseException:
            if writer is not None:
                writer.close(keep=False)
            raise
        if writer is not None:
            writer.close()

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
            },
        )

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
