"""Escalation stage: straight bridges through narrow passages the roadmap does not enter.

Where obstacles overlap, the paper merges their cells, so a hole through a cluster (a tunnel in
a wall of blocks, a window) has no Voronoi edge; and where a passage is barely wider than the
robot's cross-section, only one attitude and a centred position fit, which neither the roadmap's
orientation rule nor uniform sampling finds. This stage looks for such passages between pairs of
obstacles and crosses each with a straight move at a fixed attitude:

1. *Gaps.* Pairs of obstacles closer than the body's circumradius doubled but farther apart than
   its shortest axis doubled (pairwise exact distances), tightest first. The gap's normal ``n``
   is the closest points' direction.
2. *Centre.* In the plane through the closest points' midpoint normal to ``n``, the point that
   lies *between* the two (its distances to them sum to at most 1.05 times their distance) with
   the largest point clearance: a coarse-to-fine grid search (batched exact point distances).
3. *Direction.* Of directions ``u`` normal to ``n``, the one along which the point keeps a
   clearance above the shortest semi-axis until it reaches open space (clearance above the
   circumradius) on both sides, over the shortest distance.
4. *Attitude.* The long axis along ``u``, the shortest along ``n`` or along ``u x n``; the body is
   centred in the plane normal to ``u`` by a grid search on its certified clearance bound
   (:func:`retrieval.planning._cspace.lower_bound_clearance`, informative inside obstacles too).
5. *Crossing.* The body marches along ``+-u`` at that attitude until its clearance exceeds the
   circumradius (it can turn in place there), or to the widest pose of the march when passages
   in series leave no room to turn; every step is certified by the bound (the sum of the two
   ends' clearances exceeds the step), and both ends are exits of the bridge.

Bridges are then chained with the roadmap itself: sub-queries (roadmap only, no escalation)
from the start to a bridge's exit, between bridges and to the goal, breadth-first over the
exits, nearest first. The joined path is validated by :func:`retrieval.validation.check_path`
like every other stage's. The stage is a heuristic for the gaps it finds: a failure hands over
to the complete stages and claims nothing.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.geometry import SQArray, pairwise_distances, point_pair_distances
from retrieval.planning._cspace import lower_bound_clearance

__all__ = ["find_bridges", "chain_bridges"]

_MAX_PAIRS = 10  # gaps examined, tightest first
_MAX_BRIDGES = 6
_BETWEEN = 1.05  # a centre lies between the pair: its distances sum to <= this x their distance
_N_DIRS = 8  # passage directions tried in the plane normal to the gap (3D)
_GRID = 7  # points per axis of each centring grid
_ROUNDS = 3  # body-centring rounds (the grid shrinks by _GRID / 2 each round)


def _point_distances(S, P, cap=np.inf):
    """Distance from each point to each obstacle, shape (n, m): exact where it can be the
    point's minimum below ``cap``, a lower bound (centre distance minus bounding radius)
    elsewhere."""
    gap = np.linalg.norm(P[:, None] - S.center[None], axis=-1)
    lb = gap - np.linalg.norm(S.axes, axis=1)[None]
    # The centre lies inside its obstacle: the centre distance bounds the distance above.
    need = lb <= np.minimum(gap.min(axis=1, keepdims=True), cap)
    out = np.maximum(lb, 0.0)
    ip, io = np.nonzero(need)
    if len(ip):
        out[ip, io] = point_pair_distances(S.take(io), P[ip])
    return out


def _walls(scn, P):
    return np.minimum((P - scn.lower).min(axis=1), (scn.upper - P).min(axis=1))


def _plane_basis(n):
    """Two unit vectors spanning the plane normal to ``n`` (3D) or the one normal (2D)."""
    if len(n) == 2:
        return np.array([[-n[1], n[0]]])
    a = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    return np.array([e1, np.cross(n, e1)])


def _grid_offsets(E, half):
    t = np.linspace(-half, half, _GRID)
    if len(E) == 1:
        return t[:, None] * E[0]
    A, B = np.meshgrid(t, t, indexing="ij")
    return A.ravel()[:, None] * E[0] + B.ravel()[:, None] * E[1]


def _centre(scn, S, m, n, ia, ib, d_ab, reach):
    """The point between obstacles ``ia`` and ``ib`` with the largest point clearance, near
    ``m`` in the plane normal to ``n``; ``(point, clearance)`` or None. Two rounds: the point
    only has to be inside the passage (the body is centred later)."""
    E = _plane_basis(n)
    best, best_c, half = m, -np.inf, reach
    for _ in range(2):
        P = best + _grid_offsets(E, half)
        n_p = len(P)
        dab = point_pair_distances(S.take(np.repeat([ia, ib], n_p)), np.vstack([P, P]))
        between = dab[:n_p] + dab[n_p:] <= _BETWEEN * d_ab + 1e-12
        c = np.minimum(_point_distances(S, P).min(axis=1), _walls(scn, P))
        c = np.where(between, c, -np.inf)
        k = int(np.argmax(c))
        if c[k] > best_c:
            best, best_c = P[k], float(c[k])
        half *= 2.0 / _GRID
    return None if not np.isfinite(best_c) else (best, best_c)


def _direction(scn, near, p, n, r_min, rb):
    """The passage direction through ``p`` normal to ``n`` and its half-lengths ``(u, t-, t+)``:
    along ``u`` the point clearance stays above ``r_min`` until it exceeds ``rb`` on both sides."""
    dim = scn.dim
    E = _plane_basis(n)
    if dim == 2:
        U = E
    else:
        phi = np.arange(_N_DIRS) * (np.pi / _N_DIRS)  # u and -u are the same line
        U = np.cos(phi)[:, None] * E[0] + np.sin(phi)[:, None] * E[1]
    step = r_min
    T = np.arange(1, int(np.ceil(4.0 * rb / step)) + 1) * step
    # Every direction and side in one batch: rows (direction, side, step).
    sides = np.concatenate([U, -U])
    P = (p + T[None, :, None] * sides[:, None, :]).reshape(-1, dim)
    c = np.minimum(near(P), _walls(scn, P)).reshape(len(sides), len(T))
    opened = c > rb
    first = np.where(opened.any(axis=1), np.argmax(opened, axis=1), len(T))
    blocked = np.any((c <= r_min) & (np.arange(len(T))[None] < first[:, None]), axis=1)
    ok = (first < len(T)) & ~blocked
    length = np.where(ok, T[np.minimum(first, len(T) - 1)], np.inf)
    both = ok[: len(U)] & ok[len(U) :]
    if not both.any():
        return None
    tot = np.where(both, length[: len(U)] + length[len(U) :], np.inf)
    i = int(np.argmin(tot))
    return U[i], float(length[len(U) + i]), float(length[i])


def _attitudes(u, n, dim, axes):
    """Rotations putting the body's long axis along ``u`` (its shortest along ``n`` or along
    ``u x n`` in 3D); pose-row orientation parts. ``axes``: the body's semi-axes."""
    if dim == 2:
        th = float(np.arctan2(u[1], u[0])) - (np.pi / 2 if axes[1] > axes[0] else 0.0)
        return [np.array([th])]
    w = np.cross(u, n)
    out = []
    for short in (n, w):
        mid = np.cross(short, u)
        cols = [None, None, None]
        order = np.argsort(-np.asarray(axes), kind="stable")  # longest body axis first
        cols[order[0]], cols[order[1]], cols[order[2]] = u, mid, short
        R = np.column_stack(cols)
        if np.linalg.det(R) < 0:
            R[:, order[1]] *= -1.0
        out.append(Rotation.from_matrix(R).as_quat())
    return out


def _centre_body(scn, p, rot, u, n, r_min, rb):
    """The body position near ``p`` in the plane normal to ``u`` with the largest certified
    clearance bound: a fine line search across the gap (along ``u x n`` in 3D, where the
    centre of the point robot may sit off the body's free band), then a small grid search;
    ``(pose row, bound)``."""
    dim = scn.dim
    E = _plane_basis(u)
    if dim == 3:
        w = np.cross(u, n)
        t = np.arange(-rb, rb + 1e-12, 0.25 * r_min)
        rows = np.column_stack([p + t[:, None] * w, np.tile(rot, (len(t), 1))])
    else:
        rows = np.concatenate([p, rot])[None]
    g = lower_bound_clearance(scn, rows, n_dirs=16, refine=False)
    k = int(np.argmax(g))
    best, best_g = rows[k], float(g[k])
    half = 0.5 * r_min
    for _ in range(_ROUNDS - 1):
        P = best[:dim] + _grid_offsets(E, half)
        rows = np.column_stack([P, np.tile(rot, (len(P), 1))])
        g = lower_bound_clearance(scn, rows, n_dirs=16, refine=False)
        k = int(np.argmax(g))
        if g[k] > best_g:
            best, best_g = rows[k], float(g[k])
        half *= 2.0 / _GRID
    return best, best_g


def _cross(scn, pose, g_centre, u, r_min, rb, margin):
    """March the body along ``+-u`` out of the gap; the certified bridge rows (exit, centre,
    exit) or None. An exit is the first pose where the body can turn in place (clearance above
    the circumradius) or, before that, the widest pose of the march if it has room around its
    shortest axis (two passages in series may leave no room to turn between them)."""
    dim = scn.dim
    # Steps short enough for the centre's own clearance to certify them (the clearance along a
    # straight passage changes little).
    step = max(min(0.5 * r_min, 0.9 * (g_centre - margin)), r_min / 64.0)
    T = np.arange(0, int(np.ceil(6.0 * rb / step)) + 1) * step
    exits = []
    for sgn in (1.0, -1.0):
        rows = np.tile(pose, (len(T), 1))
        rows[:, :dim] += sgn * T[:, None] * u
        # The coarse bound first; the refined (tighter) one only where the coarse one does not
        # certify a step.
        g = lower_bound_clearance(scn, rows, n_dirs=16, refine=False)
        weak = np.zeros(len(T), bool)
        low = (g[1:] + g[:-1] <= step + 2.0 * margin) | (g[1:] <= margin)
        weak[1:] |= low
        weak[:-1] |= low
        weak[0] |= g[0] <= margin
        if weak.any():
            g[weak] = np.maximum(g[weak], lower_bound_clearance(scn, rows[weak]))
        # Up to the first pose that is not certified free (a certified step needs both ends'
        # clearances to sum above it), or the end of the march.
        bad = (g[1:] + g[:-1] <= step + 2.0 * margin) | (g[1:] <= margin)
        reach = int(np.argmax(bad)) if bad.any() else len(T) - 1
        if g[0] <= margin or reach == 0:
            return None
        free = np.flatnonzero(g[: reach + 1] > rb + margin)
        k = int(free[0]) if len(free) else int(np.argmax(g[: reach + 1]))
        if k == 0 or g[k] <= r_min + margin:
            return None
        exits.append(rows[k])
    return np.array([exits[1], pose, exits[0]])


def find_bridges(scenario, margin=0.0, deadline=None):
    """Certified straight crossings of the tightest gaps (module docstring).

    Returns
    -------
    list of ndarray, shape (3, 3) or (3, 7)
        Each bridge's rows: one exit, the centre pose, the other exit.
    """
    scn = scenario
    if len(scn.obstacles) < 2:
        return []
    dim = scn.dim
    rob = scn.robot
    axes = np.asarray(rob.axes, float)
    r_min, rb = float(axes.min()), float(rob.bounding_radius)
    pairs, res = pairwise_distances(scn.obstacles, max_distance=2.0 * rb)
    d = res.distance
    ok = (~res.overlap) & (d > 2.0 * r_min) & (d < 2.0 * rb)
    order = np.flatnonzero(ok)[np.argsort(d[ok], kind="stable")][:_MAX_PAIRS]
    S = SQArray.from_shapes(scn.obstacles)

    def point_distance(P):
        # Exact: a tunnel may leave the point robot a few centimetres (an estimate from
        # boundary samples errs by as much).
        return _point_distances(S, P, cap=2.0 * rb).min(axis=1)

    out = []
    for i in order:
        if deadline is not None and time.perf_counter() > deadline:
            break
        ia, ib = (int(v) for v in pairs[i])
        n = res.normal[i] / np.linalg.norm(res.normal[i])
        c = _centre(scn, S, res.midpoint[i], n, ia, ib, float(d[i]), rb + float(d[i]))
        if c is None or c[1] <= r_min + margin:
            continue
        found = _direction(scn, point_distance, c[0], n, r_min, rb)
        if found is None:
            continue
        u = found[0]
        best = None
        for rot in _attitudes(u, n, dim, axes):
            pose, g = _centre_body(scn, c[0], rot, u, n, r_min, rb)
            if g > margin and (best is None or g > best[1]):
                best = (pose, g)
        if best is None:
            continue
        rows = _cross(scn, best[0], best[1], u, r_min, rb, margin)
        if rows is None:
            continue
        if any(np.linalg.norm(rows[1, :dim] - b[1, :dim]) < rb for b in out):  # same passage
            continue
        out.append(rows)
        if len(out) >= _MAX_BRIDGES:
            break
    return out


def chain_bridges(query_fn, start, goal, bridges, dim, deadline=None, components=None):
    """Join start, bridges and goal with sub-queries; the joined pose rows or None.

    Parameters
    ----------
    query_fn : callable
        ``query_fn(a, b) -> poses or None``: a path between two pose rows (``b`` may be the
        scenario's goal row, of length ``dim`` for a free goal orientation).
    bridges : list of ndarray, shape (3, k)
    components : callable, optional
        ``components(positions) -> list of sets``: the roadmap components each position links
        to; a sub-query is tried only between positions sharing one.
    """
    # Nodes: 0 = start; bridge j is entered at exit 1 + 2j (rows in order) or 2 + 2j (rows
    # reversed). Breadth-first from the start: at each node the goal first, then the other
    # bridges' entries nearest first. A leg may arrive at a body-equivalent attitude (a goal
    # orientation is met up to the body's symmetry): the bridge is then crossed at that one.
    start = np.asarray(start, float)
    entries = [start]
    for b in bridges:
        entries += [b[0], b[2]]
    crossing = {0: start[None]}  # rows from arrival at a node to its far exit
    parent, legs = {0: None}, {}
    if components is not None:
        comps = components(np.array([e[:dim] for e in entries] + [np.asarray(goal)[:dim]]))
    else:
        comps = [frozenset([0])] * (len(entries) + 1)

    def far(a):  # the entry index of where node a is left
        return 0 if a == 0 else (a + 1 if (a - 1) % 2 == 0 else a - 1)

    frontier = [0]
    while frontier:
        nxt = []
        for a in frontier:
            if deadline is not None and time.perf_counter() > deadline:
                return None
            here, at = crossing[a][-1], comps[far(a)]
            path = query_fn(here, goal) if at & comps[-1] else None
            if path is not None:
                return _join(parent, legs, crossing, a, path)
            cand = [
                e
                for e in range(1, len(entries))
                if e not in parent and (a == 0 or (e - 1) // 2 != (a - 1) // 2) and at & comps[e]
            ]
            cand.sort(key=lambda e: float(np.linalg.norm(entries[e][:dim] - here[:dim])))
            for e in cand:
                if deadline is not None and time.perf_counter() > deadline:
                    return None
                leg = query_fn(here, entries[e])
                if leg is None:
                    continue
                b = bridges[(e - 1) // 2]
                rows = (b if (e - 1) % 2 == 0 else b[::-1]).copy()
                rows[:, dim:] = leg[-1, dim:]
                parent[e], legs[e], crossing[e] = a, leg, rows
                nxt.append(e)
        frontier = nxt
    return None


def _join(parent, legs, crossing, last, tail):
    seq = []
    e = last
    while e != 0:
        seq.append(e)
        e = parent[e]
    rows = []
    for e in reversed(seq):
        rows.append(legs[e] if not rows else legs[e][1:])
        rows.append(crossing[e][1:])  # the centre and the far exit
    rows.append(tail[1:] if rows else tail)
    return np.vstack(rows)
