"""One retrieval episode: scene -> depth image -> fitted superellipses -> plan -> IK execution.

Target rule
    The target is the object named by ``target`` or, by default, the scene's designated target
    (``ShelfScene.target``: the object the task asks for). Fitted objects are matched to the
    scene's objects by a minimum-cost assignment on centre distance (gated at ``MATCH_GATE``);
    the target's fitted superellipse is the one matched to it, i.e. the fitted object nearest to
    where the gripper grasps the target. No match: ``target_not_found``.

Planning input
    Built only from perception: the robot is the planned body, the target's fitted superellipse
    or, when a perceived obstacle reaches the gripper's height, one superellipse enclosing it
    and the gripper's footprint (:func:`planned_body`; its pose the start); the obstacles are
    every part perception hands over for the other objects (``FittedObject.parts``: they
    contain what was seen of each, flagged fits included as their fallback; a dropped obstacle
    is never safer). Perception runs on the depth image with the wrist sensor's noise
    (``depth_noise``) and the shelf interior as its region of interest. Workspace and goal
    come from the shelf (known geometry).

Execution
    The gripper holds the target rigidly where it grasped it, so the object follows the plan's
    *relative* motion: true pose at step k = P_k * P_0^-1 * T_0 (SE(2)), with P the planned
    poses of the fitted frame and T_0 the true grasp-time pose.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

import perception
import robots
from retrieval.episode._report import DISPLACEMENT_TOL, EpisodeReport
from retrieval.episode._stats import quantiles
from retrieval.errors import PlanningFailure, ValidationError
from retrieval.geometry import Superellipse, rot2
from retrieval.planning import plan
from retrieval.scenario import Scenario, load_scenario, read_mapping
from retrieval.tolerances import TOL
from retrieval.validation import body_clearances, densify

__all__ = [
    "EPISODE_PLAN_OPTIONS",
    "DEFAULT_SAFETY_MARGIN",
    "MATCH_GATE",
    "run_episode",
    "resolve_scene",
    "match_objects",
    "footprint_errors",
    "build_planning_scenario",
    "planned_body",
    "follow_grasp",
]

# Planner options of every episode plan (the figure re-plans with them too). Untightened: under
# perception error a retrieval wants clearance all along the path, not only at its bottleneck
# (with tightened paths seeds 14 and 42 failed: a contact and an 11 mm displacement;
# untightened both succeed, as at 60b6968).
EPISODE_PLAN_OPTIONS = {"tighten": False}

# Default planner safety margin (metres), from measured errors: over the 96 completed episodes
# among seeds 0-126 of `retrieval batch --episodes 200 --seed 0` (640x480, generated scenes),
# the true footprint sticks out of its fitted superellipse by 1.32 mm (95th percentile, n=768)
# for obstacles and 1.28 mm (n=96) for the held target; the carried object's tracking error
# is 0.50 mm (95th percentile of the per-episode maxima, n=75); PyBullet's convex collision
# shapes match the superellipse within 0.5 mm. 1.32 + 1.28 + 0.50 + 0.5 = 3.6 mm, rounded up:
# 4 mm. When no path exists with it, the episode falls back to 2 mm, then 0 (see run_episode);
# the report records the margin used. benchmarks/bench_episodes.py recomputes these figures.
DEFAULT_SAFETY_MARGIN = 0.004

# Planner failures a smaller safety margin can cure; the others (start or goal in collision
# with the fitted shapes themselves, time limit) do not depend on the margin.
MARGIN_RETRY_REASONS = ("passage_too_narrow", "no_path", "validation_failed")
REFERENCE_TIME_LIMIT = 60.0  # seconds for the ground-truth feasibility plan
# Seconds for each of the robot's own plans (one per margin tried): a robot that cannot find a
# path in a minute on a ten-object shelf reports ``time_limit`` rather than stalling a batch.
PLAN_TIME_LIMIT = 60.0
# Seconds for each margin before the last (then the margin is relaxed). A wall-clock budget
# makes a plan that needs about as long depend on the machine's load: at 3 s, with the unseen
# cover's extra obstacles, 45 of 200 episodes hit it and a seed's plan changed between two runs.
RUNG_TIME_LIMIT = 10.0
# Width (m) below which an unseen sliver of shelf is left free (perception.unseen_obstacles):
# about the thinnest object of the generated scenes (a blob, 6.6 mm across at its narrowest
# over seeds 0-59; the next, a domino, 12.6 mm). A looser 2 cm let 2 of 40 episodes touch.
UNSEEN_MIN_WIDTH = 0.008
UNSEEN_MODES = ("prefer", "cover", "ignore")

MATCH_GATE = 0.03  # metres: a fitted centre farther than this from a true one is no match

# Generated scenes: half the neighbours pybullet_data meshes (robots.generate_scene).
DEFAULT_OBJECTS = "mixed"

# The gripper's footprint at shelf height: the suction cup (robots._urdf.CUP_RADIUS, 15 mm)
# plus the clearance kept from walls (robots._scene.TOOL_CLEARANCE, 3 mm). Not imported from
# robots at module level (this module stays light).
TOOL_RADIUS = 0.015 + 0.003
CARRY_LIFT = 0.003  # robots._scene.CARRY_LIFT: the held object's base above the board

# Perception knows nothing of the shelf, so walls, posts and the front lip can come back as
# "objects". The robot knows its shelf: a fitted footprint reaching more than SHELF_TOL beyond
# the interior, or thinner than MIN_SEMI_AXIS, cannot be an object standing on the board.
SHELF_TOL = 0.01
MIN_SEMI_AXIS = 0.002


# -- scene ----------------------------------------------------------------------------------
def resolve_scene(scene=None, seed=None, objects=None):
    """A ``robots.ShelfScene`` and its display name.

    ``scene``: a ShelfScene; ``"default"`` (the embedded scene); ``"generated"`` or None with a
    ``seed`` (``robots.generate_scene(seed, objects=objects)``; ``objects`` one of
    ``"sq"``, ``"mesh"``, ``"mixed"``, default ``"mixed"``); None without a seed (default
    scene); or a path to a scene file (JSON/YAML written by ``robots``).
    """
    if scene is not None and not isinstance(scene, str | Path):
        return scene, getattr(scene, "name", None) or "custom"
    if scene is None:
        scene = "default" if seed is None else "generated"
    if scene == "default":
        return robots.default_scene(), "default"
    if scene == "generated":
        if seed is None:
            raise ValidationError("seed", None, "a generated scene needs a seed")
        mix = DEFAULT_OBJECTS if objects is None else objects
        name = f"generated-{int(seed)}" + ("" if mix == DEFAULT_OBJECTS else f"-{mix}")
        return robots.generate_scene(int(seed), objects=mix), name
    path = Path(scene)
    if not path.exists():
        raise ValidationError("scene", str(scene), "expected 'default', 'generated' or a file")
    return _load_scene_file(path), path.stem


def _load_scene_file(path):
    """A robots scene file, or any 2D scenario file (turned into a shelf scene)."""
    d = read_mapping(path, "scene")
    if isinstance(d, dict) and "shelf" in d and "objects" in d:
        return robots.ShelfScene.from_dict(d)
    return robots.ShelfScene.from_scenario(load_scenario(d))


# -- matching and errors --------------------------------------------------------------------
def match_objects(true_shapes, fitted_shapes, gate=MATCH_GATE):
    """Pairs ``(i_true, j_fitted)`` minimizing total centre distance, each within ``gate``.

    Returns
    -------
    list of (int, int)
    """
    if not true_shapes or not fitted_shapes:
        return []
    T = np.array([s.center for s in true_shapes], float)
    F = np.array([s.center for s in fitted_shapes], float)
    C = np.linalg.norm(T[:, None] - F[None], axis=-1)
    rows, cols = linear_sum_assignment(np.where(C <= gate, C, 1e6))
    return [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if C[i, j] <= gate]


def _canonical(s):
    """(a, b, theta) with a >= b and theta in [0, pi): the superellipse's symmetries removed."""
    a, b, th = s.a, s.b, s.theta
    if b > a:
        a, b, th = b, a, th + math.pi / 2
    return a, b, th % math.pi


def _iou(a, b, n=100):
    lo = np.minimum(a.bounds()[0], b.bounds()[0])
    hi = np.maximum(a.bounds()[1], b.bounds()[1])
    g = np.stack(np.meshgrid(*(np.linspace(lo[k], hi[k], n) for k in range(2))), -1).reshape(-1, 2)
    ia, ib = a.contains(g), b.contains(g)
    union = np.count_nonzero(ia | ib)
    return float(np.count_nonzero(ia & ib) / union) if union else 0.0


def _excess(a, b, n, n_ref=512):
    """Max distance from the boundary of ``a`` to ``b`` (0 where inside ``b``).

    Nearest dense boundary sample of ``b`` (KD-tree): for convex shapes of centimetre size
    and 512 samples the overestimate is a few micrometres.
    """
    pts = a.sample_boundary(n)
    out = ~b.contains(pts)
    if not out.any():
        return 0.0
    d, _ = cKDTree(b.sample_boundary(n_ref)).query(pts[out])
    return float(d.max())


def footprint_errors(true, fitted, n_boundary=256):
    """Errors of one fitted footprint against the true one (metres, radians).

    ``outward`` is how far the true footprint sticks out of the fitted one (max over its
    boundary): the error a safety margin must cover. ``inward`` the converse (fitted too big).
    """
    at, bt, tt = _canonical(true)
    af, bf, tf = _canonical(fitted)
    dth = abs((tf - tt + math.pi / 2) % math.pi - math.pi / 2)
    outward = _excess(true, fitted, n_boundary)
    inward = _excess(fitted, true, n_boundary)
    return {
        "center": float(np.linalg.norm(np.subtract(true.center, fitted.center))),
        "angle": float(dth) if at / bt >= 1.3 else None,
        "axes": float(max(abs(at - af), abs(bt - bf))),
        "eps": float(abs(true.eps - fitted.eps)),
        "outward": outward,
        "inward": inward,
        "iou": _iou(true, fitted),
    }


def _summarize_errors(per_object):
    out = {}
    for key in ("center", "angle", "axes", "eps", "outward", "iou"):
        q = quantiles([e[key] for e in per_object.values()])
        out[f"{key}_median"] = q["median"]
        out[f"{key}_max"] = q["max"]
    out["footprint_max"] = out["outward_max"]
    return out


def shelf_objects(fitted, shelf):
    """Split fitted footprints into those that can be objects on the shelf and the rest.

    Returns
    -------
    keep : list of int
        Indices into ``fitted``.
    rejected : list of dict
        ``{"index", "why", "sq"}`` with ``why`` in {"outside_shelf", "degenerate"}.
    """
    lo = np.array([shelf.x_min, shelf.y_min]) - SHELF_TOL
    hi = np.array([shelf.x_max, shelf.y_max]) + SHELF_TOL
    keep, rejected = [], []
    for j, s in enumerate(fitted):
        b_lo, b_hi = s.bounds()
        if min(s.a, s.b) < MIN_SEMI_AXIS:
            rejected.append({"index": j, "why": "degenerate", "sq": s.to_dict()})
        elif np.any(b_lo < lo) or np.any(b_hi > hi):
            rejected.append({"index": j, "why": "outside_shelf", "sq": s.to_dict()})
        else:
            keep.append(j)
    return keep, rejected


# -- planning scenario ----------------------------------------------------------------------
def planned_body(held, grasp_xy=None, tool_radius=0.0):
    """What moves at shelf height: one superellipse enclosing the held object's footprint and,
    when ``tool_radius > 0``, the gripper's footprint (a disk about the grasp point).

    Parameters
    ----------
    held : Superellipse
        The held object's footprint (world frame).
    grasp_xy : array-like, shape (2,), optional
        Where the gripper holds it (default: the footprint's centre, where the suction cup
        is put).
    tool_radius : float
        Radius (m) of the gripper's footprint at the height of the obstacles; 0 when the
        gripper is above every obstacle.

    Returns
    -------
    Superellipse
        The body (world frame); it contains the held footprint and the tool disk.
    """
    from retrieval.geometry._enclose import enclose  # pulls numba (0.8 s at import)

    if tool_radius <= 0:
        return held
    g = np.asarray(held.center if grasp_xy is None else grasp_xy, float)
    phi = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
    # The circumscribing 64-gon of the tool disk: the body contains the disk itself.
    disk = g + (tool_radius / np.cos(np.pi / 64)) * np.c_[np.cos(phi), np.sin(phi)]
    pts = np.concatenate([held.sample_boundary(256), disk])
    # The held footprint's own shape, scaled to take the tool in, is one candidate.
    body = enclose(pts, [held], n_angles=12)
    # Between boundary samples a curve can bulge past the body by micrometres: a denser
    # check, and 1e-4 of relative slack.
    s = max(1.0, float(body.gauge(held.sample_boundary(2048)).max())) * (1 + TOL.enclose)
    return Superellipse(body.a * s, body.b * s, body.eps, body.center, body.theta)


def build_planning_scenario(
    shelf_scenario, fitted, target_index, name="episode", obstacles=None, body=None
):
    """The planning problem seen by the robot.

    Parameters
    ----------
    shelf_scenario : retrieval.scenario.Scenario
        The scene's own scenario (``ShelfScene.to_scenario()``): only its workspace (the shelf
        interior extended past the open front) and goal are used.
    fitted : list of Superellipse
        Fitted footprints in the world xy frame.
    target_index : int
        Index in ``fitted`` of the held object.
    obstacles : list of Superellipse, optional
        What the robot must avoid (perception's obstacles of the other objects, see
        ``perception.PerceptionResult.obstacles``); default every fitted footprint but the
        target's.
    body : Superellipse, optional
        The planned body in the world frame (:func:`planned_body`); default the held
        object's fitted footprint. Its pose is the start.
    """
    robot = fitted[target_index] if body is None else body
    shelf_meta = ((shelf_scenario.meta or {}).get("robots") or {}).get("shelf")
    if obstacles is None:
        obstacles = tuple(s for j, s in enumerate(fitted) if j != target_index)
    obstacles = tuple(obstacles)
    return Scenario(
        name=name,
        dim=2,
        workspace_lower=shelf_scenario.workspace_lower,
        workspace_upper=shelf_scenario.workspace_upper,
        robot=Superellipse(robot.a, robot.b, robot.eps),
        start=(robot.center[0], robot.center[1], robot.theta),
        goal=shelf_scenario.goal,
        obstacles=obstacles,
        meta={
            "source": "perception",
            "target_index": int(target_index),
            **({"robots": {"shelf": shelf_meta}} if shelf_meta else {}),
        },
    )


def follow_grasp(poses, start_fitted, start_true):
    """Poses of the true object that follow the planned fitted-frame poses rigidly.

    Parameters
    ----------
    poses : array-like, shape (n, 3)
        Planned ``[x, y, theta]`` of the fitted frame; ``poses[0]`` is ``start_fitted``.
    start_fitted, start_true : array-like, shape (3,)

    Returns
    -------
    ndarray, shape (n, 3)
        ``T_k = P_k * F_0^-1 * T_0``.
    """
    P = np.asarray(poses, float)
    f0 = np.asarray(start_fitted, float)
    t0 = np.asarray(start_true, float)
    d = rot2(-f0[2]) @ (t0[:2] - f0[:2])
    dth = t0[2] - f0[2]
    pos = P[:, :2] + np.einsum("nij,j->ni", rot2(P[:, 2]), d)
    return np.column_stack([pos, P[:, 2] + dth])


# -- adapters to the other packages ---------------------------------------------------------
def _fitted_list(perc):
    objs = list(getattr(perc, "objects", []) or [])
    return objs, [o.sq for o in objs]


def _plan_dict(plan):
    if plan is None:
        return {}
    d = plan.to_dict() if hasattr(plan, "to_dict") else {}
    d.pop("scenario", None)
    d.pop("diagram", None)
    keep = {
        k: d.get(k)
        for k in (
            "status",
            "reason",
            "message",
            "planner",
            "arc_length",
            "min_distance",
            "min_distance_point",
            "timing_s",
            "smoothing",
            "total_turning",
        )
        if k in d
    }
    poses = getattr(plan, "poses", None)
    poses = np.zeros((0, 3)) if poses is None else np.asarray(poses, float).reshape(-1, 3)
    keep["n_poses"] = int(len(poses))
    keep["poses"] = poses.tolist()
    return keep


def _execution_dict(ex):
    d = dict(ex.to_dict()) if hasattr(ex, "to_dict") else dict(ex)
    disp = d.get("displacements") or {}
    vals = list(disp.values()) if isinstance(disp, dict) else list(disp)
    d["max_displacement"] = float(max(vals)) if vals else 0.0
    return d


def _plan(scenario, margin, **kw):
    for k, v in EPISODE_PLAN_OPTIONS.items():
        kw.setdefault(k, v)
    try:
        return plan(scenario, safety_margin=margin, **kw)
    except PlanningFailure as e:
        return _FailedPlan(e.reason, str(e))


def _neighbour_obstacles(objs, target, shift):
    """Every part perception hands over for the objects other than ``target`` (an index into
    ``objs``), moved by its object's fault-injection offset (``shift``: index -> (dx, dy))."""
    out = []
    for j, o in enumerate(objs):
        if j == target:
            continue
        dx, dy = shift.get(j, (0.0, 0.0))
        for part in getattr(o, "parts", ()) or (o.sq,):
            out.append(part.with_pose((part.center[0] + dx, part.center[1] + dy), part.theta))
    return out


def _with_priors(perc, keep, depth, obs, params):
    """The kept objects of ``perc`` with obstacles grown by perception's hidden-part priors
    (perceived again with them on: the priors change the parts only), or None when the second
    pass does not find the same objects."""
    again = perception.perceive(
        depth, obs.intrinsics, obs.camera_pose, params=replace(params, hidden_priors=True)
    )
    objs = [again.objects[j] for j in keep if j < len(again.objects)]
    first = [perc.objects[j] for j in keep]
    same = len(again.objects) == len(perc.objects) and all(
        np.allclose(a.sq.center, b.sq.center) for a, b in zip(objs, first, strict=True)
    )
    return objs if same else None


def _plan_rungs(scn, margin, explicit, planner_options):
    """Plan down the margin schedule: ``(plan, tried, margin used)``.

    Default margin: a preference, not a wall. Where the passage is too narrow for it, or no
    route keeps it through the turns, halve it, then plan without (the report says which
    margin was used). An explicit margin is used as given.
    """
    rungs = list(dict.fromkeys([margin] if explicit else [margin, margin / 2, 0.0]))
    tried = []
    for m in rungs:
        # Every rung gets the planner's complete stage (where the roadmap fails to keep a
        # margin, the lattice often still finds a path keeping it); the rungs before the
        # last get a shorter time limit, and running out of it also relaxes the margin.
        last = m == rungs[-1]
        opts = {"time_limit": PLAN_TIME_LIMIT if last else RUNG_TIME_LIMIT}
        plan = _plan(scn, m, **{**opts, **(planner_options or {})})
        tried.append({"margin": m, "status": plan.status, "reason": plan.reason})
        retry = MARGIN_RETRY_REASONS + (() if last else ("time_limit",))
        if plan.status == "success" or plan.reason not in retry:
            break
    return plan, tried, m


class _FailedPlan:
    """A planner that raised instead of returning a failed plan looks like one."""

    def __init__(self, reason, message):
        self.status, self.reason, self.message = "failure", reason, message
        self.poses = np.zeros((0, 3))
        self.min_distance = None

    def to_dict(self):
        return {"status": "failure", "reason": self.reason, "message": self.message}


# -- the episode ----------------------------------------------------------------------------
def _clock():
    """(wall, CPU) seconds now: stage times in both, the CPU ones for a shared machine."""
    return time.perf_counter(), time.process_time()


def _check_args(safety_margin, image_size):
    if safety_margin is not None and not (np.isfinite(safety_margin) and safety_margin >= 0):
        raise ValidationError("safety_margin", safety_margin, "expected metres >= 0")
    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise ValidationError("image_size", image_size, "expected (width, height)") from None
    if not (32 <= w <= 4096 and 32 <= h <= 4096):
        raise ValidationError("image_size", image_size, "expected 32..4096 pixels each")
    return w, h


def run_episode(
    scene=None,
    *,
    seed=None,
    target=None,
    safety_margin=None,
    video=None,
    image_size=(640, 480),
    obstacle_offsets=None,
    planner_options=None,
    objects=None,
    depth_noise=None,
    artifacts=None,
    side_views=None,
    unseen_space="prefer",
):
    """Run one retrieval episode and report it.

    Parameters
    ----------
    scene : ShelfScene, "default", "generated", path, or None
        See :func:`resolve_scene`. None: the default scene, or ``generate_scene(seed)`` when a
        seed is given.
    seed : int, optional
    target : str, optional
        Name of the object to retrieve (default: the scene's designated target).
    safety_margin : float, optional
        Metres added to the obstacles by the planner (default :data:`DEFAULT_SAFETY_MARGIN`).
    video : path, optional
        Write the execution to this mp4.
    image_size : (int, int)
        Depth image (width, height).
    obstacle_offsets : dict, optional
        Fault injection for tests: ``{object name: (dx, dy)}`` shifts that object's fitted
        superellipse before planning (a deliberately wrong obstacle).
    planner_options : dict, optional
        Extra keyword arguments for ``retrieval.planning.plan``.
    objects : {"sq", "mesh", "mixed"}, optional
        Neighbours of a generated scene (default :data:`DEFAULT_OBJECTS`).
    depth_noise : float, optional
        Gaussian z-noise (m) added to the depth image, seeded by the episode's seed (default
        ``perception.WRIST_DEPTH_NOISE``, 2 mm: a wrist RGB-D sensor at shelf range).
    side_views : sequence of float, optional
        Lateral offsets (m) of the camera views taken after the main one (default
        ``robots.SIDE_VIEWS``; ``()``: the main view alone). They shrink the part of the shelf
        that no view saw: every cell of it that no perceived object covers is an obstacle
        (:func:`perception.unseen_obstacles`) unless ``unseen_space`` is ``"ignore"``.
    unseen_space : {"prefer", "cover", "ignore"}
        ``"cover"``: the shelf that no view saw is an obstacle (safe by construction for
        objects at least :data:`UNSEEN_MIN_WIDTH` across); where no path avoids it, the
        episode fails with ``no_path`` and a detail saying whether the perceived objects
        alone would let it through. ``"ignore"``: only the perceived objects are obstacles,
        each extended by perception's priors for its hidden parts (plans may run through
        objects no view saw). ``"prefer"`` (default): the cover, and where it blocks every
        route the plan on the perceived objects alone; ``perception.unseen.used`` says which
        the executed plan avoided.
    artifacts : dict, optional
        Receives what the report does not carry: ``"plan"``, the robot's last plan (its
        diagram included), once planning has run. ``retrieval episode`` draws its figure from
        it instead of planning again.

    Returns
    -------
    EpisodeReport
    """
    w, h = _check_args(safety_margin, image_size)
    if objects is not None and objects not in ("sq", "mesh", "mixed"):
        raise ValidationError("objects", objects, "expected 'sq', 'mesh' or 'mixed'")
    if side_views is not None:
        try:
            side_views = tuple(float(v) for v in side_views)
        except (TypeError, ValueError):
            raise ValidationError("side_views", side_views, "expected offsets in metres") from None
        if not all(np.isfinite(v) and abs(v) <= 0.5 for v in side_views):
            raise ValidationError("side_views", side_views, "expected offsets within 0.5 m")
    if unseen_space not in UNSEEN_MODES:
        raise ValidationError("unseen_space", unseen_space, f"expected one of {UNSEEN_MODES}")
    if depth_noise is not None and not (np.isfinite(depth_noise) and 0 <= depth_noise <= 0.05):
        raise ValidationError("depth_noise", depth_noise, "expected metres in [0, 0.05]")
    margin = DEFAULT_SAFETY_MARGIN if safety_margin is None else float(safety_margin)
    times, times_cpu = {}, {}
    t_all = _clock()

    def lap(stage, t0):
        times[stage] = time.perf_counter() - t0[0]
        times_cpu[stage] = time.process_time() - t0[1]

    t0 = _clock()
    shelf, scene_name = resolve_scene(scene, seed, objects)
    noise = perception.WRIST_DEPTH_NOISE if depth_noise is None else float(depth_noise)
    names = [o.name for o in shelf.objects]
    target_name = shelf.target if target is None else str(target)
    if target_name not in names:
        raise ValidationError("target", target, f"no such object; the scene has {names}")
    truth = {o.name: o.footprint for o in shelf.objects}
    shelf_scn = shelf.to_scenario()
    lap("scene", t0)

    base = {
        "scene": scene_name,
        "seed": None if seed is None else int(seed),
        "target": target_name,
        "safety_margin": margin,
        "ground_truth": {"objects": {n: truth[n].to_dict() for n in names}},
    }
    base["ground_truth"]["depth_noise"] = noise
    kinds = {o.name: (o.mesh if o.kind == "mesh" else o.kind) for o in shelf.objects}
    base["ground_truth"]["kinds"] = kinds

    def finish(reason=None, detail=None, **fields):
        lap("total", t_all)
        return EpisodeReport(
            success=reason is None,
            reason=reason,
            detail=detail,
            times=dict(times),
            times_cpu=dict(times_cpu),
            **base,
            **fields,
        )

    # The exit exists on the true geometry? (Cheap: one 2D plan. Separates perception/planner
    # failures from scenes that have no way out at all.)
    t0 = _clock()
    # Bounded: one generated scene took the planner 368 s on its true geometry; past the limit
    # feasibility is recorded as unknown (None) instead of stalling the episode.
    ref_opts = {"time_limit": REFERENCE_TIME_LIMIT, **(planner_options or {})}
    gt_plan = _plan(
        shelf_scn.replace(obstacles=tuple(truth[n] for n in names if n != target_name)),
        0.0,
        **ref_opts,
    )
    gt_feasible = getattr(gt_plan, "status", None) == "success"
    if getattr(gt_plan, "reason", None) == "time_limit":
        gt_feasible = None
    lap("reference_plan", t0)

    t0 = _clock()
    with contextlib.ExitStack() as stack:
        # A batch worker's simulator is reset to this scene, not rebuilt (robots._sim.set_reuse).
        sim = stack.enter_context(robots._sim.shared_simulation(shelf))
        lap("sim_setup", t0)
        t0 = _clock()
        views = sim.observe_views(w, h, laterals=side_views)
        obs = views[0]
        lap("observe", t0)

        t0 = _clock()
        try:
            depth = obs.depth
            if noise > 0:
                rng = np.random.default_rng([0 if seed is None else int(seed), 2])
                depth = perception.add_depth_noise(depth, noise, 0.0, rng)
            # The robot knows its shelf: only points above the interior can be objects, which
            # keeps objects that touch a wall apart from the wall.
            # With the unseen shelf covered (below), the obstacles need not guess what the
            # view hides of their objects: that is unseen board, inside the cover.
            params = perception.shelf_params(shelf, hidden_priors=unseen_space == "ignore")
            perc = perception.perceive(depth, obs.intrinsics, obs.camera_pose, params=params)
            coverage = perc.coverage
            if coverage is not None and perc.plane is not None:
                # The side views only say where the board was seen: every cell seen in no
                # view and covered by no perceived object becomes an obstacle below.
                for k, o in enumerate(views[1:], start=3):
                    d = o.depth
                    if noise > 0:
                        rng = np.random.default_rng([0 if seed is None else int(seed), k])
                        d = perception.add_depth_noise(d, noise, 0.0, rng)
                    cov = perception.view_coverage(
                        d, o.intrinsics, o.camera_pose, perc.plane, coverage
                    )
                    coverage = coverage.union(cov)
        except ValidationError:
            raise
        except Exception as e:  # noqa: BLE001 - a robot reports a failed perception, not a crash
            lap("perceive", t0)
            return finish(
                "perception_failed",
                f"{type(e).__name__}: {e}",
                perception={"n_true": len(names)},
                ground_truth_feasible=gt_feasible,
            )
        lap("perceive", t0)
        objs, fitted = _fitted_list(perc)
        if getattr(perc, "status", "ok") != "ok" or not fitted:
            msg = getattr(perc, "message", "") or "perception fitted no object"
            return finish(
                "nothing_seen",
                f"{getattr(perc, 'status', '')}: {msg}",
                perception={"n_true": len(names), "n_fitted": 0, "n_matched": 0},
                ground_truth_feasible=gt_feasible,
            )

        t0 = _clock()
        keep, rejected = shelf_objects(fitted, shelf.shelf)
        objs = [objs[j] for j in keep]
        fitted = [fitted[j] for j in keep]
        pairs = match_objects([truth[n] for n in names], fitted)
        fit_of = {names[i]: j for i, j in pairs}
        lap("match", t0)
        t0 = _clock()
        per_obj = {names[i]: footprint_errors(truth[names[i]], fitted[j]) for i, j in pairs}
        pinfo = {
            "n_true": len(names),
            "n_fitted": len(fitted) + len(rejected),
            "n_matched": len(pairs),
            "n_flagged": int(sum(bool(getattr(o.quality, "flagged", False)) for o in objs)),
            "n_rejected": len(rejected),
            "rejected": rejected,
            "flagged": [
                names[i] for i, j in pairs if bool(getattr(objs[j].quality, "flagged", False))
            ],
            "unmatched_true": [n for n in names if n not in fit_of],
            "errors": _summarize_errors(per_obj) if per_obj else {},
            "objects": per_obj,
            "timing_s": dict(getattr(perc, "timings", None) or {}),
            "n_dropped_blobs": int(getattr(perc, "n_dropped_blobs", 0)),
        }
        lap("evaluate", t0)
        if not fitted:
            return finish(
                "nothing_seen",
                "every fitted footprint was shelf structure",
                perception=pinfo,
                ground_truth_feasible=gt_feasible,
            )
        if target_name not in fit_of:
            return finish(
                "target_not_found",
                f"no fitted object within {MATCH_GATE} m of {target_name}",
                perception=pinfo,
                ground_truth_feasible=gt_feasible,
            )

        if obstacle_offsets:
            fitted = list(fitted)
            for name, (dx, dy) in obstacle_offsets.items():
                j = fit_of.get(name)
                if j is None:
                    raise ValidationError("obstacle_offsets", name, "not a matched object")
                s = fitted[j]
                fitted[j] = s.with_pose((s.center[0] + dx, s.center[1] + dy), s.theta)
        shift = {fit_of[name]: d for name, d in (obstacle_offsets or {}).items()}
        obstacles = _neighbour_obstacles(objs, fit_of[target_name], shift)
        # The planned body is what moves at shelf height: the held object and, where an
        # obstacle reaches the gripper's height, the gripper (the suction cup on the held
        # object's top, kept TOOL_CLEARANCE from everything).
        ti = fit_of[target_name]
        top = objs[ti].height + CARRY_LIFT
        in_play = any(o.height >= top for j, o in enumerate(objs) if j != ti)
        body = planned_body(fitted[ti], tool_radius=TOOL_RADIUS if in_play else 0.0)
        pinfo["planned_body"] = {"tool_included": bool(in_play), "sq": body.to_dict()}
        # What no view saw may hold an object: covered (unseen_space "cover" or "prefer"),
        # slivers thinner than UNSEEN_MIN_WIDTH aside.
        unseen, covered = (), coverage is not None and unseen_space != "ignore"
        if covered:
            unseen = perception.unseen_obstacles(
                coverage, known=obstacles, clear=[body], min_width=UNSEEN_MIN_WIDTH
            )
        t0 = _clock()
        explicit = safety_margin is not None
        scn = build_planning_scenario(
            shelf_scn, fitted, ti, name=scene_name, obstacles=obstacles + list(unseen), body=body
        )
        plan, tried, m = _plan_rungs(scn, margin, explicit, planner_options)
        used, blocks = ("cover" if covered else "ignore"), None
        if unseen and plan.status != "success" and plan.reason in MARGIN_RETRY_REASONS:
            # Would the perceived objects alone let it through (each grown by perception's
            # priors for its hidden parts)? Then what blocks the way is shelf that no view
            # saw: "prefer" takes that plan, "cover" only says so.
            prior_objs = _with_priors(perc, keep, depth, obs, params) or objs
            seen_only = scn.replace(obstacles=tuple(_neighbour_obstacles(prior_objs, ti, shift)))
            other, tried2, m2 = _plan_rungs(seen_only, margin, explicit, planner_options)
            blocks = other.status == "success"
            if blocks and unseen_space == "prefer":
                plan, scn, m, used = other, seen_only, m2, "ignore"
                tried = tried + [{**t, "unseen": "ignore"} for t in tried2]
        pinfo["unseen"] = {
            "n_views": len(views),
            "free_fraction": None if coverage is None else coverage.free_fraction,
            "mode": unseen_space,
            "used": used,
            "n_obstacles": len(unseen) if used == "cover" else 0,
            "blocks": blocks,
        }
        base["safety_margin"] = m
        lap("plan", t0)
        if artifacts is not None:
            artifacts["plan"] = plan
        pdict = _plan_dict(plan)
        pdict["margins_tried"] = tried
        common = {
            "perception": pinfo,
            "plan": pdict,
            "scenario": scn.to_dict(),
            "ground_truth_feasible": gt_feasible,
        }
        if pdict.get("status") != "success":
            detail = pdict.get("reason")
            if blocks:
                detail = f"{detail}: only through unobserved shelf"
            return finish("no_path", detail, **common)

        tt = truth[target_name]
        # The footprint is symmetric under a half turn: take the true heading nearest the
        # fitted one so the wrist does not turn by pi for nothing.
        th = tt.theta + np.pi * np.round((scn.start[2] - tt.theta) / np.pi)
        true_start = (tt.center[0], tt.center[1], th)
        exec_poses = follow_grasp(plan.poses, scn.start, true_start)
        t0 = _clock()
        ex = sim.execute_se2_path(exec_poses, video=None if video is None else str(video))
        lap("execute", t0)

    exd = _execution_dict(ex)
    clearance = {
        "planned": pdict.get("min_distance"),
        "true_geometry": _true_clearance(
            tt, [truth[n] for n in names if n != target_name], exec_poses
        ),
        "simulated": exd.get("min_clearance"),
    }
    vinfo = _video_info(video) if video is not None else None
    common.update(execution=exd, clearance=clearance, video=vinfo)
    # A contact usually causes what follows (an IK failure, a push): report it first.
    if exd.get("contacts"):
        text = _contact_text(exd["contacts"][0], len(exd["contacts"]))
        if exd.get("ik_failed"):
            text += f"; then IK failed: {exd.get('ik_message')}"
        return finish("contact_during_execution", text, **common)
    if exd.get("ik_failed"):
        return finish("ik_unreachable", exd.get("ik_message"), **common)
    if exd["max_displacement"] > DISPLACEMENT_TOL:
        return finish(
            "object_displaced",
            f"max displacement {1e3 * exd['max_displacement']:.2f} mm without a sampled contact",
            **common,
        )
    if not exd.get("target_out_of_shelf"):
        return finish("target_not_retrieved", "the target is still in the shelf", **common)
    return finish(None, None, **common)


def _contact_text(c, n):
    if isinstance(c, dict):
        a = c.get("body_a") or c.get("a") or c.get("link")
        b = c.get("body_b") or c.get("b") or c.get("other")
        return f"{n} contacts, first {a} with {b}"
    return f"{n} contacts, first {c}"


def _true_clearance(target_shape, others, exec_poses):
    """Exact min distance of the true target along the executed path to the true objects."""
    if not others:
        return None
    body = Superellipse(target_shape.a, target_shape.b, target_shape.eps)
    D = densify(exec_poses, 2)
    return float(body_clearances(body, others, D, 2).min())


def _video_info(path):
    import imageio_ffmpeg  # optional dependency (sim extra), video only

    n, secs = imageio_ffmpeg.count_frames_and_secs(str(path))
    return {"path": str(path), "frames": int(n), "duration_s": float(secs)}
