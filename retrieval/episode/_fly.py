"""The 3D drone flight as one job: plan an SE(3) path, replay it in PyBullet, report it.

Scene
    A built-in 3D scenario by name (default ``pillars-3d``, the paper's narrow passage) or a
    scenario file (JSON/YAML, ``retrieval.scenario``; e.g. the hard corpus's ``room-3d`` and
    ``tunnel-3d`` scenes in ``benchmarks/corpus/scenes``).

Replay
    :class:`robots.DroneSimulation` flies the plan's poses, densified to a quarter of the
    robot's shortest semi-axis and 2 degrees, at ``speed`` m/s (and at most ``angular_speed``
    rad/s of rotation), querying PyBullet's closest points at every pose: contacts (with
    simulated times and body names), the clearance along the flight, and whether the body
    leaves the workspace. The exact body distances of the same replayed poses
    (``retrieval.validation.body_clearances``) are reported beside PyBullet's: the planner's
    ``min_distance`` is the exact minimum over the continuous path, the simulator's is that of
    inscribed convex hulls (within 2 mm above the exact one, see :mod:`robots._drone`).

Attitude smoothness
    The path densified by translation only (steps of ``ATTITUDE_STEP`` times the shortest
    semi-axis, the rotation not capped), the largest rotation between consecutive poses
    (degrees) and its rate per metre; and the largest angular velocity of the replay.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import robots
from retrieval.episode._fly_figure import plot_flight
from retrieval.errors import ValidationError
from retrieval.planning import BUILTIN_SCENARIOS, builtin_scenario
from retrieval.planning import plan as make_plan
from retrieval.scenario import Scenario, read_mapping, write_atomic
from retrieval.tolerances import TOL
from retrieval.validation import body_clearances, densify, pose_rotations
from robots._drone import ChaseCamera, step_angles
from robots._video import VideoSpec

__all__ = [
    "DEFAULT_SCENE",
    "DEFAULT_SPEED",
    "DEFAULT_ANGULAR_SPEED",
    "DEFAULT_FPS",
    "FLIGHT_FAILURES",
    "Flight",
    "FlyResult",
    "builtin_3d_scenes",
    "resolve_scene",
    "replay",
    "attitude_smoothness",
    "run_flight",
]

DEFAULT_SCENE = "pillars-3d"
DEFAULT_SPEED = 2.0  # m/s: the 14 m pillars flight takes 7 s
DEFAULT_ANGULAR_SPEED = math.pi / 2  # rad/s
# 20 frames per simulated second keeps the tilt through the gap smooth to the eye while the
# default flight renders in about 15 s on one shared core (TinyRenderer, 640 x 480).
DEFAULT_FPS = 20.0
ATTITUDE_STEP = 0.25  # of the shortest semi-axis: the replay's own translation step
# Failure reasons of a flight whose plan succeeded (a plan failure keeps the planner's reason).
FLIGHT_FAILURES = ("contact_during_flight", "left_workspace")


# -- scene ----------------------------------------------------------------------------------
def builtin_3d_scenes():
    """Names of the built-in 3D scenarios, sorted."""
    return sorted(n for n, make in BUILTIN_SCENARIOS.items() if make().dim == 3)


def resolve_scene(scene=None):
    """A 3D scenario and its display name.

    Parameters
    ----------
    scene : Scenario, str, path or None
        A scenario, a built-in name (None: :data:`DEFAULT_SCENE`) or a scenario file.

    Returns
    -------
    (Scenario, str)
    """
    if isinstance(scene, Scenario):
        scn = scene
    else:
        key = DEFAULT_SCENE if scene is None else str(scene)
        path = Path(key)
        if key in BUILTIN_SCENARIOS and not path.exists():
            scn = builtin_scenario(key)
        elif path.is_dir():
            raise ValidationError("scene", key, "is a directory; expected a scenario file")
        elif path.is_file():
            try:
                scn = Scenario.from_dict(read_mapping(path, "scene"))
            except OSError as e:
                raise ValidationError("scene", key, f"cannot read: {e.strerror}") from None
        else:
            valid = ", ".join(builtin_3d_scenes())
            raise ValidationError("scene", key, f"no such file or built-in 3D scene ({valid})")
    if scn.dim != 3:
        valid = ", ".join(builtin_3d_scenes())
        raise ValidationError(
            "scene", scn.name, f"is a {scn.dim}D scenario; fly needs a 3D one ({valid})"
        )
    return scn, scn.name


def check_args(speed, angular_speed, margin, width, height, fps):
    """Raise :class:`ValidationError` naming the first bad value."""

    def finite(x):
        return isinstance(x, int | float) and math.isfinite(x)

    if not (finite(speed) and 0 < speed <= 1000):
        raise ValidationError("speed", speed, "expected m/s in (0, 1000]")
    if not (finite(angular_speed) and angular_speed > 0):
        raise ValidationError("angular_speed", angular_speed, "expected rad/s > 0")
    if not (finite(margin) and margin >= 0):
        raise ValidationError("margin", margin, "expected metres >= 0")
    for name, v in (("width", width), ("height", height)):
        if not (isinstance(v, int) and 16 <= v <= 4096 and v % 2 == 0):
            raise ValidationError(name, v, "expected an even number of pixels in 16..4096")
    if not (finite(fps) and 1 <= fps <= 120):
        raise ValidationError("fps", fps, "expected 1..120 frames per second")


# -- replay ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Flight:
    """A replayed path: the simulator's report plus the exact clearances of its poses.

    Attributes
    ----------
    report : robots.FlightReport
        With the per-pose series (``poses`` (m, 7), ``times`` (m,), ``clearances`` (m,)).
    exact : ndarray, shape (m,)
        Exact body-to-obstacle distance at each replayed pose (min over obstacles).
    attitude : dict
        :func:`attitude_smoothness` of the flown poses, plus the replay's angular rate.
    """

    report: object
    exact: np.ndarray
    attitude: dict

    @property
    def contacts(self):
        return list(self.report.contacts)

    @property
    def narrowest(self):
        """Index of the replayed pose of least exact clearance."""
        return int(np.argmin(self.exact)) if len(self.exact) else 0

    def to_dict(self):
        r = self.report
        k = self.narrowest
        return {
            "success": bool(r.success),
            "n_poses": int(r.n_poses),
            "contacts": [dict(c) for c in r.contacts],
            "n_contacts": len(r.contacts),
            "out_of_bounds": bool(r.out_of_bounds),
            "out_of_bounds_time": r.out_of_bounds_time,
            "min_clearance_simulated": float(r.min_clearance),
            "min_clearance_simulated_time": r.min_clearance_time,
            "min_clearance_obstacle": f"obstacle_{r.min_clearance_obstacle}"
            if r.min_clearance_obstacle >= 0
            else None,
            "min_clearance_exact": _num(self.exact[k]) if len(self.exact) else None,
            "min_clearance_exact_time": float(r.times[k]),
            "narrowest_pose": np.asarray(r.poses[k], float).tolist(),
            "sim_duration_s": float(r.sim_time_s),
            "wall_time_s": float(r.wall_time_s - r.render_time_s),
            "render_time_s": float(r.render_time_s),
            "attitude": self.attitude,
        }


def attitude_smoothness(robot, poses, step=None):
    """Largest rotation between consecutive poses densified by translation only.

    Parameters
    ----------
    robot : Superquadric
    poses : array-like, shape (n, 7)
    step : float, optional
        Metres between densified poses; default ``ATTITUDE_STEP`` times the shortest
        semi-axis. A turn in place stays one step (its whole angle).

    Returns
    -------
    dict
        ``max_step_deg`` (largest angle between consecutive poses), ``step_m``,
        ``max_rate_deg_per_m`` (the same per metre of travel, over steps that travel),
        ``total_turning_deg``, ``max_tilt_deg`` (shortest body axis from the vertical).
    """
    P = np.asarray(poses, float)
    h = ATTITUDE_STEP * float(np.min(robot.axes)) if step is None else float(step)
    D = densify(P, 3, max_step=h, max_angle=np.inf)
    ang = np.degrees(step_angles(D[:, 3:])) if len(D) > 1 else np.zeros(0)
    dl = np.linalg.norm(np.diff(D[:, :3], axis=0), axis=1)
    moving = dl > TOL.rel * h
    short = int(np.argmin(robot.axes))
    tilt = np.degrees(np.arccos(np.clip(np.abs(pose_rotations(D, 3)[:, 2, short]), 0, 1)))
    return {
        "max_step_deg": float(ang.max()) if ang.size else 0.0,
        "step_m": h,
        "max_rate_deg_per_m": float((ang[moving] / dl[moving]).max()) if moving.any() else 0.0,
        "total_turning_deg": float(ang.sum()),
        "max_tilt_deg": float(tilt.max()),
    }


def replay(
    scenario,
    poses,
    *,
    speed=DEFAULT_SPEED,
    angular_speed=DEFAULT_ANGULAR_SPEED,
    video=None,
    width=640,
    height=480,
    fps=DEFAULT_FPS,
    camera=None,
):
    """Fly ``poses`` (n, 7) through ``scenario`` in PyBullet and measure the flight.

    Parameters
    ----------
    scenario : Scenario
        3D.
    poses : array-like, shape (n, 7)
        Any path (a plan's, or a deliberately wrong one).
    speed, angular_speed : float
        m/s and rad/s of the replay clock.
    video : path, optional
        An mp4 filmed by ``camera`` (default: a :class:`robots._drone.ChaseCamera`).
    width, height, fps : int, int, float

    Returns
    -------
    Flight
    """
    check_args(speed, angular_speed, 0.0, width, height, fps)
    spec = None
    if video is not None:
        spec = VideoSpec(str(video), width, height, fps, camera or ChaseCamera())
    with robots.DroneSimulation(scenario) as sim:
        rep = sim.fly(poses, speed=speed, angular_speed=angular_speed, video=spec)
    D = rep.poses
    if scenario.obstacles:
        exact = body_clearances(scenario.robot, scenario.obstacles, D, 3).min(axis=1)
    else:
        exact = np.full(len(D), np.inf)
    att = attitude_smoothness(scenario.robot, poses)
    dt = np.diff(rep.times)
    rate = np.degrees(step_angles(D[:, 3:])) / np.where(dt > 0, dt, np.inf)
    att["max_rate_deg_per_s"] = float(rate.max()) if rate.size else 0.0
    att["replay_max_step_deg"] = float(np.degrees(step_angles(D[:, 3:])).max()) if dt.size else 0.0
    return Flight(rep, exact, att)


# -- the job --------------------------------------------------------------------------------
@dataclass(frozen=True)
class FlyResult:
    """What :func:`run_flight` did: ``report`` is the JSON written as report.json."""

    success: bool
    reason: str | None
    message: str
    report: dict
    scenario: object
    plan: object
    flight: Flight | None = None
    paths: dict = field(default_factory=dict)

    def summary(self):
        """A few lines for the terminal."""
        r = self.report
        c, t = r["clearance"], r["times"]
        head = f"fly {r['scene']}: " + ("SUCCESS" if self.success else f"FAILURE ({self.reason})")
        lines = [head]
        if not self.success:
            lines.append(f"  {self.message}")
        lines.append(f"  plan        {t['plan_s']:.2f} s, arc {_fmt(r.get('arc_length'), 'm')}")
        if self.flight is not None:
            f = r["flight"]
            lines += [
                f"  clearance   planned {_fmt(c['planned'], 'm', 4)}, simulated"
                f" {_fmt(c['simulated'], 'm', 4)}, exact at replayed poses"
                f" {_fmt(c['exact'], 'm', 4)}",
                f"  flight      {f['sim_duration_s']:.2f} s simulated, {f['n_poses']} poses,"
                f" {f['n_contacts']} contacts, out of bounds: {f['out_of_bounds']},"
                f" replay {f['wall_time_s']:.2f} s wall",
                f"  attitude    max step {f['attitude']['max_step_deg']:.2f} deg per"
                f" {100 * f['attitude']['step_m']:.0f} cm, max tilt"
                f" {f['attitude']['max_tilt_deg']:.1f} deg",
            ]
            for e in f["contacts"][:3]:
                lines.append(
                    f"  contact     {e['body_a']} with {e['body_b']} at t = {e['time']:.2f}"
                    f"-{e['time_end']:.2f} s, depth {e['depth']:.3f} m"
                )
        v = r.get("video")
        if v:
            lines.append(
                f"  video       {v['path']} ({v['frames']} frames, {v['render_s']:.1f} s to render)"
            )
        for k in ("figure", "report"):
            if self.paths.get(k):
                lines.append(f"  {k:<11} {self.paths[k]}")
        lines.append(f"  total       {t['total_s']:.2f} s")
        return "\n".join(lines)


def _fmt(x, unit, nd=2):
    return "n/a" if x is None else f"{x:.{nd}f} {unit}"


def _num(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _plan_dict(plan, margin):
    d = plan.to_dict()
    d.pop("scenario", None)
    d["n_poses"] = int(len(plan.poses))
    d["safety_margin"] = float(margin)
    return d


def run_flight(
    scene=None,
    *,
    margin=0.0,
    speed=DEFAULT_SPEED,
    angular_speed=DEFAULT_ANGULAR_SPEED,
    video=None,
    width=640,
    height=480,
    fps=DEFAULT_FPS,
    png=None,
    json_out=None,
    planner_options=None,
):
    """Plan, fly, draw and report one flight; files are written atomically.

    Parameters
    ----------
    scene : Scenario, str, path or None
        See :func:`resolve_scene`.
    margin : float
        Planner safety margin (m).
    speed, angular_speed : float
        The replay's m/s and rad/s.
    video, png, json_out : path, optional
        The mp4 (filmed only when a path was found), the figure, the report JSON.
    width, height, fps : int, int, float
        The video's frame size and rate.
    planner_options : dict, optional
        Extra keyword arguments for ``retrieval.planning.plan``.

    Returns
    -------
    FlyResult
    """
    t_all = time.perf_counter()
    check_args(speed, angular_speed, margin, width, height, fps)
    if video is not None and not str(video).lower().endswith(".mp4"):
        raise ValidationError("video", str(video), "expected a .mp4 file name")
    scn, name = resolve_scene(scene)
    times = {}
    t0 = time.perf_counter()
    p = make_plan(scn, safety_margin=float(margin), **(planner_options or {}))
    times["plan_s"] = time.perf_counter() - t0
    report = {
        "scene": name,
        "success": False,
        "reason": None,
        "message": "",
        "stage": "plan",
        "plan": _plan_dict(p, margin),
        "arc_length": _num(p.arc_length) if p.ok else None,
        "clearance": {"planned": _num(p.min_distance) if p.ok else None},
        "replay": {"speed_m_s": speed, "angular_speed_rad_s": angular_speed},
        "flight": None,
        "video": None,
    }
    flight = None
    if not p.ok:
        reason, message = p.reason, p.message
    else:
        report["stage"] = "flight"
        flight = replay(
            scn,
            p.poses,
            speed=speed,
            angular_speed=angular_speed,
            video=video,
            width=width,
            height=height,
            fps=fps,
        )
        fd = flight.to_dict()
        report["flight"] = fd
        report["clearance"].update(
            simulated=fd["min_clearance_simulated"],
            exact=fd["min_clearance_exact"],
            simulated_minus_planned=_diff(fd["min_clearance_simulated"], p.min_distance),
            exact_minus_planned=_diff(fd["min_clearance_exact"], p.min_distance),
        )
        times.update(
            flight_wall_s=fd["wall_time_s"],
            flight_sim_s=fd["sim_duration_s"],
            render_s=fd["render_time_s"],
        )
        if video is not None:
            r = flight.report
            report["video"] = {
                "path": str(video),
                "frames": int(r.video_frames),
                "fps": float(fps),
                "width": int(width),
                "height": int(height),
                "render_s": fd["render_time_s"],
            }
        reason, message = _flight_verdict(fd)
    report.update(success=reason is None, reason=reason, message=message)
    if png is not None:
        t0 = time.perf_counter()
        plot_flight(scn, p, flight, png, report)
        times["figure_s"] = time.perf_counter() - t0
        report["figure"] = str(png)
    times["total_s"] = time.perf_counter() - t_all
    report["times"] = times
    if json_out is not None:
        write_atomic(json_out, json.dumps(report, indent=2, allow_nan=False))
    return FlyResult(
        success=reason is None,
        reason=reason,
        message=message,
        report=report,
        scenario=scn,
        plan=p,
        flight=flight,
        paths={"video": video, "figure": png, "report": json_out},
    )


def _diff(a, b):
    return None if a is None or b is None or not math.isfinite(b) else float(a - b)


def _flight_verdict(fd):
    """(reason, message) of a replayed flight; (None, "") when clean."""
    if fd["contacts"]:
        c = fd["contacts"][0]
        return (
            "contact_during_flight",
            f"{fd['n_contacts']} contact(s), first {c['body_a']} with {c['body_b']} at"
            f" t = {c['time']:.2f} s (depth {c['depth']:.3f} m)",
        )
    if fd["out_of_bounds"]:
        return (
            "left_workspace",
            f"the body leaves the workspace at t = {fd['out_of_bounds_time']:.2f} s",
        )
    return None, ""
