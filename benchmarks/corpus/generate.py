"""Seeded generator of the hard planning corpus (issue 14, item 4).

Run: ``.venv/bin/python benchmarks/corpus/generate.py [--seed 0] [--out DIR] [--family NAME]``.

Writes one scenario JSON per scene to ``benchmarks/corpus/scenes/`` (the ``retrieval.scenario``
format) and ``index.json`` beside them (name, family, dim, hard, expected per scene). Every
scene is a pure function of ``(seed, family, index)``: each gets its own
``numpy.random.Generator`` from ``SeedSequence([seed, family_id, index])``, so adding a family
or changing a count never changes the other scenes.

Families (``FAMILIES``; count, dim, hard):

* ``bar-maze-2d``: perfect grid mazes (8-10 cells a side, a few walls removed for loops) in a
  1 x 1 m box, every wall one long thin superellipse bar (40-100 bars). The robot is about as
  long as a corridor is wide (1.0-1.36 x, at most 60 mm), so every corner is a
  ladder-around-the-corner move.
* ``rotate-gap-2d``: a wall whose gap is wider than the robot's minor axis but narrower than its
  major axis (30-70 % of the way between them), reached only along a corridor parallel to the
  wall, 0.6-0.85 x the robot's length wide (a bend right before the gap: no turning in place,
  the turn has to happen while passing), or a slalom of 2-4 such walls 0.75-0.95 x the robot's
  length apart with gaps alternating top and bottom.
* ``slim-corridor-2d``: slots through thick walls whose width is 2.02-2.2 x the robot's shortest
  semi-axis: one straight, two in series (offset, a chamber between them), or one entered from
  a perpendicular corridor just wide enough to turn in (1.02-1.12 x the robot's length).
* ``shelf-2d``: the retrieval shelf, 0.6 x 0.4 m, 10-20 objects of 2-6 cm clustered around the
  35 x 10 mm object (start) and the goal at the shelf's open front.
* ``random-2d`` / ``random-3d``: 2-40 random superellipses / superquadrics, eps 0.1-1.99,
  aspect ratios up to 1:20, elongated robots.
* ``room-3d``: rooms (8-14 x 5-9 x 3 m) split by walls with doors, furnished with tables
  (top + 4 legs), boxes and shelves (side panels + planks); the hard ones have doors
  1.2-2 x the drone's middle width with a floor-to-ceiling shelf parallel to the wall in front
  of the door (turn right before the door).
* ``tunnel-3d``: walls of four blocks around a tunnel, 1-3 in series with offset tunnels, the
  cross-section 1.2-1.6 x the drone's middle and short widths.
* ``infeasible-2d`` / ``infeasible-3d``: infeasible by construction (``meta.expected =
  "infeasible"``): every gap of a wall narrower than 0.9 x the robot's inscribed diameter, or the
  start enclosed by a closed ring (2D) / closed box (3D) of overlapping obstacles. The robot
  contains the disk/ball of its inscribed radius about its centre, so its centre can never cross
  obstacles grown by that radius.

Every scene's start and goal are collision-free (exact body clearance > 2 % of the robot's
shortest semi-axis) and keep the whole body inside the workspace; the generator retries (on the
same random stream, so still deterministic) until they are.

``meta``: ``family``, ``seed``, ``index``, ``hard``, ``expected`` (``"feasible"`` by design,
``"infeasible"`` by construction, ``"unknown"`` for random scenes) and family parameters.
Two witness aids, never used by the planner: slim corridors carry ``meta.design_path`` (a path
known by construction, checked by ``witness.py`` only when RRT-Connect finds nothing), mazes,
rotation gaps, rooms and tunnels carry ``meta.waypoints`` (poses by construction along the way:
maze cell centres on the BFS route, corridor ends and gap exits, doors, tunnel mouths), which
``witness.py`` joins by RRT-Connect runs in local boxes when plain RRT-Connect finds nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from retrieval.geometry import Superellipse, Superquadric
from retrieval.scenario import Scenario, save_scenario, write_atomic
from retrieval.validation import body_clearances, pose_rotations

__all__ = ["FAMILIES", "generate", "generate_family", "inscribed_radius", "endpoints_ok"]

HERE = Path(__file__).resolve().parent
SCENES_DIR = HERE / "scenes"
MAX_TRIES = 200


# -- small helpers ----------------------------------------------------------------------------
def inscribed_radius(robot, n=20000):
    """Radius of the largest ball about the robot's centre inside it (min centre-to-boundary).

    Exactly the shortest semi-axis for exponents <= 1 (the shape contains its ellipse); below it
    for eps > 1 (the diamond's flanks cut in), where it is the minimum over ``n`` boundary
    points (an upper bound, within a hair of the true value at this density).
    """
    ax = np.asarray(robot.axes, float)
    if max(robot.eps_array) <= 1.0:
        return float(ax.min())
    if robot.dim == 2:
        phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
        t = np.column_stack([np.cos(phi), np.sin(phi)])
    else:
        i = np.arange(n) + 0.5
        z = 1.0 - 2.0 * i / n
        r = np.sqrt(1.0 - z * z)
        phi = np.pi * (1.0 + 5**0.5) * i
        t = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    pts = robot._radial_local(t) * ax
    return float(np.linalg.norm(pts, axis=1).min())


def _extent(robot, poses, dim):
    """Half-extent of the body along each world axis at each pose, shape (n, d).

    The support of the rotated body ``R B`` in direction ``e_k`` is ``h_B(R^T e_k)``, and
    ``R^T e_k`` is row ``k`` of ``R`` (the robot shape itself sits unrotated at the origin).
    """
    R = pose_rotations(poses, dim)
    out = np.empty((len(poses), dim))
    for k in range(dim):
        out[:, k] = robot.support(R[:, k, :])[0]
    return out


def endpoints_ok(scn, min_clearance=None):
    """Whether start and goal are collision-free and inside the workspace with the whole body.

    A goal without an orientation is checked at the start's orientation (what ``plan`` tries
    first); clearance must exceed ``min_clearance`` (default 2 % of the shortest semi-axis).
    """
    d = scn.dim
    robot = scn.robot
    if min_clearance is None:
        min_clearance = 0.02 * float(np.min(robot.axes))
    goal = np.asarray(scn.goal, float)
    if len(goal) == d:
        goal = np.concatenate([goal, np.asarray(scn.start, float)[d:]])
    P = np.stack([np.asarray(scn.start, float), goal])
    ext = _extent(robot, P, d)
    inside = np.all(P[:, :d] - ext > scn.lower + 1e-9) and np.all(P[:, :d] + ext < scn.upper - 1e-9)
    if not inside:
        return False
    if not scn.obstacles:
        return True
    c = body_clearances(robot, list(scn.obstacles), P, d)
    return bool(np.min(c) > min_clearance)


def _yaw_quat(yaw):
    """Scalar-last quaternion of a rotation by ``yaw`` about z."""
    return (0.0, 0.0, float(np.sin(0.5 * yaw)), float(np.cos(0.5 * yaw)))


def _random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _bar2(p0, p1, half_t, eps):
    """A thin bar from ``p0`` to ``p1``, extended by ``half_t`` past both ends (joints overlap)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    v = p1 - p0
    L = float(np.linalg.norm(v))
    return Superellipse(
        0.5 * L + half_t,
        half_t,
        float(eps),
        tuple(0.5 * (p0 + p1)),
        float(np.arctan2(v[1], v[0])),
    )


def _box2(lo, hi, eps=0.1):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    h = 0.5 * (hi - lo)
    return Superellipse(float(h[0]), float(h[1]), float(eps), tuple(0.5 * (lo + hi)), 0.0)


def _box3(lo, hi, eps=(0.1, 0.1), q=(0.0, 0.0, 0.0, 1.0)):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return Superquadric(
        tuple(0.5 * (hi - lo)), float(eps[0]), float(eps[1]), tuple(0.5 * (lo + hi)), tuple(q)
    )


def _robot2(rng, a_range=(0.02, 0.06), aspect=(2.0, 6.0), eps=(0.3, 1.5)):
    a = rng.uniform(*a_range)
    b = a / rng.uniform(*aspect)
    return Superellipse(a, max(b, 0.004), rng.uniform(*eps))


def _drone(rng, scale=(0.7, 1.2), eps=(0.5, 1.5)):
    """A drone-like flat ellipsoid/superquadric around 0.6 x 0.2 x 0.1 m semi-axes."""
    s = rng.uniform(*scale)
    axes = s * np.array([0.6, rng.uniform(0.15, 0.3), rng.uniform(0.08, 0.12)])
    return Superquadric(tuple(axes), rng.uniform(*eps), rng.uniform(*eps))


# 2D square symmetries: the corridor families are built in one canonical frame and then
# mirrored/transposed (8 ways) so that the corpus does not always approach from the left.
def _sym2(op, size, x, y, th):
    swap, fx, fy = op
    W, H = size
    if swap:
        x, y, th = y, x, 0.5 * np.pi - th
    if fx:
        x, th = W - x, np.pi - th
    if fy:
        y, th = H - y, -th
    return x, y, th


def _apply_sym2(op, size, obstacles, start, goal):
    obs = []
    for o in obstacles:
        x, y, th = _sym2(op, size, o.center[0], o.center[1], o.theta)
        obs.append(Superellipse(o.a, o.b, o.eps, (float(x), float(y)), float(th)))

    def pose(p):
        x, y, th = _sym2(op, size, p[0], p[1], p[2])
        return (float(x), float(y), float(th))

    return obs, pose(start), pose(goal)


def _free_pose2(
    rng,
    robot,
    obstacles,
    lo,
    hi,
    ws=((0.0, 0.0), (1.0, 1.0)),
    heading=None,
    tries=300,
    min_clear=None,
):
    """A random collision-free pose, centre in ``[lo, hi]``, body inside the box ``ws``.

    None if none of ``tries`` draws is free.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    wlo, whi = np.asarray(ws[0], float), np.asarray(ws[1], float)
    r = robot.bounding_radius
    if min_clear is None:
        min_clear = 0.05 * min(robot.a, robot.b)
    # Vectorised rejection: draw a batch, check all at once, keep the first free one.
    n = tries
    th = rng.uniform(-np.pi, np.pi, n) if heading is None else np.full(n, float(heading))
    P = np.column_stack([rng.uniform(lo, hi, (n, 2)), th])
    ext = _extent(robot, P, 2)
    ok = np.all(P[:, :2] - ext > wlo, axis=1) & np.all(P[:, :2] + ext < whi, axis=1)
    P = P[ok]
    if not len(P):
        return None
    if obstacles:
        c = np.array([o.center for o in obstacles])
        rad = np.array([o.bounding_radius for o in obstacles])
        near = np.linalg.norm(P[:, None, :2] - c[None], axis=-1) < rad[None] + r + min_clear
        cand = []
        for i in range(len(P)):
            idx = np.flatnonzero(near[i])
            if idx.size == 0:
                return tuple(float(v) for v in P[i])
            cand.append(i)
            if len(cand) >= 24:
                break
        if not cand:
            return None
        cl = body_clearances(robot, list(obstacles), P[cand], 2).min(axis=1)
        good = np.flatnonzero(cl > min_clear)
        return tuple(float(v) for v in P[cand][good[0]]) if good.size else None
    return tuple(float(v) for v in P[0])


def _scenario(name, dim, lo, hi, robot, start, goal, obstacles, meta):
    return Scenario(
        name, dim, tuple(lo), tuple(hi), robot, tuple(start), tuple(goal), tuple(obstacles), meta
    )


# -- 2D families ------------------------------------------------------------------------------
def _maze_cells(rng, n):
    """Walls kept by a randomized depth-first spanning tree of an n x n grid.

    Returns boolean arrays ``vert[i, j]`` (wall between cells (i, j) and (i+1, j)) and
    ``horz[i, j]`` (between (i, j) and (i, j+1)).
    """
    vert = np.ones((n - 1, n), bool)
    horz = np.ones((n, n - 1), bool)
    seen = np.zeros((n, n), bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    steps = np.array([(1, 0), (-1, 0), (0, 1), (0, -1)])
    while stack:
        i, j = stack[-1]
        nb = np.array([i, j]) + steps
        ok = np.all((nb >= 0) & (nb < n), axis=1)
        ok[ok] = ~seen[nb[ok, 0], nb[ok, 1]]
        if not ok.any():
            stack.pop()
            continue
        k = rng.choice(np.flatnonzero(ok))
        ni, nj = nb[k]
        if ni != i:
            vert[min(i, ni), j] = False
        else:
            horz[i, min(j, nj)] = False
        seen[ni, nj] = True
        stack.append((int(ni), int(nj)))
    return vert, horz


def bar_maze_2d(rng, name, n_range=(8, 11), length=(0.5, 0.68), half_t=(0.003, 0.006)):
    """A bar maze (see the module docstring).

    Parameters
    ----------
    rng : numpy.random.Generator
    name : str
    n_range : (int, int)
        Cells a side, ``integers(*n_range)``.
    length : (float, float)
        Robot semi-length as a fraction of the clear corridor width (capped at 60 mm).
    half_t : (float, float)
        Half wall thickness (m).

    Returns
    -------
    (Scenario, hard, expected) or None
        None when no free start/goal was drawn (the caller draws again).
    """
    n = int(rng.integers(*n_range))
    c = 1.0 / n
    t = rng.uniform(*half_t)  # half wall thickness
    w = c - 2 * t  # clear corridor width
    vert, horz = _maze_cells(rng, n)
    # Braid: drop a few walls so the maze has loops (several routes, some dead ends remain).
    p = rng.uniform(0.0, 0.1)
    vert &= rng.random(vert.shape) >= p
    horz &= rng.random(horz.shape) >= p
    eps_bar = rng.uniform(0.1, 0.4)
    iv, jv = np.nonzero(vert)
    ih, jh = np.nonzero(horz)
    segs = np.concatenate(
        [
            np.column_stack([(iv + 1) * c, jv * c, (iv + 1) * c, (jv + 1) * c]),
            np.column_stack([ih * c, (jh + 1) * c, (ih + 1) * c, (jh + 1) * c]),
        ]
    )
    if n < 8:
        # Small mazes keep 40-100 obstacles by building every wall of two overlapping bars.
        mid = 0.5 * (segs[:, :2] + segs[:, 2:])
        segs = np.concatenate(
            [np.column_stack([segs[:, :2], mid]), np.column_stack([mid, segs[:, 2:]])]
        )
    obs = [_bar2(s[:2], s[2:], t, eps_bar) for s in segs]
    # About as long as a corridor is wide (every corner is a ladder move), at most 60 mm.
    a = min(rng.uniform(*length) * w, 0.06)
    b = max(a / rng.uniform(2.5, 6.0), 0.006)
    robot = Superellipse(a, b, rng.uniform(0.4, 1.6))
    start_c = np.array([0.5 * c, 0.5 * c])
    goal_c = np.array([1 - 0.5 * c, 1 - 0.5 * c])
    cells = _maze_route(vert, horz)
    # Start and goal headed along the route's first and last step, or (a third of the mazes)
    # at random free headings: a twist in a closed end cell, where the pilot runs had the
    # current roadmap fail two mazes in three (with aligned ends it solves 31 of 32) - some of
    # these twists may have no way in at all, and stay unresolved.
    d0, d1 = cells[1] - cells[0], cells[-1] - cells[-2]
    aligned = rng.random() >= 1.0 / 3.0
    h0 = np.arctan2(d0[1], d0[0]) if aligned else None
    h1 = np.arctan2(d1[1], d1[0]) if aligned else None
    start = _free_pose2(rng, robot, obs, start_c - 0.1 * c, start_c + 0.1 * c, heading=h0)
    goal = _free_pose2(rng, robot, obs, goal_c - 0.1 * c, goal_c + 0.1 * c, heading=h1)
    if start is None or goal is None:
        return None
    meta = {
        "cells": n,
        "corridor_width_m": w,
        "bars": len(obs),
        "braid_p": p,
        "ends_aligned": bool(aligned),
        "waypoints": [list(start)] + _cell_waypoints(cells[1:-1], c) + [list(goal)],
    }
    return _scenario(name, 2, (0, 0), (1, 1), robot, start, goal, obs, meta), True, "feasible"


def _maze_route(vert, horz):
    """Cells of a shortest route from (0, 0) to (n-1, n-1) through the open walls (BFS)."""
    n = horz.shape[0]
    prev = -np.ones((n, n, 2), int)
    prev[0, 0] = (0, 0)
    frontier = [(0, 0)]
    while frontier:
        nxt = []
        for i, j in frontier:
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                ni, nj = i + di, j + dj
                if not (0 <= ni < n and 0 <= nj < n) or prev[ni, nj, 0] >= 0:
                    continue
                wall = vert[min(i, ni), j] if di else horz[i, min(j, nj)]
                if not wall:
                    prev[ni, nj] = (i, j)
                    nxt.append((ni, nj))
        frontier = nxt
    route = [(n - 1, n - 1)]
    while route[-1] != (0, 0):
        route.append(tuple(int(v) for v in prev[route[-1]]))
    return np.array(route[::-1])


def _cell_waypoints(cells, c):
    """Poses at the centres of route cells: heading along the route on straight cells, along
    the bisector of the two directions in a corner (a ladder's pose half-way round)."""
    out = []
    if len(cells) == 0:
        return out
    ext = np.vstack([cells[:1] * 2 - cells[1:2] if len(cells) > 1 else cells[:1], cells])
    ext = np.vstack([ext, ext[-1:] * 2 - ext[-2:-1]])
    for k in range(1, len(ext) - 1):
        d = (ext[k] - ext[k - 1]) + (ext[k + 1] - ext[k])
        out.append(
            [
                float((ext[k][0] + 0.5) * c),
                float((ext[k][1] + 0.5) * c),
                float(np.arctan2(d[1], d[0])),
            ]
        )
    return out


def _clutter2(rng, k, lo, hi, keep_out, size=(0.01, 0.04)):
    """Up to ``k`` small random superellipses in ``[lo, hi]`` away from the ``keep_out`` boxes."""
    m = 4 * k + 4
    c = rng.uniform(lo, hi, (m, 2))
    a = rng.uniform(*size, m)
    b = a / rng.uniform(1.0, 4.0, m)
    free = np.ones(m, bool)
    for blo, bhi in keep_out:
        grow = a[:, None]
        free &= ~np.all((c > np.asarray(blo) - grow) & (c < np.asarray(bhi) + grow), axis=1)
    idx = np.flatnonzero(free)[:k]
    return [
        Superellipse(a[i], b[i], rng.uniform(0.2, 1.8), tuple(c[i]), rng.uniform(-np.pi, np.pi))
        for i in idx
    ]


def rotate_gap_2d(
    rng,
    name,
    kind=None,
    wc_f=(0.6, 0.85),
    gap_u=(0.3, 0.7),
    wall_f=None,
    cap_f=(0.1, 0.6),
    lc_f=(2.0, 4.0),
):
    """A gap the robot must turn into (see the module docstring).

    Parameters
    ----------
    rng : numpy.random.Generator
    name : str
    kind : {"bend", "slalom"}, optional
        Default: a bend with probability 0.7.
    wc_f, gap_u, wall_f, cap_f, lc_f : (float, float)
        Ranges of the bend's corridor width (x robot length), gap (fraction of the way from the
        minor to the major width), main wall half thickness (x semi-length; default: thin as
        the corridor wall), dead end above the gap and corridor length (x robot length).

    Returns
    -------
    (Scenario, hard, expected) or None
    """
    a = rng.uniform(0.03, 0.06)
    b = a / rng.uniform(3.0, 6.0)
    robot = Superellipse(a, b, rng.uniform(0.4, 1.4))
    t = rng.uniform(0.003, 0.008)
    u = rng.random()
    kind = kind or ("bend" if u < 0.7 else "slalom")
    obs = []
    meta = {"kind": kind}
    if kind == "bend":
        # Main wall at x = xw with one gap; a corridor of clear width wc along its left face,
        # closed at the top (workspace boundary) and open at the bottom: the robot comes up the
        # corridor heading along it and must turn into the gap within the corridor's width.
        xw = rng.uniform(0.45, 0.6)
        g = 2 * b + rng.uniform(*gap_u) * (2 * a - 2 * b)
        # Narrower than the robot is long: no turning in place (pilot runs: the current roadmap
        # fails on most bends below 0.85 x the robot's length or with gaps below ~0.5 of the
        # way from the minor to the major width).
        wc = rng.uniform(*wc_f) * 2 * a
        d_cap = rng.uniform(*cap_f) * a
        tm = t if wall_f is None else rng.uniform(*wall_f) * a  # main wall half thickness
        yg = 1.0 - d_cap - 0.5 * g
        lc = rng.uniform(*lc_f) * 2 * a
        y0 = yg - lc
        xl = xw - tm - t - wc
        obs += [
            _box2((xw - tm, -0.02), (xw + tm, yg - 0.5 * g)),
            _box2((xw - tm, yg + 0.5 * g), (xw + tm, 1.02)),
            _box2((xl - t, y0), (xl + t, 1.02)),
        ]
        keep = [((xl - 2 * a, y0 - 2 * a), (xw + 3 * a, 1.0))]
        obs += _clutter2(rng, int(rng.integers(0, 7)), (0.0, 0.0), (1.0, 1.0), keep)
        start = _free_pose2(rng, robot, obs, (0.02, 0.02), (xw - tm, y0 - 0.02))
        goal = _free_pose2(rng, robot, obs, (xw + tm + 0.02, 0.02), (0.98, 0.98))
        xc = 0.5 * (xl + t + xw - tm)
        way = [
            (xc, y0 - a - 0.01, 0.5 * np.pi),
            (xc, min(yg, 1.0 - a - 0.005), 0.5 * np.pi),
            (xw + tm + a + 0.005, yg, 0.0),
        ]
        meta.update(gap_m=g, corridor_width_m=wc, corridor_length_m=lc)
    else:
        k = int(rng.integers(2, 5))
        s = rng.uniform(0.75, 0.95) * 2 * a  # clear spacing between walls
        x0 = rng.uniform(0.25, 0.4)
        gaps, ygs = [], []
        for i in range(k):
            xw = x0 + i * (s + 2 * t)
            g = 2 * b + rng.uniform(0.35, 0.8) * (2 * a - 2 * b)
            # Alternate the gaps between the top and the bottom: a long lateral run between
            # two walls, then a 90 degree turn into the next gap.
            yg = rng.uniform(0.75, 0.9) if i % 2 == 0 else rng.uniform(0.1, 0.25)
            obs += [
                _box2((xw - t, -0.02), (xw + t, yg - 0.5 * g)),
                _box2((xw - t, yg + 0.5 * g), (xw + t, 1.02)),
            ]
            gaps.append(g)
            ygs.append(yg)
        x_end = x0 + (k - 1) * (s + 2 * t)
        # Waypoints: in front of the first gap, then in each channel (heading along it) at the
        # height of the gap just passed and of the next one, then past the last gap.
        way = [(x0 - t - a - 0.005, ygs[0], 0.0)]
        for i in range(k - 1):
            xm = x0 + i * (s + 2 * t) + t + 0.5 * s
            way += [(xm, ygs[i], 0.5 * np.pi), (xm, ygs[i + 1], 0.5 * np.pi)]
        way.append((x_end + t + a + 0.005, ygs[-1], 0.0))
        keep = [((x0 - 2 * a, 0.0), (x_end + 2 * a, 1.0))]
        obs += _clutter2(rng, int(rng.integers(0, 7)), (0.0, 0.0), (1.0, 1.0), keep)
        start = _free_pose2(rng, robot, obs, (0.02, 0.02), (x0 - t - 0.01, 0.98))
        goal = _free_pose2(rng, robot, obs, (x_end + t + 0.01, 0.02), (0.98, 0.98))
        meta.update(walls=k, gaps_m=gaps, spacing_m=s)
    if start is None or goal is None:
        return None
    op = tuple(bool(v) for v in rng.integers(0, 2, 3))
    obs, start, goal = _apply_sym2(op, (1.0, 1.0), obs, start, goal)
    meta["symmetry"] = list(op)
    # Waypoints by construction: witness.py may join them with local RRT-Connect runs.
    meta["waypoints"] = (
        [list(start)] + [list(_sym2(op, (1.0, 1.0), *w)) for w in way] + [list(goal)]
    )
    return _scenario(name, 2, (0, 0), (1, 1), robot, start, goal, obs, meta), True, "feasible"


def slim_corridor_2d(rng, name):
    """Slim slots (see the module docstring); ``(Scenario, hard, expected)`` or None."""
    b = rng.uniform(0.008, 0.02)
    a = b * rng.uniform(2.0, 5.0)
    robot = Superellipse(a, b, rng.uniform(0.5, 1.3))
    u = rng.random()
    kind = "straight" if u < 0.4 else "double" if u < 0.6 else "bend"
    k = 2 if kind == "double" else 1
    obs, widths = [], []
    # Slots along x through thick blocks; a chamber (room to turn) between two slots.
    L = rng.uniform(1.5, 4.0, k) * a
    yc = rng.uniform(0.6, 0.85, k) if kind == "bend" else rng.uniform(0.3, 0.7, k)
    chamber = rng.uniform(2.6, 3.5) * a
    x_in = rng.uniform(0.3, 0.4)
    xs = []
    x = x_in
    for i in range(k):
        w = rng.uniform(2.02, 2.2) * b
        widths.append(w)
        lo_x, hi_x = x, x + L[i]
        obs += [
            _box2((lo_x, -0.02), (hi_x, yc[i] - 0.5 * w)),
            _box2((lo_x, yc[i] + 0.5 * w), (hi_x, 1.02)),
        ]
        xs.append((lo_x, hi_x))
        x = hi_x + chamber
    x_out = xs[-1][1]
    # The start and the goal have room to turn in place (more than the bounding radius away
    # from every wall), so the design path rotates there and moves straight through.
    r = robot.bounding_radius + 0.01
    meta = {
        "kind": kind,
        "slots": k,
        "widths_m": widths,
        "width_over_b": [w / b for w in widths],
        "slot_lengths_m": list(L),
    }
    if kind == "bend":
        # A corridor along the block's left face, closed at the top, open at the bottom, just
        # wide enough to turn in place (1.02-1.12 x the robot's length) opposite the slot: the
        # robot comes up the corridor along it, turns in the corridor and enters the slot.
        t = rng.uniform(0.003, 0.008)
        wc = rng.uniform(1.02, 1.12) * 2 * a
        y0 = yc[0] - rng.uniform(2.0, 4.0) * a
        xc = x_in - 0.5 * wc
        obs.append(_box2((x_in - wc - 2 * t, y0), (x_in - wc, 1.02)))
        if y0 - r < r or x_in - wc - 2 * t - r < r:
            return None
        start = (rng.uniform(r, x_in - r), rng.uniform(r, y0 - r), rng.uniform(-np.pi, np.pi))
        d = [
            start,
            (start[0], start[1], 0.5 * np.pi),
            (xc, y0 - a - 0.01, 0.5 * np.pi),
            (xc, yc[0], 0.5 * np.pi),
            (xc, yc[0], 0.0),
        ]
        meta["corridor_width_m"] = wc
    else:
        if x_in - r < r:
            return None
        start = (rng.uniform(r, x_in - r), rng.uniform(r, 1 - r), rng.uniform(-np.pi, np.pi))
        d = [start, (start[0], start[1], 0.0)]
    if 1 - r < x_out + r:
        return None
    goal = (rng.uniform(x_out + r, 1 - r), rng.uniform(r, 1 - r), rng.uniform(-np.pi, np.pi))
    # Design path: through each slot on its axis (shifting sideways only inside a chamber),
    # out to the goal, turn there.
    for i in range(k):
        lo_x, hi_x = xs[i]
        d += [(lo_x - a - 0.004, yc[i], 0.0), (hi_x + a + 0.004, yc[i], 0.0)]
    if kind == "bend":
        d.pop(-2)  # the turn already happened right in front of the slot
    d += [(goal[0], goal[1], 0.0), goal]
    design = _unwrap2(np.array(d, float))
    op = tuple(bool(v) for v in rng.integers(0, 2, 3))
    obs, start, goal = _apply_sym2(op, (1.0, 1.0), obs, start, goal)
    dp = _unwrap2(np.array([_sym2(op, (1.0, 1.0), *row) for row in design], float))
    dp[0] = start
    dp = _unwrap2(dp)
    # The last row must be the goal heading itself (modulo pi the body is the same; check_path
    # accepts the symmetry) - keep the unwrapped value.
    meta["design_path"] = dp.tolist()
    meta["symmetry"] = list(op)
    return _scenario(name, 2, (0, 0), (1, 1), robot, start, goal, obs, meta), True, "feasible"


def _unwrap2(P):
    """Headings stepped the short way modulo pi (the body is centrally symmetric), first kept."""
    P = np.array(P, float)
    d = (np.diff(P[:, 2]) + 0.5 * np.pi) % np.pi - 0.5 * np.pi
    P[1:, 2] = P[0, 2] + np.cumsum(d)
    return P


def shelf_2d(rng, name):
    """A crowded retrieval shelf; ``(Scenario, hard, expected)`` or None."""
    lo, hi = np.array([0.0, 0.0]), np.array([0.6, 0.4])
    robot = Superellipse(0.035, 0.010, 1.0)
    start = (rng.uniform(0.08, 0.52), rng.uniform(0.2, 0.34), rng.uniform(-np.pi, np.pi))
    goal = (rng.uniform(0.06, 0.54), rng.uniform(0.04, 0.06), rng.uniform(-np.pi, np.pi))
    k = int(rng.integers(10, 21))
    # Objects cluster around the target (start) as on a crowded shelf (70 % of the draws).
    m = 6 * k
    near = rng.random(m) < 0.7
    c = np.where(
        near[:, None],
        np.asarray(start[:2]) + rng.normal(0, 0.045, (m, 2)),
        rng.uniform(lo + 0.02, hi - 0.02, (m, 2)),
    )
    A = rng.uniform(0.01, 0.03, m)
    B = np.maximum(A / rng.uniform(1.0, 3.0, m), 0.01)
    E = rng.uniform(0.1, 1.6, m)
    T = rng.uniform(-np.pi, np.pi, m)
    body = robot.with_pose(start[:2], start[2])
    gbody = robot.with_pose(goal[:2], goal[2])
    obs = []
    for i in range(m):
        if len(obs) >= k:
            break
        o = Superellipse(A[i], B[i], E[i], tuple(c[i]), T[i])
        if not np.all((c[i] > lo) & (c[i] < hi)):
            continue
        # Objects stand apart (a physical shelf), at least 3 mm from each other and the robot.
        others = [body, gbody] + obs
        d = body_clearances(o, others, np.array([[*o.center, o.theta]]), 2)[0]
        if d.min() > 0.003:
            obs.append(o)
    if len(obs) < 10:
        return None
    meta = {"objects": len(obs)}
    scn = _scenario(name, 2, lo, hi, robot, start, goal, obs, meta)
    return scn, False, "unknown"


def _random_sqs2(rng, k, lo, hi):
    c = rng.uniform(lo, hi, (k, 2))
    a = rng.uniform(0.02, 0.2, k)
    b = np.maximum(a / rng.uniform(1.0, 20.0, k), 0.003)
    e = rng.uniform(0.1, 1.99, k)
    th = rng.uniform(-np.pi, np.pi, k)
    return [Superellipse(a[i], b[i], e[i], tuple(c[i]), th[i]) for i in range(k)]


def random_2d(rng, name):
    """Random superellipses; ``(Scenario, hard, expected)`` or None."""
    k = int(rng.integers(2, 41))
    obs = _random_sqs2(rng, k, (0.0, 0.0), (1.0, 1.0))
    robot = _robot2(rng, (0.01, 0.06), (1.5, 6.0), (0.2, 1.9))
    for _ in range(20):
        start = _free_pose2(rng, robot, obs, (0, 0), (1, 1))
        goal = _free_pose2(rng, robot, obs, (0, 0), (1, 1))
        if start and goal and np.hypot(start[0] - goal[0], start[1] - goal[1]) > 0.5:
            break
    else:
        return None
    meta = {"obstacles": k}
    return _scenario(name, 2, (0, 0), (1, 1), robot, start, goal, obs, meta), False, "unknown"


def infeasible_2d(rng, name):
    """A 2D scene infeasible by construction; ``(Scenario, hard, expected)`` or None."""
    robot = _robot2(rng, (0.02, 0.06), (2.0, 5.0), (0.3, 1.8))
    r_in = inscribed_radius(robot)
    kind = "wall" if rng.random() < 0.5 else "ring"
    obs = []
    if kind == "wall":
        # A wall across the box with 1-3 gaps, each narrower than 0.9 x the inscribed diameter.
        xw, t = rng.uniform(0.4, 0.6), rng.uniform(0.004, 0.01)
        ng = int(rng.integers(1, 4))
        yg = np.sort(rng.uniform(0.1, 0.9, ng))
        gw = rng.uniform(0.2, 0.9, ng) * 2 * r_in
        edges = np.concatenate(
            [[-0.02], np.column_stack([yg - gw / 2, yg + gw / 2]).ravel(), [1.02]]
        )
        # Overlapping gaps (close centres) just merge into wall: the pieces are the
        # complement of the gaps, dropped where empty.
        for y0, y1 in edges.reshape(-1, 2):
            if y1 > y0:
                obs.append(_box2((xw - t, y0), (xw + t, y1)))
        start = _free_pose2(rng, robot, obs, (0.02, 0.02), (xw - t - 0.01, 0.98))
        goal = _free_pose2(rng, robot, obs, (xw + t + 0.01, 0.02), (0.98, 0.98))
        meta = {"kind": kind, "gaps_m": list(gw), "inscribed_radius_m": r_in}
    else:
        # A closed ring of overlapping bars around the start.
        R = robot.bounding_radius * rng.uniform(1.6, 3.0)
        ctr = rng.uniform(R + 0.05, 1 - R - 0.05, 2)
        m = int(rng.integers(5, 13))
        phi = rng.uniform(0, 2 * np.pi) + np.linspace(0, 2 * np.pi, m + 1)
        V = ctr + R * np.column_stack([np.cos(phi), np.sin(phi)])
        t = rng.uniform(0.003, 0.01)
        eps = rng.uniform(0.1, 0.6)
        obs = [_bar2(V[i], V[i + 1], t + 0.0, eps) for i in range(m)]
        start = _free_pose2(rng, robot, obs, ctr - 0.3 * R, ctr + 0.3 * R)
        others = (0.0, 0.0), (1.0, 1.0)
        goal = None
        for _ in range(10):
            g = _free_pose2(rng, robot, obs, *others)
            if g is not None and np.hypot(g[0] - ctr[0], g[1] - ctr[1]) > R + robot.bounding_radius:
                goal = g
                break
        meta = {"kind": kind, "ring_radius_m": R, "bars": m, "inscribed_radius_m": r_in}
    if start is None or goal is None:
        return None
    obs += _clutter2(
        rng,
        int(rng.integers(0, 5)),
        (0, 0),
        (1, 1),
        [
            (np.array(start[:2]) - 0.1, np.array(start[:2]) + 0.1),
            (np.array(goal[:2]) - 0.1, np.array(goal[:2]) + 0.1),
        ],
    )
    return (_scenario(name, 2, (0, 0), (1, 1), robot, start, goal, obs, meta), False, "infeasible")


# -- 3D families ------------------------------------------------------------------------------
def _free_pose3(rng, robot, obstacles, lo, hi, ws, yaw_only=True, tries=200, min_clear=None):
    """A random collision-free pose (level, random yaw by default), centre in ``[lo, hi]``,
    body inside the box ``ws``."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    wlo, whi = np.asarray(ws[0], float), np.asarray(ws[1], float)
    if min_clear is None:
        min_clear = 0.05 * float(np.min(robot.axes))
    n = tries
    X = rng.uniform(lo, hi, (n, 3))
    if yaw_only:
        yaw = rng.uniform(-np.pi, np.pi, n)
        Q = np.column_stack([np.zeros(n), np.zeros(n), np.sin(0.5 * yaw), np.cos(0.5 * yaw)])
    else:
        Q = _random_quats(rng, n)
    P = np.column_stack([X, Q])
    ext = _extent(robot, P, 3)
    ok = np.all(X - ext > wlo, axis=1) & np.all(X + ext < whi, axis=1)
    P = P[ok][:32]
    if not len(P):
        return None
    if not obstacles:
        return tuple(float(v) for v in P[0])
    cl = body_clearances(robot, list(obstacles), P, 3).min(axis=1)
    good = np.flatnonzero(cl > min_clear)
    return tuple(float(v) for v in P[good[0]]) if good.size else None


def _table(rng, x, y, yaw):
    L, W = rng.uniform(0.5, 1.0), rng.uniform(0.3, 0.5)
    h = rng.uniform(0.7, 0.8)
    q = _yaw_quat(yaw)
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    out = [Superquadric((L, W, 0.025), 0.2, 0.2, (x, y, h), q)]
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        off = R @ np.array([sx * (L - 0.06), sy * (W - 0.06)])
        # Legs: upright cylinders (eps1 small: flat ends, eps2 = 1: round section).
        out.append(
            Superquadric((0.03, 0.03, 0.5 * h), 0.1, 1.0, (x + off[0], y + off[1], 0.5 * h), q)
        )
    return out, max(L, W) + 0.05


def _shelf3(rng, x, y, yaw, height):
    L, D = rng.uniform(0.4, 0.9), rng.uniform(0.15, 0.25)
    q = _yaw_quat(yaw)
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    out = []
    for s in (1, -1):
        off = R @ np.array([s * L, 0.0])
        out.append(
            Superquadric(
                (0.02, D, 0.5 * height), 0.1, 0.1, (x + off[0], y + off[1], 0.5 * height), q
            )
        )
    for z in np.linspace(0.05, height - 0.05, int(rng.integers(3, 5))):
        out.append(Superquadric((L + 0.02, D, 0.015), 0.1, 0.1, (x, y, float(z)), q))
    return out, L + 0.05


def _furniture(rng, region_lo, region_hi, budget, avoid, height):
    """Tables, boxes and shelves placed in a floor region, footprints apart, within ``budget``."""
    obs, foot = [], list(avoid)
    for _ in range(30):
        if budget - len(obs) < 1:
            break
        kind = rng.choice(["table", "box", "shelf"], p=[0.35, 0.4, 0.25])
        x = rng.uniform(region_lo[0] + 0.6, region_hi[0] - 0.6)
        y = rng.uniform(region_lo[1] + 0.6, region_hi[1] - 0.6)
        yaw = float(rng.choice([0.0, 0.5 * np.pi]) + rng.normal(0, 0.15))
        if kind == "table":
            parts, r = _table(rng, x, y, yaw)
        elif kind == "shelf":
            parts, r = _shelf3(rng, x, y, yaw, rng.uniform(1.2, min(2.2, height - 0.2)))
        else:
            s = rng.uniform([0.15, 0.15, 0.15], [0.5, 0.5, 0.6])
            parts = [
                Superquadric(
                    tuple(s),
                    rng.uniform(0.1, 0.6),
                    rng.uniform(0.1, 0.6),
                    (x, y, float(s[2])),
                    _yaw_quat(yaw),
                )
            ]
            r = float(np.hypot(s[0], s[1]))
        if len(parts) > budget - len(obs):
            continue
        if any(np.hypot(x - fx, y - fy) < r + fr + 0.3 for fx, fy, fr in foot):
            continue
        foot.append((x, y, r))
        obs += parts
    return obs


def room_3d(rng, name):
    """A furnished room with doors; ``(Scenario, hard, expected)`` or None."""
    robot = _drone(rng)
    a1 = robot.axes[0]
    Lx, Ly, Lz = rng.uniform(8, 14), rng.uniform(5, 9), rng.uniform(2.6, 3.4)
    nwall = 1 if rng.random() < 0.6 else 2
    hard = rng.random() < 0.5
    xs = (
        np.sort(rng.uniform(0.3, 0.7, nwall)) * Lx
        if nwall == 1
        else (np.array([rng.uniform(0.3, 0.4), rng.uniform(0.6, 0.7)]) * Lx)
    )
    obs, doors = [], []
    tw = rng.uniform(0.05, 0.08)
    for xw in xs:
        dw = rng.uniform(0.8, 1.4) if not hard else rng.uniform(1.2, 2.0) * 2 * robot.axes[1]
        dh = rng.uniform(1.8, 2.2)
        yd = rng.uniform(0.8 + dw / 2, Ly - 0.8 - dw / 2)
        obs += [
            _box3((xw - tw, -0.1, -0.1), (xw + tw, yd - dw / 2, Lz + 0.1)),
            _box3((xw - tw, yd + dw / 2, -0.1), (xw + tw, Ly + 0.1, Lz + 0.1)),
            _box3((xw - tw, yd - dw / 2 - 0.05, dh), (xw + tw, yd + dw / 2 + 0.05, Lz + 0.1)),
        ]
        doors.append((float(xw), float(yd), float(dw), float(dh)))
    avoid = [(xw, yd, dw / 2 + 1.0) for xw, yd, dw, _ in doors]
    if hard:
        # A floor-to-ceiling shelf parallel to the first wall, a corridor narrower than the
        # drone is long in front of the door, open at one end only: the drone flies along
        # the corridor and must turn 90 degrees right at the door.
        xw, yd, dw, _ = doors[0]
        wc = rng.uniform(0.75, 1.1) * 2 * a1
        xs_ = xw - tw - wc - 0.1
        side = rng.choice([-1, 1])
        y_end = yd + side * (dw / 2 + rng.uniform(0.1, 0.6) * a1)
        y_far = yd - side * (dw / 2 + rng.uniform(2.0, 4.0) * a1)
        # The open end stays inside the room with space to fly in (else the shelf would seal
        # the corridor against the side wall and the door with it).
        y_far = float(np.clip(y_far, 2 * a1 + 0.4, Ly - 2 * a1 - 0.4))
        if side * (yd - y_far) < dw / 2 + a1:
            return None
        ylo, yhi = sorted((y_end, y_far))
        obs.append(_box3((xs_ - 0.1, ylo, -0.1), (xs_ + 0.1, yhi, Lz + 0.1)))
        # Close the corridor's near end (towards the door) against the wall.
        yc = y_end if side > 0 else y_end
        obs.append(
            _box3(
                (xs_ - 0.1, yc - 0.05 * side - 0.05, -0.1),
                (xw - tw + 0.01, yc - 0.05 * side + 0.05, Lz + 0.1),
            )
        )
        avoid.append((xs_, 0.5 * (ylo + yhi), 0.5 * (yhi - ylo) + 0.8))
    # Waypoints by construction (witness aids): in front of and behind every door, level,
    # long axis through it; for the shelf corridor, its open end and its spot facing the door,
    # long axis along the corridor.
    way = []
    for i, (xw, yd, _dw, dh) in enumerate(doors):
        zd = min(1.0, 0.5 * dh)
        if hard and i == 0:
            xcm = 0.5 * (xs_ + 0.1 + xw - tw)
            yaw = 0.5 * np.pi
            way += [
                [xcm, y_far - side * (a1 + 0.2), zd, *_yaw_quat(yaw)],
                [xcm, yd, zd, *_yaw_quat(yaw)],
            ]
        else:
            way.append([xw - tw - a1 - 0.15, yd, zd, 0.0, 0.0, 0.0, 1.0])
        way.append([xw + tw + a1 + 0.15, yd, zd, 0.0, 0.0, 0.0, 1.0])
    budget = 40 - len(obs)
    bounds = np.concatenate([[0.0], xs, [Lx]])
    per = budget // len(bounds[:-1])
    for i in range(len(bounds) - 1):
        obs += _furniture(rng, (bounds[i] + tw, 0.0), (bounds[i + 1] - tw, Ly), per, avoid, Lz)
    lo, hi = np.zeros(3), np.array([Lx, Ly, Lz])
    ws = (lo, hi)
    start = _free_pose3(rng, robot, obs, (0.3, 0.3, 0.3), (xs[0] - 1.0, Ly - 0.3, Lz - 0.3), ws)
    goal = _free_pose3(rng, robot, obs, (xs[-1] + 1.0, 0.3, 0.3), hi - 0.3, ws)
    if start is None or goal is None:
        return None
    meta = {
        "doors": doors,
        "rooms": nwall + 1,
        "door_narrow": bool(hard),
        "waypoints": [list(start)] + way + [list(goal)],
    }
    return _scenario(name, 3, lo, hi, robot, start, goal, obs, meta), bool(hard), "feasible"


def _tunnel_wall(x0, x1, yc, zc, w, h, size, eps=(0.1, 0.1)):
    """Four blocks filling the plane slab x0..x1 of the box except a w x h tunnel."""
    _, Y, Z = size
    e = 0.1
    return [
        _box3((x0, -e, -e), (x1, yc - w / 2, Z + e), eps),
        _box3((x0, yc + w / 2, -e), (x1, Y + e, Z + e), eps),
        _box3((x0, yc - w / 2 - e, -e), (x1, yc + w / 2 + e, zc - h / 2), eps),
        _box3((x0, yc - w / 2 - e, zc + h / 2), (x1, yc + w / 2 + e, Z + e), eps),
    ]


def tunnel_3d(rng, name):
    """Walls with offset tunnels; ``(Scenario, hard, expected)`` or None."""
    robot = _drone(rng, eps=(0.6, 1.2))
    a1, a2, a3 = robot.axes
    size = np.array([rng.uniform(14, 20), rng.uniform(6, 10), rng.uniform(4, 7)])
    k = int(rng.integers(1, 4))
    obs, tun = [], []
    x = rng.uniform(0.3, 0.4) * size[0]
    for _ in range(k):
        D = rng.uniform(0.5, 2.5) * a1
        w = rng.uniform(1.2, 1.6) * 2 * a2
        h = rng.uniform(1.2, 1.6) * 2 * a3
        yc = rng.uniform(1.0, size[1] - 1.0)
        zc = rng.uniform(1.0, size[2] - 1.0)
        obs += _tunnel_wall(x, x + D, yc, zc, w, h, size)
        tun.append([float(x), float(D), float(yc), float(zc), float(w), float(h)])
        x = x + D + rng.uniform(1.3, 3.0) * 2 * a1
    if x > size[0] - 1.5:
        return None
    x_first, x_last = tun[0][0], tun[-1][0] + tun[-1][1]
    # Clutter in front of and behind the tunnels, kept off the tunnel mouths.
    m = int(rng.integers(0, 9))
    C = np.column_stack(
        [
            np.where(
                rng.random(m) < 0.5,
                rng.uniform(0.5, x_first - 1.5, m),
                rng.uniform(x_last + 1.5, size[0] - 0.5, m),
            ),
            rng.uniform(0.5, size[1] - 0.5, m),
            rng.uniform(0.5, size[2] - 0.5, m),
        ]
    )
    Q = _random_quats(rng, m)
    for i in range(m):
        axes = rng.uniform(0.2, 0.8, 3)
        obs.append(
            Superquadric(
                tuple(axes), rng.uniform(0.1, 1.9), rng.uniform(0.1, 1.9), tuple(C[i]), tuple(Q[i])
            )
        )
    ws = (np.zeros(3), size)
    start = _free_pose3(rng, robot, obs, (0.3, 0.3, 0.3), (x_first - 0.3, *(size[1:] - 0.3)), ws)
    goal = _free_pose3(rng, robot, obs, (x_last + 0.3, 0.3, 0.3), size - 0.3, ws)
    if start is None or goal is None:
        return None
    # Waypoints by construction: level, long axis along the tunnel, in front of and behind
    # each tunnel (witness.py may join them with local RRT-Connect runs).
    way = []
    for x0, D, yc, zc, _, _ in tun:
        way += [
            [x0 - a1 - 0.05, yc, zc, 0.0, 0.0, 0.0, 1.0],
            [x0 + D + a1 + 0.05, yc, zc, 0.0, 0.0, 0.0, 1.0],
        ]
    meta = {"tunnels": tun, "waypoints": [list(start)] + way + [list(goal)]}
    return (_scenario(name, 3, (0, 0, 0), size, robot, start, goal, obs, meta), True, "feasible")


def _random_sqs3(rng, k, lo, hi, size=(0.2, 2.0)):
    C = rng.uniform(lo, hi, (k, 3))
    A = rng.uniform(*size, k)
    # Aspect ratios up to 1:20 between the longest and shortest semi-axis.
    ratios = np.column_stack([np.ones(k), rng.uniform(1, 20, k), rng.uniform(1, 20, k)])
    ratios = np.minimum(ratios, ratios.max(axis=1, keepdims=True))
    axes = A[:, None] / rng.permuted(ratios, axis=1)
    axes = np.maximum(axes, 0.03)
    Q = _random_quats(rng, k)
    E = rng.uniform(0.1, 1.99, (k, 2))
    return [
        Superquadric(tuple(axes[i]), E[i, 0], E[i, 1], tuple(C[i]), tuple(Q[i])) for i in range(k)
    ]


def random_3d(rng, name):
    """Random superquadrics; ``(Scenario, hard, expected)`` or None."""
    size = rng.uniform(5, 20, 3)
    size[2] = max(size[2], 4.0)
    k = int(rng.integers(2, 41))
    scale = 0.06 * float(size.mean())
    obs = _random_sqs3(rng, k, 0, size, (scale, 4 * scale))
    robot = _drone(rng, eps=(0.3, 1.8))
    for _ in range(20):
        ws = (np.zeros(3), size)
        start = _free_pose3(rng, robot, obs, (0, 0, 0), size, ws, yaw_only=rng.random() < 0.7)
        goal = _free_pose3(rng, robot, obs, (0, 0, 0), size, ws, yaw_only=True)
        if start and goal and np.linalg.norm(np.subtract(start[:3], goal[:3])) > 0.4 * size.min():
            break
    else:
        return None
    meta = {"obstacles": k}
    return _scenario(name, 3, (0, 0, 0), size, robot, start, goal, obs, meta), False, "unknown"


def infeasible_3d(rng, name):
    """A 3D scene infeasible by construction; ``(Scenario, hard, expected)`` or None."""
    robot = _drone(rng, eps=(0.5, 1.8))
    r_in = inscribed_radius(robot)
    size = np.array([rng.uniform(8, 14), rng.uniform(5, 9), rng.uniform(3, 5)])
    kind = "hole" if rng.random() < 0.5 else "box"
    if kind == "hole":
        # A wall whose only hole is smaller than the inscribed ball in both directions.
        x0 = rng.uniform(0.4, 0.6) * size[0]
        D = rng.uniform(0.1, 0.5)
        w, h = rng.uniform(0.3, 0.9, 2) * 2 * r_in
        yc, zc = rng.uniform(1.0, size[1] - 1.0), rng.uniform(1.0, size[2] - 1.0)
        obs = _tunnel_wall(x0, x0 + D, yc, zc, w, h, size)
        ws = (np.zeros(3), size)
        start = _free_pose3(rng, robot, obs, (0.3, 0.3, 0.3), (x0 - 0.3, *(size[1:] - 0.3)), ws)
        goal = _free_pose3(rng, robot, obs, (x0 + D + 0.3, 0.3, 0.3), size - 0.3, ws)
        meta = {"kind": kind, "hole_m": [float(w), float(h)], "inscribed_radius_m": r_in}
    else:
        # A closed box of six overlapping plates around the start.
        c = rng.uniform(size * 0.3, size * 0.5)
        half = robot.bounding_radius * rng.uniform(1.3, 2.0) * np.ones(3)
        half[2] = min(half[2], 0.45 * size[2])
        c[2] = 0.5 * size[2]
        t = rng.uniform(0.05, 0.15)
        obs = []
        for k in range(3):
            for s in (-1, 1):
                lo, hi = c - half - t, c + half + t
                lo[k], hi[k] = (c[k] + s * half[k] - t, c[k] + s * half[k] + t)
                obs.append(_box3(lo, hi, (0.1, 0.1)))
        ws = (np.zeros(3), size)
        start = _free_pose3(rng, robot, obs, c - 0.2 * half, c + 0.2 * half, ws)
        goal = _free_pose3(rng, robot, obs, (size[0] * 0.75, 0.3, 0.3), size - 0.3, ws)
        meta = {"kind": kind, "box_half_m": half.tolist(), "inscribed_radius_m": r_in}
    if start is None or goal is None:
        return None
    return (_scenario(name, 3, (0, 0, 0), size, robot, start, goal, obs, meta), False, "infeasible")


# family name -> (builder, count, dim)
FAMILIES = {
    "bar-maze-2d": (bar_maze_2d, 32, 2),
    "rotate-gap-2d": (rotate_gap_2d, 40, 2),
    "slim-corridor-2d": (slim_corridor_2d, 35, 2),
    "shelf-2d": (shelf_2d, 20, 2),
    "random-2d": (random_2d, 30, 2),
    "infeasible-2d": (infeasible_2d, 10, 2),
    "room-3d": (room_3d, 16, 3),
    "tunnel-3d": (tunnel_3d, 14, 3),
    "random-3d": (random_3d, 20, 3),
    "infeasible-3d": (infeasible_3d, 6, 3),
}
FAMILY_IDS = {name: i for i, name in enumerate(FAMILIES)}


def generate_scene(seed, family, index):
    """One scene of ``family`` for ``(seed, index)``: a :class:`Scenario`, deterministic."""
    builder, _, dim = FAMILIES[family]
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), FAMILY_IDS[family], index]))
    name = f"{family}-{index:03d}"
    for attempt in range(MAX_TRIES):
        out = builder(rng, name)
        if out is None:
            continue
        scn, hard, expected = out
        if not endpoints_ok(scn):
            continue
        meta = {
            "family": family,
            "seed": int(seed),
            "index": int(index),
            "attempt": attempt,
            "hard": bool(hard),
            "expected": expected,
            "units": "m",
        }
        meta.update(_plain(scn.meta))
        return scn.replace(meta=meta)
    raise RuntimeError(f"{name}: no valid scene in {MAX_TRIES} attempts")


def _plain(x):
    """JSON-ready copy of meta values (numpy scalars/arrays to floats/lists)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_plain(v) for v in x]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return float(x)
    return x


def generate_family(seed, family, count=None):
    """The scenes of one family, a list of :class:`Scenario`."""
    n = FAMILIES[family][1] if count is None else count
    return [generate_scene(seed, family, i) for i in range(n)]


def generate(seed=0, families=None):
    """All scenes of the corpus (``families``: a subset of names), a list of :class:`Scenario`."""
    out = []
    for fam in families or FAMILIES:
        out += generate_family(seed, fam)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=SCENES_DIR)
    ap.add_argument(
        "--family",
        action="append",
        choices=list(FAMILIES),
        help="only these families (repeatable); the index is rewritten for them",
    )
    args = ap.parse_args(argv)
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a core dependency

        def tqdm(x, **_):
            return x

    fams = args.family or list(FAMILIES)
    index_path = args.out / "index.json"
    index = {}
    if index_path.exists() and args.family:
        index = {r["name"]: r for r in json.loads(index_path.read_text())["scenes"]}
    jobs = [(f, i) for f in fams for i in range(FAMILIES[f][1])]
    for fam, i in tqdm(jobs, desc="generate", unit="scene"):
        scn = generate_scene(args.seed, fam, i)
        save_scenario(scn, args.out / f"{scn.name}.json")
        m = scn.meta
        index[scn.name] = {
            "name": scn.name,
            "family": fam,
            "dim": scn.dim,
            "hard": m["hard"],
            "expected": m["expected"],
            "obstacles": len(scn.obstacles),
        }
    rows = sorted(index.values(), key=lambda r: r["name"])
    write_atomic(index_path, json.dumps({"seed": args.seed, "scenes": rows}, indent=1))
    n2 = sum(r["dim"] == 2 for r in rows)
    nh = sum(r["hard"] for r in rows)
    ni = sum(r["expected"] == "infeasible" for r in rows)
    print(
        f"{len(rows)} scenes ({n2} 2D, {len(rows) - n2} 3D, {nh} hard, {ni} infeasible) "
        f"in {args.out}",
        file=sys.stderr,
    )


if __name__ == "__main__":
    main()
