"""Built-in scenarios (plain data over the scenario format; the planner re-exports them).

2D scenes are at shelf scale (metres, objects of centimetres, the paper's section IV); the
retrieved object is the paper scene's suggested ellipse of semi-axes 35 mm x 10 mm. 3D scenes
are tens of metres like the paper's Table 3, with an ellipsoidal drone of semi-axes
0.6 x 0.6 x 0.2 m (flat: 0.4 m short axis, 1.2 m across).

``blocked-gap-2d`` is the one scene built to fail: its only passage is narrower than the
object's minor axis (``meta["expect"] == "failure"``).
"""

from __future__ import annotations

from importlib import resources

import numpy as np

from retrieval._scenario import Scenario
from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse, Superquadric

__all__ = ["BUILTIN_SCENARIOS", "builtin_scenario", "ROBOT_2D", "DRONE_3D"]

ROBOT_2D = Superellipse(0.035, 0.010, 1.0)
DRONE_3D = Superquadric((0.6, 0.6, 0.2), 1.0, 1.0)


def _box2(cx, cy, hx, hy, theta=0.0, eps=0.1):
    return Superellipse(hx, hy, eps, (cx, cy), theta)


def _box3(c, h, eps=(0.1, 0.1), q=(0.0, 0.0, 0.0, 1.0)):
    return Superquadric(tuple(h), eps[0], eps[1], tuple(c), q)


def paper_narrow_2d():
    """The paper's real tabletop scene (8 fitted superellipses, ``paper_narrow_2d.txt``)."""
    text = resources.files("retrieval.scenes").joinpath("paper_narrow_2d.txt").read_text()
    rows = np.loadtxt(text.splitlines())
    obs = tuple(Superellipse(a, b, e, (x, y), t) for a, b, e, x, y, t in rows)
    return Scenario(
        name="paper-narrow-2d",
        dim=2,
        workspace_lower=(0.0, -0.30),
        workspace_upper=(0.50, 0.06),
        robot=ROBOT_2D,
        start=(0.0489, -0.1493, 0.0),
        goal=(0.4, -0.17),
        obstacles=obs,
        meta={"source": "synergylab-ntu/Voronoi-Superquadrics d700b697, 2D Planning", "units": "m"},
    )


def t_block_2d():
    """An inverted T (bar on top, stem down) with the start and goal on either side of the stem."""
    obs = (
        _box2(0.25, 0.27, 0.12, 0.02),  # bar
        _box2(0.25, 0.16, 0.02, 0.10),  # stem, overlapping the bar
        _box2(0.08, 0.08, 0.03, 0.03, 0.3, eps=0.5),
        _box2(0.43, 0.32, 0.035, 0.025, -0.4, eps=0.8),
    )
    return Scenario(
        "t-block-2d",
        2,
        (0.0, 0.0),
        (0.5, 0.4),
        ROBOT_2D,
        (0.16, 0.2, np.pi / 2),
        (0.34, 0.2, np.pi / 2),
        obs,
        {"units": "m"},
    )


def u_block_2d():
    """A U of three merged boxes opening upwards; the start is inside, the goal below it."""
    obs = (
        _box2(0.17, 0.20, 0.015, 0.10),  # left wall
        _box2(0.33, 0.20, 0.015, 0.10),  # right wall
        _box2(0.25, 0.115, 0.095, 0.015),  # bottom, overlapping both walls
        _box2(0.07, 0.33, 0.03, 0.02, 0.5, eps=0.6),
    )
    return Scenario(
        "u-block-2d",
        2,
        (0.0, 0.0),
        (0.5, 0.4),
        ROBOT_2D,
        (0.25, 0.19, 0.0),
        (0.25, 0.05, 0.0),
        obs,
        {"units": "m", "start": "inside the U"},
    )


def blocked_gap_2d():
    """A wall across the shelf whose only gap (15 mm) is narrower than the object (20 mm)."""
    obs = (
        _box2(0.25, 0.07125, 0.015, 0.12125),  # y in [-0.05, 0.1925]
        _box2(0.25, 0.32875, 0.015, 0.12125),  # y in [0.2075, 0.45]
        _box2(0.10, 0.30, 0.03, 0.02, 0.2, eps=0.7),
    )
    return Scenario(
        "blocked-gap-2d",
        2,
        (0.0, 0.0),
        (0.5, 0.4),
        ROBOT_2D,
        (0.08, 0.15, 0.0),
        (0.42, 0.2, 0.0),
        obs,
        {"units": "m", "expect": "failure", "gap": "obstacles 0 and 1, 15 mm"},
    )


def maze_2d():
    """A maze of merged boxes (walls overlap at the joints), corridors 80-90 mm wide.

    The way: under the first wall, along the bottom, up the right corridor, back along the top
    and down into the pocket between the last two walls.
    """
    t = 0.01  # half wall thickness
    walls = [
        # (x0, y0, x1, y1) centre-line segments; every joint overlaps by the wall thickness
        (0.10, 0.10, 0.10, 0.30),
        (0.10, 0.30, 0.30, 0.30),
        (0.20, 0.10, 0.20, 0.22),
        (0.20, 0.10, 0.40, 0.10),
        (0.30, 0.20, 0.30, 0.40),
        (0.40, 0.10, 0.40, 0.30),
    ]
    obs = []
    for x0, y0, x1, y1 in walls:
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        hx = 0.5 * abs(x1 - x0) + t
        hy = 0.5 * abs(y1 - y0) + t
        obs.append(_box2(cx, cy, hx, hy))
    return Scenario(
        "maze-2d",
        2,
        (0.0, 0.0),
        (0.5, 0.4),
        ROBOT_2D,
        (0.05, 0.05, np.pi / 2),
        (0.35, 0.25, 0.0),
        tuple(obs),
        {"units": "m"},
    )


def _pillars(name, spans, meta):
    """Four box pillars across a 20 x 12 x 8 m space at x = 10 m, their y extents ``spans``."""
    hx, hz, cz = 1.0, 5.0, 4.0
    obs = tuple(_box3((10.0, 0.5 * (a + b), cz), (hx, 0.5 * (b - a), hz)) for a, b in spans)
    return Scenario(
        name,
        3,
        (0.0, 0.0, 0.0),
        (20.0, 12.0, 8.0),
        DRONE_3D,
        (3.0, 6.0, 4.0, 0.0, 0.0, 0.0, 1.0),
        (17.0, 6.0, 4.0),
        obs,
        {"units": "m", **meta},
    )


def pillars_3d():
    """Four box pillars across the space: gaps 0.3, 0.8, 0.3 m against a drone 0.4 x 1.2 m."""
    spans = [(-1.0, 2.85), (3.15, 5.6), (6.4, 8.85), (9.15, 13.0)]
    return _pillars("pillars-3d", spans, {"gaps_m": [0.3, 0.8, 0.3], "passable": "obstacles 1-2"})


def trap_3d():
    """A box of five overlapping plates open towards -x; start inside, goal beyond +x."""
    c = np.array([10.0, 10.0, 5.0])
    h, t = 2.0, 0.2  # inner half size, half plate thickness
    plates = [
        ((h + t, 0, 0), (t, h + 2 * t, h + 2 * t)),  # +x wall (faces the goal)
        ((0, h + t, 0), (h + 2 * t, t, h + 2 * t)),
        ((0, -h - t, 0), (h + 2 * t, t, h + 2 * t)),
        ((0, 0, h + t), (h + 2 * t, h + 2 * t, t)),
        ((0, 0, -h - t), (h + 2 * t, h + 2 * t, t)),
    ]
    obs = tuple(_box3(c + np.array(o), s) for o, s in plates)
    return Scenario(
        "trap-3d",
        3,
        (0.0, 0.0, 0.0),
        (20.0, 20.0, 10.0),
        DRONE_3D,
        (10.0, 10.0, 5.0, 0.0, 0.0, 0.0, 1.0),
        (18.0, 10.0, 5.0),
        obs,
        {"units": "m", "exit": "-x side, opposite the goal"},
    )


def _random_3d(name, n, seed, size, start, goal):
    rng = np.random.default_rng(seed)
    obs = []
    tries = 0
    while len(obs) < n and tries < 50 * n:
        tries += 1
        axes = rng.uniform(0.5, 2.0, 3)
        c = rng.uniform([1.0, 1.0, 1.0], np.array(size) - 1.0)
        if min(np.linalg.norm(c - start), np.linalg.norm(c - goal)) < np.linalg.norm(axes) + 1.5:
            continue
        q = rng.normal(size=4)
        obs.append(
            Superquadric(
                tuple(axes),
                rng.uniform(0.2, 1.5),
                rng.uniform(0.2, 1.5),
                tuple(c),
                tuple(q / np.linalg.norm(q)),
            )
        )
    return Scenario(
        name,
        3,
        (0.0, 0.0, 0.0),
        tuple(size),
        DRONE_3D,
        tuple(start) + (0.0, 0.0, 0.0, 1.0),
        tuple(goal),
        tuple(obs),
        {"units": "m", "generator_seed": seed},
    )


def complex_3d():
    """Many (30) random superquadrics in a 30 x 30 x 10 m box."""
    return _random_3d(
        "complex-3d",
        30,
        11,
        (30.0, 30.0, 10.0),
        np.array([2.0, 2.0, 5.0]),
        np.array([28.0, 28.0, 5.0]),
    )


def common_3d():
    """A few (6) random superquadrics in a 40 x 10 x 10 m box."""
    return _random_3d(
        "common-3d", 6, 5, (40.0, 10.0, 10.0), np.array([2.0, 5.0, 5.0]), np.array([38.0, 5.0, 5.0])
    )


def blocked_pillars_3d():
    """``pillars-3d`` with every gap (0.30, 0.35, 0.30 m) narrower than the drone's 0.4 m
    minor axis: the 3D scene built to fail (``meta["expect"] == "failure"``)."""
    spans = [(-1.0, 2.85), (3.15, 5.825), (6.175, 8.85), (9.15, 13.0)]
    return _pillars("blocked-pillars-3d", spans, {"expect": "failure", "gaps_m": [0.3, 0.35, 0.3]})


BUILTIN_SCENARIOS = {
    "paper-narrow-2d": paper_narrow_2d,
    "t-block-2d": t_block_2d,
    "u-block-2d": u_block_2d,
    "maze-2d": maze_2d,
    "blocked-gap-2d": blocked_gap_2d,
    "pillars-3d": pillars_3d,
    "trap-3d": trap_3d,
    "complex-3d": complex_3d,
    "common-3d": common_3d,
    "blocked-pillars-3d": blocked_pillars_3d,
}


def builtin_scenario(name):
    """A built-in :class:`~retrieval.scenario.Scenario` by name (see ``BUILTIN_SCENARIOS``)."""
    try:
        return BUILTIN_SCENARIOS[name]()
    except KeyError:
        raise ValidationError(
            "scenario", name, f"unknown built-in; valid: {', '.join(sorted(BUILTIN_SCENARIOS))}"
        ) from None
