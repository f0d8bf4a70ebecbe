"""Pulling a validated path tight without lowering its body clearance (elastic band).

The roadmap's routes follow the Voronoi edges, midway between obstacles, which keeps the
clearance high but makes the route long where the space is open: only the bottleneck of the
route sets its clearance. This stage shortens the path while keeping every pose's body
clearance at least ``floor`` (the validated path's own minimum), with the free-space bubbles
of Quinlan and Khatib's elastic bands:

* a node at pose ``p`` whose exact body clearance is ``c(p)`` owns a bubble of radius
  ``r(p) = c(p) - floor``: the body's clearance changes by at most the largest displacement of
  any body point, and a straight move of length ``t`` with a rotation by ``phi`` displaces no
  body point by more than ``t + rho * phi`` (``rho`` the body's circumradius), so every pose
  within that displacement of ``p`` keeps clearance ``>= floor``;
* a straight segment between two nodes (positions linear, orientation interpolated along the
  shortest arc) is certified when its displacement ``t + rho * phi`` is at most
  ``r(p) + r(q)``: each of its poses lies within the bubble of one end.

Segments of the input path are trusted as they are (the path passed the exact check); a node
moves only where both new segments are certified, a node is dropped where its neighbours'
bubbles overlap, and trusted segments are split so that their nodes can move. The obstacles
count with ``floor``, the walls with ``wall_floor`` (at most the input path's own wall
clearance). The result is
still judged by :func:`retrieval.validation.check_path` and kept only where it is shorter and
not less clear.
"""

from __future__ import annotations

import time

import numpy as np

from retrieval.planning._cspace import _wall_clearance
from retrieval.validation import _body_clearances, densify, pose_rotations

__all__ = ["tighten_path"]

# Move fractions towards the neighbours' midpoint, tried largest first.
_FRACTIONS = (1.0, 0.5)
# Iterations of split -> move -> drop, and the relative length gain that ends them early.
_MAX_ITERS = 10
_MIN_GAIN = 2e-3
# GJK accuracy of the bubbles (relative to each pair's size).
_GJK_TOL = 1e-3
# Node budget: segments are split only while the path has fewer nodes than this.
_MAX_NODES = 120
# The input path is cut into this many straight pieces at first.
_STEPS = 24.0


def _displacement(A, B, dim, rho):
    """Largest body-point displacement bound of the straight moves A[k] -> B[k]; shape (n,)."""
    t = np.linalg.norm(B[:, :dim] - A[:, :dim], axis=1)
    if dim == 2:
        return t + rho * np.abs(B[:, 2] - A[:, 2])
    dot = np.abs(np.sum(A[:, 3:] * B[:, 3:], axis=1))
    return t + rho * 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def _interpolate(A, B, s, dim):
    """Poses at fraction ``s`` (shape (n,)) of the straight moves A -> B (slerp in 3D)."""
    s = np.asarray(s, float)[:, None]
    out = A + s * (B - A)
    if dim == 3:
        qa, qb = A[:, 3:], B[:, 3:].copy()
        qb[np.sum(qa * qb, axis=1) < 0] *= -1.0  # the shorter arc
        om = np.arccos(np.clip(np.sum(qa * qb, axis=1), -1.0, 1.0))[:, None]
        so = np.sin(om)
        near = so < 1e-9  # (almost) equal orientations: the linear weights are exact enough
        so_safe = np.where(near, 1.0, so)
        w_a = np.where(near, 1.0 - s, np.sin((1.0 - s) * om) / so_safe)
        w_b = np.where(near, s, np.sin(s * om) / so_safe)
        q = w_a * qa + w_b * qb
        out[:, 3:] = q / np.linalg.norm(q, axis=1, keepdims=True)
    return out


class _Clearance:
    """Body clearance above the floor (obstacles) or above the wall floor (walls), batched."""

    def __init__(self, scenario, floor, wall_floor=0.0):
        self.scn = scenario
        self.floor = float(floor)
        self.wall_floor = float(wall_floor)
        self.evaluations = 0

    def radius(self, P):
        scn = self.scn
        self.evaluations += len(P)
        R = pose_rotations(P, scn.dim)
        walls = _wall_clearance(scn, P[:, : scn.dim], R) - self.wall_floor
        if scn.obstacles:
            # GJK's certified lower bounds at a looser accuracy: a bubble may only be smaller
            # than the true one, never larger.
            obs = _body_clearances(
                scn.robot, scn.obstacles, P, scn.dim, tol=_GJK_TOL, lower=True
            ).min(axis=1)
            return np.minimum(obs - self.floor, walls)
        return walls


def tighten_path(scenario, poses, floor, deadline=None, wall_floor=0.0):
    """Shorten a validated path keeping its body clearance ``>= floor`` (module docstring).

    Parameters
    ----------
    scenario : Scenario
    poses : ndarray, shape (n, 3) or (n, 7)
        A path that passed :func:`retrieval.validation.check_path`.
    floor : float
        The body clearance to keep from the obstacles (at most the path's own minimum).
    wall_floor : float
        The body clearance to keep from the workspace walls (a wall is often a physical one, a
        shelf's side: the planner passes its safety margin), at most the input path's own.
    deadline : float, optional
        ``time.perf_counter()`` value at which to stop with the best path so far.

    Returns
    -------
    poses : ndarray, shape (k, 3) or (k, 7)
    info : dict
        ``iterations``, ``evaluations`` (clearance evaluations) and ``nodes``.
    """
    dim = scenario.dim
    rho = float(scenario.robot.bounding_radius)
    P0 = np.asarray(poses, float)
    arc = float(np.sum(np.linalg.norm(np.diff(P0[:, :dim], axis=0), axis=1)))
    if len(P0) < 3 or arc <= 0:
        return P0, {"iterations": 0, "evaluations": 0, "nodes": len(P0)}
    step = arc / _STEPS
    P = densify(P0, dim, step, step / rho)
    # Never demand more from the walls than the input path keeps (at its densified poses).
    w0 = float(_wall_clearance(scenario, P[:, :dim], pose_rotations(P, dim)).min())
    clr = _Clearance(scenario, floor, max(0.0, min(float(wall_floor), w0)))
    r = clr.radius(P)
    trusted = np.ones(len(P) - 1, bool)  # segments of the input path
    stale = np.zeros(len(P), bool)  # failed every move, neighbours unchanged since
    fr = np.asarray(_FRACTIONS)
    length = arc
    iterations = 0
    for iterations in range(1, _MAX_ITERS + 1):  # noqa: B007 (reported after the loop)
        if deadline is not None and time.perf_counter() > deadline:
            break
        # Split trusted segments that are not certified, so that their nodes can move; only
        # where a half can be certified by the larger bubble (a stretch at the floor cannot).
        d = _displacement(P[:-1], P[1:], dim, rho)
        split = trusted & (d > r[:-1] + r[1:]) & (np.maximum(r[:-1], r[1:]) >= 0.25 * d)
        if split.any() and len(P) < _MAX_NODES:
            idx = np.flatnonzero(split)[: _MAX_NODES - len(P)]
            M = _interpolate(P[idx], P[idx + 1], np.full(len(idx), 0.5), dim)
            P = np.insert(P, idx + 1, M, axis=0)
            r = np.insert(r, idx + 1, clr.radius(M))
            trusted = np.insert(trusted, idx + 1, trusted[idx])
            stale = np.insert(stale, idx + 1, False)
            stale[idx] = stale[idx + 2] = False
        # Every fraction of every movable node in one batch (the clearances do not depend
        # on the neighbours); odd nodes are then moved against their old neighbours, even ones
        # against the odd nodes' new poses, so every new segment is certified.
        I_all = np.arange(1, len(P) - 1)
        I_all = I_all[~stale[I_all]]
        moved_any = False
        if len(I_all):
            mid = _interpolate(P[I_all - 1], P[I_all + 1], np.full(len(I_all), 0.5), dim)
            k, f = np.repeat(I_all, len(fr)), np.tile(fr, len(I_all))
            Q_all = _interpolate(P[k], np.repeat(mid, len(fr), axis=0), f, dim)
            rQ_all = clr.radius(Q_all).reshape(len(I_all), len(fr))
            Q_all = Q_all.reshape(len(I_all), len(fr), -1)
            for parity in (1, 0):
                sel_nodes = (I_all % 2) == parity
                I = I_all[sel_nodes]
                if not len(I):
                    continue
                Q, rQ = Q_all[sel_nodes], rQ_all[sel_nodes]
                lo = np.repeat(P[I - 1][:, None], len(fr), axis=1).reshape(-1, P.shape[1])
                hi = np.repeat(P[I + 1][:, None], len(fr), axis=1).reshape(-1, P.shape[1])
                Qf, rf = Q.reshape(-1, P.shape[1]), rQ.ravel()
                ok = (
                    (rf >= 0)
                    & (_displacement(lo, Qf, dim, rho) <= rf + np.repeat(r[I - 1], len(fr)))
                    & (_displacement(Qf, hi, dim, rho) <= rf + np.repeat(r[I + 1], len(fr)))
                ).reshape(len(I), len(fr))
                has = ok.any(axis=1)
                first = np.argmax(ok, axis=1)
                m = I[has]
                P[m] = Q[has, first[has]]
                r[m] = rQ[has, first[has]]
                trusted[m - 1] = trusted[m] = False
                stale[I[~has]] = True
                stale[m] = False
                stale[m - 1] = stale[m + 1] = False
                moved_any |= bool(has.any())
        # Drop nodes whose neighbours' bubbles overlap (every other one, so no two neighbours
        # go at once).
        for parity in (1, 2):
            I = np.arange(parity, len(P) - 1, 2)
            if not len(I):
                continue
            drop = _displacement(P[I - 1], P[I + 1], dim, rho) <= r[I - 1] + r[I + 1]
            if drop.any():
                k = I[drop]
                keep = np.ones(len(P), bool)
                keep[k] = False
                tr = trusted.copy()
                tr[k - 1] = False  # the merged segment is certified, not the input's
                stale[k - 1] = stale[k + 1] = False
                P, r, stale = P[keep], r[keep], stale[keep]
                trusted = np.delete(tr, k)
        new = float(np.sum(np.linalg.norm(np.diff(P[:, :dim], axis=0), axis=1)))
        gain = (length - new) / max(length, 1e-300)
        length = new
        if not moved_any or gain < _MIN_GAIN:
            break
    return P, {"iterations": iterations, "evaluations": clr.evaluations, "nodes": len(P)}
