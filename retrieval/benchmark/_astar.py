"""A* on a pose lattice with the exact robot body.

2D: an SE(2) lattice, cells of ``resolution`` metres in (x, y) times ``headings`` headings over
[0, pi) (an SQ is centrally symmetric, so theta and theta + pi are the same body); moves are the 8
grid neighbours at fixed heading and one heading step at a fixed cell. 3D: an (x, y, z) lattice
times a fixed set of ``orientations`` (the start attitude and world-fixed rolls, pitches and yaws
of 45 and 90 deg); moves are the 26 grid neighbours and any orientation change at a fixed cell.

Collision: the clearance of every lattice node comes from one vectorized call of
:meth:`BodyChecker.clearance` (certified bound, exact GJK where the bound is unsure). An edge
between free nodes with clearances ``c1, c2`` and body displacement bound ``delta`` (translation
plus bounding radius times rotation angle) is free if ``c1 + c2 - delta > 2 margin`` (no body
point moves more than ``delta``, so every intermediate pose keeps at least that clearance);
otherwise it is dropped (``edge_check="certified"``, the default) or checked exactly when A*
first relaxes it (``edge_check="exact"``). Start/goal hook-up motions are always checked exactly.

Cost: translation plus bounding radius times rotation angle; heuristic: straight-line distance
to the goal position (admissible).
"""

from __future__ import annotations

import heapq
import itertools
import time

import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.errors import ValidationError
from retrieval.planning._collision import BodyChecker, resolution
from retrieval.planning._result import PlannerResult
from retrieval.tolerances import TOL

__all__ = ["plan_astar", "default_orientations"]


def default_orientations(start_quat, robot=None):
    """The 3D orientation set: the start attitude, then world-fixed attitudes: identity,
    roll/pitch +-45/90 deg and yaw 45/90/-45 deg (about the world axes, so the set does not move
    with a random start yaw).

    The yaws are left out for a body symmetric about its z axis (``a1 == a2``, ``eps2 == 1``),
    where they give the same body; attitudes within 1e-6 rad of the start's are dropped.
    """
    q0 = Rotation.from_quat(np.asarray(start_quat, float))
    rel = [
        Rotation.identity(),
        *(Rotation.from_euler(ax, a) for ax in "xy" for a in (np.pi / 4, -np.pi / 4, np.pi / 2)),
    ]
    symmetric = (
        robot is not None
        and np.isclose(robot.axes[0], robot.axes[1])
        and np.isclose(robot.eps_array[1], 1.0)
    )
    if not symmetric:
        rel += [Rotation.from_euler("z", a) for a in (np.pi / 4, np.pi / 2, -np.pi / 4)]
    out = [q0.as_quat()]
    for r in rel:
        if (q0.inv() * r).magnitude() > TOL.parallel:
            out.append(r.as_quat())
    return np.array(out)


def _default_resolution(scenario, robot):
    d = scenario.dim
    span = scenario.upper - scenario.lower
    target_cells = 20_000 if d == 2 else 40_000
    h_cells = (np.prod(span) / target_cells) ** (1.0 / d)
    return float(max(0.5 * np.min(robot.axes), h_cells))


def plan_astar(
    scenario,
    *,
    time_limit=10.0,
    seed=0,
    resolution_m=None,
    headings=16,
    orientations=None,
    robot=None,
    margin=None,
    edge_check="certified",
):
    """A* on the pose lattice; see the module docstring.

    Parameters
    ----------
    resolution_m : float, optional
        Cell size (m); default: about 20,000 cells (2D) / 40,000 (3D), never below half the body's
        smallest semi-axis.
    headings : int
        2D headings over [0, pi).
    orientations : array-like, shape (k, 4), optional
        3D orientation set (scalar-last quaternions); default :func:`default_orientations`.
    robot : SQ, optional
        Plan for this body at one fixed orientation (the sphere baseline).
    edge_check : {"certified", "exact"}
        Edges the node clearances do not certify are dropped (default: the lattice alone decides,
        fast) or checked exactly when first relaxed (slower, finds a few more narrow edges).
    """
    t0 = time.perf_counter()
    if edge_check not in ("certified", "exact"):
        raise ValidationError("edge_check", edge_check, "expected 'certified' or 'exact'")
    lazy_exact = edge_check == "exact"
    d = scenario.dim
    body = robot if robot is not None else scenario.robot
    step, _ = resolution(scenario)
    checker = BodyChecker(scenario, margin=0.5 * step if margin is None else margin, robot=body)
    h = float(resolution_m) if resolution_m else _default_resolution(scenario, body)
    lo, hi = scenario.lower, scenario.upper
    n = np.maximum(np.floor((hi - lo) / h).astype(int), 1)
    axes = [
        lo[k] + 0.5 * ((hi[k] - lo[k]) - (n[k] - 1) * h) + h * np.arange(n[k]) for k in range(d)
    ]
    start = np.asarray(scenario.start, float)
    r_b = checker.r_body
    fixed = robot is not None
    # Orientation set and rotation moves (pairs, angle).
    if d == 2:
        K = 1 if fixed else int(headings)
        dth = np.pi / K
        rots = start[2] + dth * np.arange(K)
        rot_moves = [] if K == 1 else [(+1, dth), (-1, -dth)]
        ori_rows = rots[:, None]
    else:
        Q = (
            np.asarray(start[3:], float)[None]
            if fixed
            else (
                np.asarray(orientations, float)
                if orientations is not None
                else default_orientations(start[3:], body)
            )
        )
        K = len(Q)
        RQ = Rotation.from_quat(Q)
        ang = np.array([(RQ[i].inv() * RQ).magnitude() for i in range(K)]).reshape(K, K)
        ori_rows = Q
    info = {
        "resolution_m": h,
        "cells": int(np.prod(n)),
        "orientations": int(K),
        "margin_m": checker.margin,
        "edge_check": edge_check,
    }
    # Node poses, index = ((k * n0 + i0) * n1 + i1) [* n2 + i2].
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, d)
    ncell = len(grid)
    poses = np.concatenate([np.tile(grid, (K, 1)), np.repeat(ori_rows, ncell, axis=0)], axis=1)
    # The lattice uses the certified bound alone (no GJK): it can only drop nodes whose true
    # clearance exceeds the margin by less than the bound's error, never admit a colliding one.
    # 3D: a coarser direction set for the bulk build (still a certified bound, a few cm looser).
    lattice_checker = (
        checker
        if d == 2
        else BodyChecker(scenario, margin=checker.margin, robot=body, n_directions=64)
    )
    clear = lattice_checker.clearance(poses, exact=False)
    free = clear > checker.margin
    info["free_fraction"] = float(free.mean())
    strides = np.cumprod([1, *n[::-1]])[::-1][1:]  # per-axis stride within a layer
    idx_cell = np.stack(np.meshgrid(*[np.arange(m) for m in n], indexing="ij"), -1).reshape(-1, d)
    # Move tables: for every node and move, the neighbour (-1 outside) and the edge state
    # (0 blocked, 1 certified free, 2 to be checked exactly when first relaxed).
    move_nb, move_state, move_cost, move_kind = [], [], [], []
    all_idx = np.arange(K * ncell)
    k_of = all_idx // ncell
    c_of = all_idx % ncell
    for o in itertools.product((-1, 0, 1), repeat=d):
        if not any(o):
            continue
        jj = idx_cell + np.array(o)
        inside = np.all((jj >= 0) & (jj < n), axis=1)
        nb_c = np.where(inside, jj @ strides, 0)
        nb = np.where(inside[c_of], k_of * ncell + nb_c[c_of], -1)
        move_nb.append(nb)
        move_cost.append(float(np.linalg.norm(o)) * h)
        move_kind.append(0)
    if d == 2:
        for dk, a in rot_moves:
            move_nb.append(((k_of + dk) % K) * ncell + c_of)
            move_cost.append(r_b * abs(a))
            move_kind.append(dk)
    elif K > 1:
        for k2 in range(K):
            nb = np.where(k_of != k2, k2 * ncell + c_of, -1)
            move_nb.append(nb)
            move_cost.append(None)
            move_kind.append(("o", k2))
    for j, nb in enumerate(move_nb):
        if move_cost[j] is None:
            delta = r_b * ang[k_of, move_kind[j][1]]
        else:
            delta = move_cost[j]
        ok = nb >= 0
        nbs = np.where(ok, nb, 0)
        both = ok & free & free[nbs]
        cert = both & (clear + clear[nbs] - delta > 2 * checker.margin)
        move_state.append(np.where(cert, 1, np.where(both, 2, 0)).astype(np.int8))
    cost_tab = []
    for j in range(len(move_nb)):
        if move_cost[j] is None:
            cost_tab.append((r_b * ang[k_of, move_kind[j][1]]).tolist())
        else:
            cost_tab.append(None)
    nb_l = [m.tolist() for m in move_nb]
    st_l = [m.tolist() for m in move_state]
    free_l = free.tolist()
    info["lattice_build_s"] = time.perf_counter() - t0
    if time.perf_counter() - t0 > time_limit:
        return PlannerResult("failure", "timeout", None, time.perf_counter() - t0, info)

    goal_pos = scenario.goal_position
    goal_ori = scenario.goal_orientation

    def pose_of(idx):
        return poses[idx]

    # Start and goal hook-ups: nearby free nodes reachable by one exactly checked motion.
    def near_cells(p):
        base = np.clip(np.round((p - np.array([a[0] for a in axes])) / h).astype(int), 0, n - 1)
        cand = []
        for o in itertools.product((-1, 0, 1), repeat=d):
            ii = base + np.array(o)
            if np.all(ii >= 0) and np.all(ii < n):
                cand.append(int(np.dot(ii, strides)))
        return sorted(cand, key=lambda c: np.linalg.norm(grid[c] - p))

    def nearest_oris(row):
        if K == 1:
            return [0]
        if d == 2:
            diff = np.abs((row[2] - rots + np.pi / 2) % np.pi - np.pi / 2)
            return list(np.argsort(diff)[:2])
        a = (Rotation.from_quat(Q).inv() * Rotation.from_quat(row[3:])).magnitude()
        return list(np.argsort(a)[:2])

    def hook_pose(node, row, reverse=False):
        """The node pose with its heading unwrapped next to ``row`` (2D), for the hook motion."""
        p = pose_of(node).copy()
        if d == 2:
            p[2] = row[2] + ((p[2] - row[2] + np.pi / 2) % np.pi - np.pi / 2)
        return p

    def rot_dist(a, b):
        if d == 2:
            return abs(a[2] - b[2])
        return float((Rotation.from_quat(a[3:]).inv() * Rotation.from_quat(b[3:])).magnitude())

    starts = []
    for c in near_cells(start[:d])[:4]:
        for k in nearest_oris(start):
            node = int(k) * ncell + c
            if not free_l[node]:
                continue
            p = hook_pose(node, start)
            if checker.motion_valid(start, p):
                starts.append((node, np.linalg.norm(p[:d] - start[:d]) + r_b * rot_dist(start, p)))
    if not starts:
        return PlannerResult("failure", "no_start_connection", None, time.perf_counter() - t0, info)
    goal_nodes = {}
    for c in near_cells(goal_pos)[:4]:
        ks = range(K) if goal_ori is None else nearest_oris(np.asarray(scenario.goal, float))
        for k in ks:
            node = int(k) * ncell + c
            if free_l[node]:
                goal_nodes[node] = None  # checked lazily when popped
    if not goal_nodes:
        return PlannerResult("failure", "no_goal_connection", None, time.perf_counter() - t0, info)

    heur_cell = np.linalg.norm(grid - goal_pos, axis=1)
    heur_l = np.tile(heur_cell, K).tolist()

    def heur(node):
        return heur_l[node]

    def goal_row_for(node):
        """The goal pose reached from ``node``: its heading kept, or the fixed one (2D: the
        representative nearest the node's heading)."""
        p = pose_of(node).copy()
        p[:d] = goal_pos
        if goal_ori is not None:
            p[d:] = np.asarray(scenario.goal[d:], float)
            if d == 2:
                p[2] += 2 * np.pi * np.round((pose_of(node)[2] - p[2]) / (2 * np.pi))
        return p

    g = {}
    parent = {}
    heap = []
    for node, cost in starts:
        if cost < g.get(node, np.inf):
            g[node] = cost
            parent[node] = -1
            heapq.heappush(heap, (cost + heur(node), cost, node))
    closed = set()
    n_exp = 0
    n_exact = 0
    found = None
    while heap:
        f, gc, node = heapq.heappop(heap)
        if node in closed:
            continue
        closed.add(node)
        n_exp += 1
        if n_exp % 512 == 0 and time.perf_counter() - t0 > time_limit:
            info.update(expansions=n_exp, exact_edge_checks=n_exact)
            return PlannerResult("failure", "timeout", None, time.perf_counter() - t0, info)
        if node in goal_nodes:
            p = pose_of(node)
            if checker.motion_valid(p, goal_row_for(node)):
                found = node
                break
        for j in range(len(nb_l)):
            state = st_l[j][node]
            if state == 0:
                continue
            nb = nb_l[j][node]
            if nb in closed:
                continue
            cost = move_cost[j] if move_cost[j] is not None else cost_tab[j][node]
            ng = gc + cost
            if ng >= g.get(nb, np.inf):
                continue
            if state == 2:
                if not lazy_exact:
                    continue
                n_exact += 1
                a_pose, b_pose = pose_of(node), pose_of(nb)
                if d == 2 and move_kind[j] != 0:
                    b_pose = b_pose.copy()
                    b_pose[2] = a_pose[2] + move_kind[j] * dth
                ok = checker.motion_valid(a_pose, b_pose)
                st_l[j][node] = 1 if ok else 0
                if not ok:
                    continue
            g[nb] = ng
            parent[nb] = node
            heapq.heappush(heap, (ng + heur_l[nb], ng, nb))
    info.update(expansions=n_exp, exact_edge_checks=n_exact)
    if found is None:
        return PlannerResult("failure", "no_path", None, time.perf_counter() - t0, info)
    chain = []
    node = found
    while node != -1:
        chain.append(node)
        node = parent[node]
    chain.reverse()
    rows = [start]
    for node in chain:
        p = pose_of(node).copy()
        if d == 2:
            prev = rows[-1][2]
            p[2] = prev + ((p[2] - prev + np.pi / 2) % np.pi - np.pi / 2)
        rows.append(p)
    gr = goal_row_for(found)
    if d == 2:
        gr[2] += rows[-1][2] - pose_of(found)[2]  # same unwrapping as the chain
    rows.append(gr)
    out = np.array(rows)
    info["cost"] = float(g[found])
    return PlannerResult("success", None, out, time.perf_counter() - t0, info)
