"""Shared helpers for the planner tests: an independent path check and random scenes.

The independent check does not use ``retrieval.validation`` nor the GJK distance: it densifies
the path itself and tests dense boundary samples of the robot against the obstacles' implicit
functions and dense obstacle boundary samples against the robot's, at every pose.
"""

from __future__ import annotations

import numpy as np

from retrieval.geometry import Superellipse, Superquadric
from retrieval.scenario import Scenario


def _densify_2d(P, step, ang):
    out = [P[:1]]
    for a, b in zip(P[:-1], P[1:], strict=True):
        n = int(max(1, np.ceil(max(np.linalg.norm(b[:2] - a[:2]) / step, abs(b[2] - a[2]) / ang))))
        t = np.arange(1, n + 1)[:, None] / n
        out.append(a + t * (b - a))
    return np.vstack(out)


def _f_inside(shape, pts):
    """Inside test from the paper's implicit function, written out here (not the library's)."""
    c, s = np.cos(shape.theta), np.sin(shape.theta)
    d = pts - np.array(shape.center)
    x = d[:, 0] * c + d[:, 1] * s
    y = -d[:, 0] * s + d[:, 1] * c
    e = shape.eps
    f = np.abs(x / shape.a) ** (2 / e) + np.abs(y / shape.b) ** (2 / e)
    return f < 1.0


def _boundary(a, b, eps, n):
    w = np.linspace(-np.pi, np.pi, n, endpoint=False)
    cw, sw = np.cos(w), np.sin(w)
    return np.column_stack(
        [a * np.sign(cw) * np.abs(cw) ** eps, b * np.sign(sw) * np.abs(sw) ** eps]
    )


def independent_check_2d(scn, poses, n_boundary=400, step=1e-3, ang=0.008726646259971648):
    """True if no dense boundary sample of the robot is inside an obstacle (and vice versa)
    at any densified pose, the body stays in the workspace, and the ends match."""
    P = np.asarray(poses, float)
    if np.linalg.norm(P[0, :2] - scn.start_position) > 1e-6:
        return False, "start"
    if np.linalg.norm(P[-1, :2] - scn.goal_position) > 1e-6:
        return False, "goal"
    D = _densify_2d(P, step, ang)
    r = scn.robot
    body = _boundary(r.a, r.b, r.eps, n_boundary)
    for k, pose in enumerate(D):
        c, s = np.cos(pose[2]), np.sin(pose[2])
        R = np.array([[c, -s], [s, c]])
        world = body @ R.T + pose[:2]
        if np.any(world < scn.lower) or np.any(world > scn.upper):
            return False, f"outside at {k}"
        for o in scn.obstacles:
            if (
                np.linalg.norm(np.array(o.center) - pose[:2])
                > max(o.a, o.b) * 1.5 + max(r.a, r.b) * 1.5
            ):
                continue
            if _f_inside(o, world).any():
                return False, f"robot sample inside obstacle at {k}"
            ob = _boundary(o.a, o.b, o.eps, n_boundary)
            co, so = np.cos(o.theta), np.sin(o.theta)
            ob = ob @ np.array([[co, -so], [so, co]]).T + np.array(o.center)
            robot_here = Superellipse(r.a, r.b, r.eps, tuple(pose[:2]), pose[2])
            if _f_inside(robot_here, ob).any():
                return False, f"obstacle sample inside robot at {k}"
    return True, None


def random_scene_2d(seed, n_obstacles=6):
    """A random shelf scene (shape and pose of every obstacle drawn from ``seed``)."""
    rng = np.random.default_rng(seed)
    obs = []
    start = np.array([0.04, rng.uniform(0.05, 0.35)])
    goal = np.array([0.46, rng.uniform(0.05, 0.35)])
    while len(obs) < n_obstacles:
        a, b = rng.uniform(0.01, 0.06, 2)
        c = rng.uniform([0.08, 0.0], [0.42, 0.4])
        if min(np.linalg.norm(c - start), np.linalg.norm(c - goal)) < max(a, b) * 1.5 + 0.05:
            continue
        obs.append(Superellipse(a, b, rng.uniform(0.1, 1.9), tuple(c), rng.uniform(-np.pi, np.pi)))
    return Scenario(
        f"random-{seed}",
        2,
        (0.0, 0.0),
        (0.5, 0.4),
        Superellipse(0.035, 0.01, 1.0),
        (start[0], start[1], np.pi / 2),
        tuple(goal),
        tuple(obs),
    )


def _sp(x, e):
    return np.sign(x) * np.abs(x) ** e


def _surface_3d(axes, e1, e2, n):
    k = max(4, int(np.sqrt(n / 2)))
    eta = np.linspace(-np.pi / 2, np.pi / 2, k)
    om = np.linspace(-np.pi, np.pi, 2 * k, endpoint=False)
    E, W = np.meshgrid(eta, om, indexing="ij")
    pts = np.stack(
        [
            axes[0] * _sp(np.cos(E), e1) * _sp(np.cos(W), e2),
            axes[1] * _sp(np.cos(E), e1) * _sp(np.sin(W), e2),
            axes[2] * _sp(np.sin(E), e1),
        ],
        -1,
    )
    return pts.reshape(-1, 3)


def _f3_inside(axes, e1, e2, local):
    """The paper's 3D inside-outside function F < 0, written out here."""
    x, y, z = (np.abs(local[:, i] / axes[i]) for i in range(3))
    f = (x ** (2 / e2) + y ** (2 / e2)) ** (e2 / e1) + z ** (2 / e1)
    return f < 1.0


def independent_check_3d(scn, poses, n_boundary=800, step=0.04, ang=0.02):
    """3D analogue of :func:`independent_check_2d` (quaternions interpolated by slerp)."""
    from scipy.spatial.transform import Rotation, Slerp

    P = np.asarray(poses, float)
    if np.linalg.norm(P[0, :3] - scn.start_position) > 1e-6:
        return False, "start"
    if np.linalg.norm(P[-1, :3] - scn.goal_position) > 1e-6:
        return False, "goal"
    pos, rot = [P[:1, :3]], [Rotation.from_quat(P[:1, 3:])]
    for a, b in zip(P[:-1], P[1:], strict=True):
        ra, rb = Rotation.from_quat([a[3:], b[3:]])
        dang = (ra.inv() * rb).magnitude()
        n = int(max(1, np.ceil(max(np.linalg.norm(b[:3] - a[:3]) / step, dang / ang))))
        t = np.arange(1, n + 1) / n
        pos.append(a[:3] + t[:, None] * (b[:3] - a[:3]))
        rot.append(Slerp([0, 1], Rotation.from_quat([a[3:], b[3:]]))(t))
    pos = np.vstack(pos)
    R = np.concatenate([r.as_matrix().reshape(-1, 3, 3) for r in rot])
    r = scn.robot
    body = _surface_3d(r.axes, r.eps1, r.eps2, n_boundary)
    world = np.einsum("nij,kj->nki", R, body) + pos[:, None]
    if np.any(world < scn.lower) or np.any(world > scn.upper):
        return False, "outside"
    for o in scn.obstacles:
        near = np.linalg.norm(pos - np.array(o.center), axis=1) <= (
            np.linalg.norm(o.axes) + np.linalg.norm(r.axes)
        )
        if not near.any():
            continue
        Ro = o.rotation
        loc = (world[near].reshape(-1, 3) - np.array(o.center)) @ Ro
        if _f3_inside(o.axes, o.eps1, o.eps2, loc).any():
            return False, "robot sample inside an obstacle"
        ob = _surface_3d(o.axes, o.eps1, o.eps2, n_boundary) @ Ro.T + np.array(o.center)
        for p_, Rp in zip(pos[near], R[near], strict=True):
            if _f3_inside(r.axes, r.eps1, r.eps2, (ob - p_) @ Rp).any():
                return False, "obstacle sample inside the robot"
    return True, None


def random_scene_3d(seed, n_obstacles=10):
    """A random 20 x 20 x 10 m scene for the drone, drawn from ``seed``."""
    from retrieval.scenes._builtin import _random_3d

    return _random_3d(
        f"random3d-{seed}",
        n_obstacles,
        seed,
        (20.0, 20.0, 10.0),
        np.array([2.0, 2.0, 5.0]),
        np.array([18.0, 18.0, 5.0]),
    )


# A generated shelf scene (robots.generate_scene(37), 6 digits) whose only exit runs along a side
# wall, through a T-junction of two cells: before edges were split there, the planner reported
# "passage too narrow" while A* and RRT-Connect found validated paths.
SHELF_T_JUNCTION = {
    "format_version": 1,
    "name": "shelf-t-junction",
    "dim": 2,
    "units": "m",
    "workspace": {"lower": [0.007015, -0.292985], "upper": [0.552272, 0.052985]},
    "robot": {"shape": "superellipse", "a": 0.037042, "b": 0.010985, "eps": 0.455195},
    "start": [0.108422, -0.169965, -0.313602],
    "goal": [0.503636, -0.169965],
    "obstacles": [
        {
            "shape": "superellipse",
            "a": 0.026289,
            "b": 0.026289,
            "eps": 1.0,
            "center": [0.176429, -0.261007],
            "theta": -5.4e-05,
        },
        {
            "shape": "superellipse",
            "a": 0.038987,
            "b": 0.038987,
            "eps": 1.0,
            "center": [0.194806, -0.192975],
            "theta": -3.5e-05,
        },
        {
            "shape": "superellipse",
            "a": 0.032065,
            "b": 0.04265,
            "eps": 0.191265,
            "center": [0.328961, -0.156353],
            "theta": -1.197034,
        },
        {
            "shape": "superellipse",
            "a": 0.04036,
            "b": 0.04036,
            "eps": 1.0,
            "center": [0.28661, -0.091579],
            "theta": 2.6e-05,
        },
        {
            "shape": "superellipse",
            "a": 0.038711,
            "b": 0.025415,
            "eps": 0.05,
            "center": [0.210344, -0.10948],
            "theta": 2.183231,
        },
        {
            "shape": "superellipse",
            "a": 0.029411,
            "b": 0.030719,
            "eps": 0.420399,
            "center": [0.25605, -0.016214],
            "theta": -1.556717,
        },
        {
            "shape": "superellipse",
            "a": 0.027141,
            "b": 0.028139,
            "eps": 0.05,
            "center": [0.115966, -0.246652],
            "theta": -0.214848,
        },
        {
            "shape": "superellipse",
            "a": 0.02873,
            "b": 0.02873,
            "eps": 1.0,
            "center": [0.399788, -0.099989],
            "theta": 9.1e-05,
        },
    ],
}


# -- hard scenes for the complete stage ------------------------------------------------------
def _box(cx, cy, a, b, theta=0.0, eps=0.1):
    return {"shape": "superellipse", "a": a, "b": b, "eps": eps, "center": [cx, cy], "theta": theta}


def scene_2d(obstacles, start, goal, robot=(0.12, 0.02, 1.0), name="hard"):
    """A 1 x 1 m 2D scenario from obstacle dicts and a robot ``(a, b, eps)``."""
    return Scenario.from_dict(
        {
            "format_version": 1,
            "name": name,
            "dim": 2,
            "workspace": {"lower": [0.0, 0.0], "upper": [1.0, 1.0]},
            "robot": {"shape": "superellipse", "a": robot[0], "b": robot[1], "eps": robot[2]},
            "start": list(start),
            "goal": list(goal),
            "obstacles": list(obstacles),
        }
    )


def side_gap_pocket(gap):
    """The robot (240 x 40 mm) stands upright in a closed 80 mm wide pocket whose only exit is a
    ``gap``-high window in its right wall: it cannot turn inside the pocket, and the window is
    lower than the robot is long, so it must leave tilted while it turns (a piano mover's
    move). The roadmap's "long axis along the edge" rule has no such motion."""
    y0, y1 = 0.47 - gap / 2, 0.47 + gap / 2
    obstacles = [
        _box(0.45, 0.5, 0.01, 0.21),
        _box(0.5, 0.72, 0.06, 0.01),
        _box(0.5, 0.28, 0.06, 0.01),
        _box(0.55, (y1 + 0.71) / 2, 0.01, (0.71 - y1) / 2),
        _box(0.55, (0.29 + y0) / 2, 0.01, (y0 - 0.29) / 2),
    ]
    return scene_2d(obstacles, [0.5, 0.5, np.pi / 2], [0.8, 0.5, np.pi / 2], name="side-gap")


def goal_touching_scene():
    """The goal pose's body touches an obstacle: certified distance 0 (GJK's upper bound is
    3e-10 m, its lower bound 0); the obstacle was moved onto the body along the normal."""
    obstacle = {
        "shape": "superellipse",
        "a": 0.05,
        "b": 0.02,
        "eps": 0.4,
        "center": [0.7353489116801224, 0.5544580118491498],
        "theta": 1.0,
    }
    return scene_2d([obstacle], [0.2, 0.5, 0.0], [0.6, 0.5, 0.3], robot=(0.1, 0.03, 0.7))


def wall_touching_start_scene():
    """A 0.1 x 0.03 m robot centred 0.1 m from the wall x = 0 of an empty 1 x 1 m workspace,
    its long axis along the wall's normal: the body touches the wall."""
    return scene_2d([], [0.1, 0.5, 0.0], [0.6, 0.5, 0.0], robot=(0.1, 0.03, 1.0), name="wall")


def tunnel_scene(slack=1.3):
    """A wall of four overlapping blocks across a 12 x 6 x 5 m room with one tunnel through
    it, ``slack`` times the drone's cross-section (0.38 x 0.16 m) wide and high, offset from
    the room's middle: overlapping blocks merge into one Voronoi region, so no roadmap edge
    enters the tunnel, and only a level attitude with the long axis along it fits."""
    axes = (0.43, 0.19, 0.08)
    w, h = slack * 2 * axes[1], slack * 2 * axes[2]
    yc, zc, x0, x1, e = 2.2, 1.6, 5.5, 6.3, 0.1
    Y, Z = 6.0, 5.0

    def block(lo, hi):
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        return Superquadric(tuple((hi - lo) / 2), 0.1, 0.1, tuple((hi + lo) / 2))

    wall = (
        block((x0, -e, -e), (x1, yc - w / 2, Z + e)),
        block((x0, yc + w / 2, -e), (x1, Y + e, Z + e)),
        block((x0, yc - w / 2 - e, -e), (x1, yc + w / 2 + e, zc - h / 2)),
        block((x0, yc - w / 2 - e, zc + h / 2), (x1, yc + w / 2 + e, Z + e)),
    )
    return Scenario(
        f"tunnel-{slack:g}",
        3,
        (0.0, 0.0, 0.0),
        (12.0, Y, Z),
        Superquadric(axes, 1.0, 1.0),
        (2.0, 4.0, 3.5, 0.0, 0.0, 0.0, 1.0),
        (10.0, 3.0, 3.0),
        wall,
    )
