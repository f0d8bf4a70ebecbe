"""Roadmap graph from the Voronoi cells (pipeline step 5) and its queries (steps 6, 7).

Nodes are cell vertices merged within ``1e-7`` of the workspace diagonal; edges are cell edges
(2D) or polyhedron edges (3D), weighted by length, split where another cell's vertex lies on
them (within ``1e-6`` of the diagonal). In 3D every facet also gets a node at its
centroid joined to its vertices, because a gap between two obstacles that span the workspace
is crossed through the *interior* of their bisecting facet, not along its edges.

Holes between cells (``eq`` after Alg. 2) are bridged by joining nodes closer than
``h = H_FRACTION * diagonal`` of the workspace, plus each node's ``K_JOIN`` nearest nodes
within ``4 h``; joins are checked like every other edge. Every edge carries its clearance, the
minimum over samples (spacing <= ``r_min / 2``) of the distance to the grown obstacles and the
walls; edges with clearance <= 0 (the shortest robot axis does not fit) are removed from the
search graph but kept in the full graph for failure diagnosis.
"""

from __future__ import annotations

import networkx as nx
import numpy as np
from scipy.spatial import cKDTree

__all__ = ["H_FRACTION", "K_JOIN", "build_graph", "segment_clearance", "sample_segments"]

H_FRACTION = 0.02
K_JOIN = 3


def sample_segments(a, b, step):
    """Sample points on segments ``a[i] -> b[i]`` at spacing <= step.

    Returns
    -------
    points : ndarray, shape (total, d)
    starts : ndarray, shape (n_segments,)
        Index of each segment's first sample (for ``np.minimum.reduceat``).
    """
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    L = np.linalg.norm(b - a, axis=1)
    k = np.maximum(1, np.ceil(L / step).astype(int)) + 1
    seg = np.repeat(np.arange(len(a)), k)
    starts = np.cumsum(k) - k
    t = (np.arange(k.sum()) - np.repeat(starts, k)) / np.repeat(k - 1, k)
    return a[seg] + t[:, None] * (b - a)[seg], starts


def _sampled_clearance(field, a, b, step, walls):
    pts, starts = sample_segments(a, b, step)
    c, near = field.point_clearance(pts, walls=walls)
    mins = np.minimum.reduceat(c, starts)
    # argmin per segment: first index where the segment's samples reach their minimum
    seg = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(c)]))
    hit = np.nonzero(c == mins[seg])[0]
    first = hit[np.r_[True, np.diff(seg[hit]) > 0]]
    return mins, pts[first], near[first]


def segment_clearance(field, a, b, step, walls=True, coarse=8):
    """Minimum point clearance along each segment, its argmin point and nearest obstacle.

    Two levels: samples ``coarse * step`` apart first; the clearance is 1-Lipschitz along a
    segment, so only segments whose coarse minimum is within ``coarse * step`` (plus the robot
    radius) of zero can hide a blocking spot and are resampled at ``step``.
    """
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    if len(a) == 0:
        d = a.shape[1]
        return np.zeros(0), np.zeros((0, d)), np.zeros(0, int)
    big = coarse * step
    mins, where, near = _sampled_clearance(field, a, b, big, walls)
    L = np.linalg.norm(b - a, axis=1)
    redo = (L > step) & (mins - 0.5 * big <= field.wall_radius)
    if redo.any():
        m2, w2, n2 = _sampled_clearance(field, a[redo], b[redo], step, walls)
        mins[redo], where[redo], near[redo] = m2, w2, n2
    return mins, where, near


def _merge(vertices, tol):
    tree = cKDTree(vertices)
    pairs = tree.query_pairs(tol, output_type="ndarray")
    g = nx.Graph()
    g.add_nodes_from(range(len(vertices)))
    g.add_edges_from(pairs.tolist())
    label = np.empty(len(vertices), int)
    reps = []
    for k, comp in enumerate(nx.connected_components(g)):
        comp = list(comp)
        label[comp] = k
        reps.append(vertices[comp].mean(axis=0))
    return np.array(reps).reshape(-1, vertices.shape[1]), label


def _split_t_junctions(nodes, E, tol):
    """Split every edge at the nodes lying on its interior (within ``tol``).

    Bisectors against the walls do not meet the bisector between two obstacles in one point,
    so a vertex of one cell can lie in the middle of a neighbouring cell's edge along their
    shared bisector (a T-junction). Unsplit, the two cells' graphs touch there without being
    connected, and a route through the junction is missing (a shelf scene where the route
    along a side wall was reported as a too-narrow passage: ``test_t_junction_*``).
    """
    if not E:
        return E
    keys = np.array(list(E), int).reshape(-1, 2)
    A, B = nodes[keys[:, 0]], nodes[keys[:, 1]]
    AB = B - A
    L2 = np.einsum("ij,ij->i", AB, AB)
    near = cKDTree(nodes).query_ball_point(0.5 * (A + B), 0.5 * np.sqrt(L2) + tol)
    counts = np.fromiter((len(c) for c in near), int, len(near))
    ei = np.repeat(np.arange(len(keys)), counts)
    ni = np.fromiter((n for c in near for n in c), int, int(counts.sum()))
    keep = (ni != keys[ei, 0]) & (ni != keys[ei, 1])
    ei, ni = ei[keep], ni[keep]
    t = np.einsum("ij,ij->i", nodes[ni] - A[ei], AB[ei]) / np.maximum(L2[ei], 1e-300)
    off = nodes[ni] - (A[ei] + t[:, None] * AB[ei])
    on = (np.einsum("ij,ij->i", off, off) <= tol * tol) & (t > 0.0) & (t < 1.0)
    if not on.any():
        return E
    ei, ni, t = ei[on], ni[on], t[on]
    out = dict(E)
    for e in np.unique(ei):
        a, b = (int(v) for v in keys[e])
        tags = out.pop((a, b))
        sel = ei == e
        chain = [a, *ni[sel][np.argsort(t[sel])].tolist(), b]
        for u, v in zip(chain[:-1], chain[1:], strict=True):
            if u != v:
                out.setdefault((min(u, v), max(u, v)), set()).update(tags)
    return out


def build_graph(cells, planes, field, r_min, lower, upper):
    """The roadmap: ``(G_full, G_free, nodes, h)``.

    Edge attributes: ``weight`` (length), ``clearance``, ``planes`` (indices into ``planes``,
    empty for joins), ``bottleneck`` (point of least clearance), ``nearest`` (obstacle there).
    """
    d = len(lower)
    diag = float(np.linalg.norm(np.asarray(upper) - lower))
    h = H_FRACTION * diag
    verts, raw_edges, edge_planes = [], [], []
    base = 0
    for cell in cells:
        V = cell.vertices
        verts.append(V)
        extra = []
        for ring, tag in zip(cell.faces, cell.face_planes, strict=True):
            ring = np.asarray(ring)
            if d == 2:
                raw_edges.append((base + ring[0], base + ring[1]))
                edge_planes.append(tag)
                continue
            nxt = np.roll(ring, -1)
            for u, v in zip(ring, nxt, strict=True):
                raw_edges.append((base + u, base + v))
                edge_planes.append(tag)
            if tag >= 0:
                cid = len(V) + len(extra)
                extra.append(V[ring].mean(axis=0))
                for u in ring:
                    raw_edges.append((base + cid, base + u))
                    edge_planes.append(tag)
        if extra:
            verts[-1] = np.vstack([V, np.array(extra)])
        base += len(verts[-1])
    G = nx.Graph()
    if not verts:
        return G, G.copy(), np.zeros((0, d)), h
    allv = np.vstack(verts)
    nodes, label = _merge(allv, 1e-7 * diag)
    E = {}
    for (u, v), tag in zip(raw_edges, edge_planes, strict=True):
        a, b = int(label[u]), int(label[v])
        if a == b:
            continue
        key = (min(a, b), max(a, b))
        E.setdefault(key, set())
        if tag >= 0:
            E[key].add(tag)
    E = _split_t_junctions(nodes, E, 1e-6 * diag)
    # Joins across holes: within h, and each node's nearest few within 4 h.
    if len(nodes) > 1:
        tree = cKDTree(nodes)
        for a, b in tree.query_pairs(h, output_type="ndarray").tolist():
            E.setdefault((min(a, b), max(a, b)), set())
        k = min(K_JOIN + 1, len(nodes))
        dist, idx = tree.query(nodes, k=k, distance_upper_bound=4 * h)
        for a in range(len(nodes)):
            for dd, b in zip(dist[a, 1:], idx[a, 1:], strict=True):
                if np.isfinite(dd) and b != a:
                    E.setdefault((min(a, int(b)), max(a, int(b))), set())
    keys = np.array(list(E.keys()), int).reshape(-1, 2)
    G.add_nodes_from(range(len(nodes)))
    if len(keys):
        step = max(r_min / 2.0, 1e-4 * diag)
        clear, where, near = segment_clearance(field, nodes[keys[:, 0]], nodes[keys[:, 1]], step)
        L = np.linalg.norm(nodes[keys[:, 0]] - nodes[keys[:, 1]], axis=1)
        for (a, b), length, c, w, nr in zip(keys.tolist(), L, clear, where, near, strict=True):
            G.add_edge(
                a,
                b,
                weight=float(length),
                clearance=float(c),
                planes=tuple(sorted(E[(a, b)])),
                bottleneck=w,
                nearest=int(nr),
            )
    free = [(a, b) for a, b, c in G.edges(data="clearance") if c > 0.0]
    G_free = nx.Graph()
    G_free.add_nodes_from(G.nodes)
    G_free.add_edges_from((a, b, G.edges[a, b]) for a, b in free)
    return G, G_free, nodes, h
