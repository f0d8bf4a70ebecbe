"""Growth, clustering (Alg. 1) and Voronoi cells (Alg. 2, ``eq:HP``, ``eq:V_i``).

Growth keeps the grown obstacles as ``(core, radius)`` pairs: with the exact offset the cores are
the original obstacles and the radius the robot's shortest semi-axis (plus margin), so distances
between grown obstacles are core distances minus both radii and their closest points are the core
ones pushed out along the common normal (``retrieval.geometry.Offset`` semantics). With the
paper's rule (``a + r``) the cores are the enlarged SQs (``a + r + margin``), radius 0.

Cells: ``cluster_cells="cluster"`` is the paper's construction (one cell per cluster, bounded by
the bisectors of the closest member pairs of every other cluster). ``"obstacle"`` (default) gives
every grown obstacle its own cell, also inside a cluster; Voronoi edges that run inside merged
regions are later removed by their clearance, which is what lets a start inside a U-shaped
cluster escape (the paper's cells of a merged, non-convex region cannot contain such edges).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations

import networkx as nx
import numpy as np
from scipy.optimize import linprog
from scipy.spatial import Delaunay, HalfspaceIntersection, QhullError, cKDTree

from retrieval.geometry import SQArray, pairwise_distances

__all__ = ["Hyperplane", "Cell", "VoronoiDiagram", "grow_obstacles", "cluster", "voronoi_cells"]


@dataclass(frozen=True)
class Hyperplane:
    """Bisector ``normal . x = offset`` between groups ``i`` and ``j`` (``eq:HP``).

    ``normal`` points from ``i`` to ``j``; ``point_i`` / ``point_j`` are the closest points of the
    grown obstacles ``obstacle_i`` / ``obstacle_j``; ``gap`` their distance (<= 0: overlapping).
    """

    i: int
    j: int
    obstacle_i: int
    obstacle_j: int
    normal: np.ndarray
    offset: float
    point_i: np.ndarray
    point_j: np.ndarray
    gap: float


@dataclass(frozen=True)
class Cell:
    """A convex cell: vertices and the halfspaces ``A x + b <= 0`` bounding it.

    ``faces`` lists, per bounding halfspace that carries a facet, the vertex ring (2D: the two
    end points) as indices into ``vertices``; ``face_planes`` the hyperplane index of each face
    (-1 - k for the workspace box face k).
    """

    group: int
    vertices: np.ndarray
    halfspaces: np.ndarray
    faces: list
    face_planes: list


@dataclass(frozen=True)
class VoronoiDiagram:
    """Everything the planner built, for plotting and inspection."""

    dim: int
    growth: str
    radius: float
    grown: tuple
    clusters: list
    hyperplanes: list
    cells: list
    graph: object = None
    raw_path: np.ndarray | None = None
    h: float = 0.0
    meta: dict = field(default_factory=dict)


def grow_obstacles(obstacles, r, margin, method):
    """Grown obstacles as ``(cores, radius)``; see the module docstring."""
    if method == "exact":
        return tuple(obstacles), float(r + margin)
    return tuple(o.grown(r + margin) for o in obstacles), 0.0


def _support_bracket(S, pairs, iters=16):
    """Cheap closest-point estimates for all pairs by alternating support points.

    With ``u`` the current direction from A to B, ``p_a = s_A(u)`` and ``p_b = s_B(-u)``:
    ``u . (p_b - p_a)`` is a certified lower bound on the distance (a separating slab) and
    ``|p_b - p_a|`` an upper bound (two boundary points). Iterating ``u <- p_b - p_a`` tightens
    both for separated pairs; the best lower-bound direction is kept.
    """
    ia, ib = pairs[:, 0], pairs[:, 1]
    A, B = S.take(ia), S.take(ib)
    u = B.center - A.center
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-300)
    m = len(pairs)
    lb = np.full(m, -np.inf)
    ub = np.full(m, np.inf)
    best_u = u.copy()
    best_pa = A.center.copy()
    best_pb = B.center.copy()
    for _ in range(iters):
        pa = A.support(u)
        pb = B.support(-u)
        v = pb - pa
        low = np.einsum("nd,nd->n", u, v)
        up = np.linalg.norm(v, axis=1)
        better = low > lb
        lb = np.where(better, low, lb)
        best_u[better], best_pa[better], best_pb[better] = u[better], pa[better], pb[better]
        ub = np.minimum(ub, up)
        nv = np.maximum(up[:, None], 1e-300)
        # Halfway between the old and the new direction damps the two-cycle of flat faces.
        u = u + v / nv
        u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-300)
    return lb, ub, best_u, best_pa, best_pb


def _pair_results(cores, radius, pairs=None):
    """Per pair of grown obstacles: gap, unit normal (A -> B), closest points on the grown sets.

    Near pairs get the certified GJK distance; far pairs (which cannot overlap) the cheaper
    support-iteration estimate.
    """
    S = SQArray.from_shapes(list(cores))
    n = len(cores)
    if pairs is None:
        pairs = np.array(list(combinations(range(n), 2)), dtype=int).reshape(-1, 2)
    # Far pairs (bounding spheres apart by more than 2 r plus the larger radius) cannot overlap
    # and only shape a bisector far from both: a few support iterations suffice for them.
    rad = np.array([c.bounding_radius for c in cores]) + radius
    cgap = np.linalg.norm(S.center[pairs[:, 0]] - S.center[pairs[:, 1]], axis=1)
    cgap -= rad[pairs[:, 0]] + rad[pairs[:, 1]]
    exact = cgap <= np.maximum(rad[pairs[:, 0]], rad[pairs[:, 1]])
    d = S.dim
    lb = np.zeros(len(pairs))
    nrm = np.zeros((len(pairs), d))
    pa0 = np.zeros((len(pairs), d))
    pb0 = np.zeros((len(pairs), d))
    if (~exact).any():
        lb[~exact], _, nrm[~exact], pa0[~exact], pb0[~exact] = _support_bracket(
            S, pairs[~exact], iters=4
        )
    dist = np.maximum(lb, 0.0)
    overlap = np.zeros(len(pairs), bool)
    pa, pb = pa0.copy(), pb0.copy()
    if exact.any():
        _, res = pairwise_distances(S, pairs=pairs[exact], tol=1e-6)
        dist[exact] = res.distance
        overlap[exact] = res.overlap
        nrm[exact], pa[exact], pb[exact] = res.normal, res.points_a, res.points_b
    gap = dist - 2.0 * radius
    c = S.center
    bad = overlap | (dist <= 1e-12)
    pa = pa + radius * nrm
    pb = pb - radius * nrm
    if bad.any():
        # Overlapping cores: GJK's normal is not a separating direction; use centre to centre.
        dc = c[pairs[bad, 1]] - c[pairs[bad, 0]]
        nrm[bad] = dc / np.maximum(np.linalg.norm(dc, axis=1, keepdims=True), 1e-300)
        pa[bad] = pb[bad] = 0.5 * (c[pairs[bad, 0]] + c[pairs[bad, 1]])
        gap[bad] = -2.0 * radius - 1.0
    return pairs, gap, nrm, pa, pb


ALL_PAIRS_UP_TO = 64  # obstacles; above this, only candidate pairs get bisectors


def candidate_pairs(cores, radius):
    """Obstacle pairs whose bisector can bound a cell, and every pair that can overlap.

    Up to ``ALL_PAIRS_UP_TO`` obstacles: all pairs (exactly the paper's construction). Above,
    the quadratic number of pairs is the whole cost (time and memory) of a large scene, and a
    far pair's bisector is almost always cut away by nearer ones: the candidates are the
    Delaunay neighbours of the obstacle centres plus all pairs whose grown bounding spheres
    meet (so the overlap relation of Alg. 1 stays exact). A bisector left out can only make a
    cell larger than its exact Voronoi cell; every roadmap edge is still clearance-checked
    against every obstacle, so no path becomes unsafe, only the roadmap coarser.
    """

    n = len(cores)
    if n <= ALL_PAIRS_UP_TO:
        return np.array(list(combinations(range(n), 2)), dtype=int).reshape(-1, 2)
    centres = np.array([c.position for c in cores])
    rad = np.array([c.bounding_radius for c in cores]) + radius
    found = set()
    try:
        tri = Delaunay(centres)
        for simplex in tri.simplices:
            found.update(combinations(sorted(simplex.tolist()), 2))
    except QhullError:
        found.update(combinations(range(n), 2))
    tree = cKDTree(centres)
    for i, j in tree.query_pairs(2.0 * float(rad.max())):
        if np.linalg.norm(centres[i] - centres[j]) <= rad[i] + rad[j]:
            found.add((min(i, j), max(i, j)))
    return np.array(sorted(found), dtype=int).reshape(-1, 2)


def cluster(cores, radius):
    """Alg. 1 as connected components of the overlap relation of the grown obstacles.

    Returns
    -------
    clusters : list of list of int
    pair_data : tuple
        ``(pairs, gap, normal, point_a, point_b)`` for every obstacle pair (reused by the cells).
    """
    n = len(cores)
    if n < 2:
        return [[i] for i in range(n)], None
    data = _pair_results(cores, radius, candidate_pairs(cores, radius))
    pairs, gap = data[0], data[1]
    g = nx.Graph()
    g.add_nodes_from(range(n))
    g.add_edges_from(pairs[gap <= 0.0].tolist())
    comps = sorted(sorted(c) for c in nx.connected_components(g))
    return comps, data


def _hyperplanes(groups, pair_data, n_obs):
    """One bisector per pair of groups, from their closest member pair."""
    pairs, gap, nrm, pa, pb = pair_data
    group_of = np.empty(n_obs, int)
    for k, g in enumerate(groups):
        group_of[g] = k
    gi, gj = group_of[pairs[:, 0]], group_of[pairs[:, 1]]
    planes = []
    # Per group pair the member pair of least gap (the first such pair on ties), in group
    # pair order.
    sel = np.flatnonzero(gi != gj)
    ka, kb = np.minimum(gi[sel], gj[sel]), np.maximum(gi[sel], gj[sel])
    order = np.lexsort((sel, gap[sel], kb, ka))
    head = np.r_[True, (np.diff(ka[order]) != 0) | (np.diff(kb[order]) != 0)] if sel.size else []
    first = order[head]
    for a, b, p in zip(ka[first], kb[first], sel[first], strict=True):
        oa, ob = pairs[p]
        n, pi, pj = nrm[p], pa[p], pb[p]
        if group_of[oa] != a:  # orient from group a to group b
            oa, ob, n, pi, pj = ob, oa, -n, pj, pi
        mid = 0.5 * (pi + pj)
        planes.append(Hyperplane(a, b, int(oa), int(ob), n, float(n @ mid), pi, pj, float(gap[p])))
    return planes


def _interior_point(A, b):
    """Chebyshev centre of ``A x + b <= 0`` (None when empty or flat)."""
    norm = np.linalg.norm(A, axis=1)
    d = A.shape[1]
    res = linprog(
        np.r_[np.zeros(d), -1.0],
        A_ub=np.column_stack([A, norm]),
        b_ub=-b,
        bounds=[(None, None)] * d + [(0, None)],
        method="highs",
    )
    if res.status != 0 or res.x[-1] <= 1e-12:
        return None
    return res.x[:d]


def _ring(points, normal=None):
    """Indices ordering points around their centroid (2D, or in the plane of ``normal``)."""
    # The same arithmetic as mean / linalg.norm (same bits), without their per-call overhead.
    c = np.add.reduce(points, axis=0) / len(points)
    v = points - c
    if normal is None:
        ang = np.arctan2(v[:, 1], v[:, 0])
    else:
        sq = v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2]
        e1 = v[np.argmax(np.sqrt(sq))]
        e1 = e1 / max(np.sqrt(e1.dot(e1)), 1e-300)
        # np.cross's own formula, without its per-call overhead (the same bits).
        e2 = np.array(
            [
                normal[1] * e1[2] - normal[2] * e1[1],
                normal[2] * e1[0] - normal[0] * e1[2],
                normal[0] * e1[1] - normal[1] * e1[0],
            ]
        )
        ang = np.arctan2(v @ e2, v @ e1)
    return np.argsort(ang)


def _plane_arrays(planes, d):
    """Stacked ``(i, j, normal, offset)`` of all hyperplanes, for vectorized cell assembly."""
    if not planes:
        return np.zeros(0, int), np.zeros(0, int), np.zeros((0, d)), np.zeros(0)
    return (
        np.array([hp.i for hp in planes]),
        np.array([hp.j for hp in planes]),
        np.array([hp.normal for hp in planes]),
        np.array([hp.offset for hp in planes]),
    )


def _cell(group, seed, plane_arrays, lower, upper):
    d = len(lower)
    eye = np.eye(d)
    box = np.empty((2 * d, d + 1))
    box[0::2, :d], box[0::2, d] = eye, -np.asarray(upper, float)
    box[1::2, :d], box[1::2, d] = -eye, np.asarray(lower, float)
    box_tags = [t for k in range(d) for t in (-1 - 2 * k, -2 - 2 * k)]
    pi, pj, pn, po = plane_arrays
    as_i = np.flatnonzero(pi == group)
    as_j = np.flatnonzero((pj == group) & (pj >= 0) & (pi != group))
    idx = np.r_[as_i, as_j]
    rows_n = np.vstack([pn[as_i], -pn[as_j]])
    rows_o = np.r_[-po[as_i], po[as_j]]
    order = np.argsort(idx, kind="stable")  # keep the planes' own order, as tags refer to it
    H = np.vstack([box, np.column_stack([rows_n[order], rows_o[order]])])
    tags = box_tags + idx[order].tolist()
    A, b = H[:, :d], H[:, d]
    x0 = seed if seed is not None and np.all(A @ seed + b < -1e-9 * np.abs(b).max()) else None
    if x0 is None:
        x0 = _interior_point(A, b)
        if x0 is None:
            return None
    try:
        hs = HalfspaceIntersection(H, x0)
    except Exception:  # noqa: BLE001 - qhull degeneracy: this cell contributes nothing
        return None
    V = hs.intersections
    scale = float(np.linalg.norm(upper - lower))
    tol = 1e-9 * scale
    act = np.abs(A @ V.T + b[:, None]) <= tol * 10  # (halfspaces, vertices)
    faces, face_planes = [], []
    for f in np.flatnonzero(act.sum(axis=1) >= d).tolist():
        vid = np.nonzero(act[f])[0]
        if d == 2:
            if len(vid) > 2:
                t = V[vid] @ np.array([-A[f, 1], A[f, 0]])
                vid = vid[[np.argmin(t), np.argmax(t)]]
            ring = vid
        else:
            if len(vid) < 3:
                continue
            ring = vid[_ring(V[vid], A[f])]
        faces.append(ring)
        face_planes.append(tags[f])
    return Cell(group, V, H, faces, face_planes)


def _wall_planes(groups, cores, radius, lower, upper, wall_radius):
    """Bisectors between each group and each workspace wall (beyond the paper).

    The walls are sites too: without them no roadmap edge runs between an obstacle and the
    wall, a common passage on a shelf. The equidistant set of a convex set and a plane is
    curved; its linear stand-in is the plane parallel to the wall half-way between the grown
    obstacle's extreme point and the grown wall (the wall moved in by ``wall_radius``: the
    robot centre keeps that far from it), i.e. in the middle of the free band.
    """
    d = len(lower)
    planes = []
    # Support of every core in the 2 d axis directions (+e0, -e0, +e1, ...), one call each:
    # products with unit axis vectors are exact, so batching changes no bit.
    dirs = np.repeat(np.eye(d), 2, axis=0) * np.tile([1.0, -1.0], d)[:, None]
    sup = {}
    for members in groups:
        for i in members:
            if i not in sup:
                sup[i] = cores[i].support(dirs)
    units = [(k, side, s * np.eye(d)[k]) for k in range(d) for side, s in enumerate((1.0, -1.0))]
    for g, members in enumerate(groups):
        hg = np.stack([sup[i][0] for i in members])
        best = np.argmax(hg, axis=0)  # per direction the first member reaching farthest
        for row, (k, side, u) in enumerate(units):
            m = int(best[row])
            sgn, wall = (1.0, upper[k]) if side == 0 else (-1.0, lower[k])
            ext = hg[m, row] + radius
            grown_wall = sgn * wall - wall_radius
            if ext >= grown_wall:
                continue
            off = 0.5 * (ext + grown_wall)
            pt = sup[members[m]][1][row] + radius * u
            wp = pt.copy()
            wp[k] = wall
            wid = -1 - (2 * k + side)
            planes.append(
                Hyperplane(
                    g, wid, members[m], wid, u.copy(), float(off), pt, wp, float(grown_wall - ext)
                )
            )
    return planes


def voronoi_cells(cores, radius, clusters, pair_data, lower, upper, mode, wall_radius=None):
    """Alg. 2: hyperplanes between groups and the cells ``V_i = W cap HP_ij``.

    Parameters
    ----------
    mode : {"obstacle", "cluster"}
        Group per obstacle (default) or per cluster (the paper).

    Returns
    -------
    groups : list of list of int
    planes : list of Hyperplane
    cells : list of Cell
    """
    n = len(cores)
    groups = [[i] for i in range(n)] if mode == "obstacle" else [list(c) for c in clusters]
    if n == 0:
        return groups, [], []
    if n == 1:
        pair_data = (np.zeros((0, 2), int), np.zeros(0), *(np.zeros((0, len(lower))),) * 3)
    planes = _hyperplanes(groups, pair_data, n)
    wr = radius if wall_radius is None else wall_radius
    planes += _wall_planes(groups, cores, radius, lower, upper, wr)
    cells = []
    arrays = _plane_arrays(planes, len(lower))
    # Clip the cells to the box the robot centre may occupy (the workspace moved in by the wall
    # radius, 5 % more so its edges keep a positive clearance): clipped to the workspace
    # itself, cells of obstacles that span the box (pillars floor to ceiling) only had vertices
    # on the walls, where nothing fits, and every roadmap edge was pruned.
    lower = np.asarray(lower, float)
    upper = np.asarray(upper, float)
    inset = 1.05 * wr
    if np.all(upper - lower > 2.0 * inset):
        lower, upper = lower + inset, upper - inset
    for g, members in enumerate(groups):
        seed = np.mean([cores[i].position for i in members], axis=0)
        seed = np.clip(seed, lower, upper)
        c = _cell(g, seed, arrays, lower, upper)
        if c is not None:
            cells.append(c)
    return groups, planes, cells
