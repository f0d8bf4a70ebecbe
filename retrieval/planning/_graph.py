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
_PROBE_FROM = 2048  # coarse samples; below, the probe costs more than it saves
# Fine samples per block of segments in segment_clearance: large scenes (28 million samples for
# 5,000 obstacles) are evaluated a block at a time, so memory stays bounded by the block.
_BLOCK_SAMPLES = 1 << 21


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


def segment_clearance(field, a, b, step, walls=True, coarse=8):
    """Minimum point clearance along each segment, its argmin point and nearest obstacle.

    Two levels: samples ``coarse * step`` apart first; the clearance is 1-Lipschitz along a
    segment, so only segments whose coarse minimum is within ``coarse * step`` (plus the robot
    radius) of zero can hide a blocking spot and are resampled at ``step``. (The estimate is
    not Lipschitz near sharp obstacle features, so the fine grid is evaluated in full.)
    Segments sharing a start point (roadmap nodes, a query endpoint) evaluate it once, and the
    fine grid reuses the coarse values at both ends (the same points).
    """
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    if len(a) == 0:
        d = a.shape[1]
        return np.zeros(0), np.zeros((0, d)), np.zeros(0, int)
    # Each segment's result depends on its own samples only: blocks of segments whose fine
    # samples fit _BLOCK_SAMPLES give the same answers in bounded memory.
    fine = np.cumsum(np.ceil(np.linalg.norm(b - a, axis=1) / step) + 1)
    if len(a) > 1 and fine[-1] > _BLOCK_SAMPLES:
        # A first segment over the budget is a block of its own (so that every call splits).
        cut = np.flatnonzero(np.diff(fine // _BLOCK_SAMPLES)) + 1
        cut = cut if cut.size else np.array([1])
        parts = [
            segment_clearance(field, a[i:j], b[i:j], step, walls, coarse)
            for i, j in zip(np.r_[0, cut], np.r_[cut, len(a)], strict=True)
        ]
        return tuple(np.concatenate(x) for x in zip(*parts, strict=True))
    big = coarse * step
    pts, starts = sample_segments(a, b, big)
    last = np.r_[starts[1:], len(pts)] - 1
    c = np.empty(len(pts))
    nr = np.empty(len(pts), int)
    # The t = 0 samples are the start points themselves (a + 0 (b - a) == a).
    e1 = np.full(len(pts), np.inf)
    ua, inv = _unique_rows(a)
    rest = np.ones(len(pts), bool)
    rest[starts] = False
    q = np.concatenate([ua, pts[rest]])
    # Probe the nearest boundary sample up to half a coarse step past the cap: a fine sample
    # whose coarse neighbours are farther than that from every sample has none within the
    # cap (1-Lipschitz) and skips the tree query. Only worth its cost on large batches.
    probe = field.cap + 0.5 * big if len(pts) >= _PROBE_FROM and np.isfinite(field.cap) else None
    if probe is None:
        cc, nn = field.point_clearance(q, walls=walls)
    else:
        cc, nn, ee = field.point_clearance(q, walls=walls, probe=probe)
        e1[starts], e1[rest] = ee[inv], ee[len(ua) :]
    c[starts], nr[starts] = cc[inv], nn[inv]
    c[rest], nr[rest] = cc[len(ua) :], nn[len(ua) :]
    mins = np.minimum.reduceat(c, starts)
    first = _first_argmin(c, mins, starts)
    where, near = pts[first], nr[first]
    L = np.linalg.norm(b - a, axis=1)
    redo = np.flatnonzero((L > step) & (mins - 0.5 * big <= field.wall_radius))
    if redo.size:
        fp, fs = sample_segments(a[redo], b[redo], step)
        fl = np.r_[fs[1:], len(fp)] - 1
        fc = np.empty(len(fp))
        fn = np.empty(len(fp), int)
        fc[fs], fn[fs] = c[starts[redo]], nr[starts[redo]]
        fc[fl], fn[fl] = c[last[redo]], nr[last[redo]]
        inner = np.ones(len(fp), bool)
        inner[fs] = inner[fl] = False
        far = None
        if probe is not None:
            far = _known_far(field, L[redo], starts[redo], np.minimum(e1, probe), fs, len(fp), big)
            far = far[inner]
        fc[inner], fn[inner] = field.point_clearance(fp[inner], walls=walls, known_far=far)
        m2 = np.minimum.reduceat(fc, fs)
        f2 = _first_argmin(fc, m2, fs)
        mins[redo], where[redo], near[redo] = m2, fp[f2], fn[f2]
    return mins, where, near


def _unique_rows(a):
    """Distinct rows of ``a`` and the inverse index (like ``np.unique(a, axis=0)``, faster)."""
    if len(a) < 2:
        return a, np.zeros(len(a), int)
    order = np.lexsort(a.T[::-1])
    s = a[order]
    new = np.r_[True, np.any(s[1:] != s[:-1], axis=1)]
    inv = np.empty(len(a), int)
    inv[order] = np.cumsum(new) - 1
    return s[new], inv


def _known_far(field, L, cstart, e1, fstart, n_fine, big):
    """Fine samples provably farther than the field's cap from every boundary sample.

    ``e1`` is each coarse sample's distance to its nearest boundary sample (clipped at the
    probe, below which it is exact); the distance is 1-Lipschitz, so a fine sample is at
    least ``e1 - gap`` from every sample, with ``gap`` its distance to a coarse neighbour.
    """
    kf = np.diff(np.r_[fstart, n_fine])
    seg = np.repeat(np.arange(len(fstart)), kf)
    t = (np.arange(n_fine) - np.repeat(fstart, kf)) / np.repeat(kf - 1, kf)
    gc = np.maximum(1, np.ceil(L / big).astype(int))[seg]
    i = np.minimum((t * gc).astype(int), gc - 1)
    ci = cstart[seg] + i
    Ls = L[seg]
    lb = np.maximum(e1[ci] - np.abs(t - i / gc) * Ls, e1[ci + 1] - np.abs((i + 1) / gc - t) * Ls)
    return lb > field.cap * (1.0 + 1e-9) + 1e-9 * Ls


def _first_argmin(c, mins, starts):
    """Per segment (samples from ``starts``), the first index where ``c`` reaches ``mins``."""
    seg = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(c)]))
    hit = np.flatnonzero(c == mins[seg])
    return hit[np.r_[True, seg[hit[1:]] != seg[hit[:-1]]]]


def _merge(vertices, tol):
    tree = cKDTree(vertices)
    pairs = tree.query_pairs(tol, output_type="ndarray")
    n = len(vertices)
    if len(pairs) == 0:
        return vertices.copy(), np.arange(n)
    # Only vertices in some pair can merge: the components among them, found exactly as over
    # the full vertex graph (same adjacency order, so the same member order in each mean).
    g = nx.Graph()
    g.add_nodes_from(np.flatnonzero(np.bincount(pairs.ravel(), minlength=n)).tolist())
    g.add_edges_from(pairs.tolist())
    low = np.arange(n)
    comps = []
    for comp in nx.connected_components(g):
        comp = list(comp)
        low[comp] = min(comp)
        comps.append(comp)
    # Components numbered by their smallest member, as iterating all vertices in order does.
    first = low == np.arange(n)
    label = (np.cumsum(first) - 1)[low]
    reps = vertices[first]
    for comp in comps:
        reps[label[comp[0]]] = vertices[comp].mean(axis=0)
    return reps, label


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


def _cell_edges(V, faces, face_planes, d):
    """Raw edges of one cell, in face order: ``(u, v, tag, centroids)``.

    2D: each face is one edge. 3D: each face ring's edges, then (for bisector faces) spokes
    from a new centroid vertex (index ``len(V) + k``) to the ring's vertices.
    """
    if not faces:
        z = np.zeros(0, int)
        return z, z, z, np.zeros((0, d))
    ftag = np.asarray(face_planes, int)
    if d == 2:
        R = np.asarray(faces, int).reshape(-1, 2)
        return R[:, 0], R[:, 1], ftag, np.zeros((0, d))
    lens = np.fromiter((len(f) for f in faces), int, len(faces))
    R = np.concatenate([np.asarray(f, int) for f in faces])
    start = np.cumsum(lens) - lens
    face = np.repeat(np.arange(len(faces)), lens)
    pos = np.arange(len(R)) - start[face]
    nxt = R[np.where(pos + 1 < lens[face], np.arange(len(R)) + 1, start[face])]
    hub = ftag >= 0
    # Centroids grouped by ring length: the same reduction as one ring's mean (bit-identical).
    cent_all = np.zeros((len(faces), d))
    for k in np.unique(lens[hub]).tolist():
        fk = np.flatnonzero(hub & (lens == k))
        rings = R[start[fk][:, None] + np.arange(k)]
        cent_all[fk] = V[rings].mean(axis=1)
    cent = cent_all[hub]
    cid = np.full(len(faces), -1)
    cid[hub] = len(V) + np.arange(int(hub.sum()))
    spoke = hub[face]
    u = np.concatenate([R, cid[face][spoke]])
    v = np.concatenate([nxt, R[spoke]])
    # Per face: its ring edges, then its spokes (the order of the edge dictionary).
    f_all = np.concatenate([face, face[spoke]])
    p_all = np.concatenate([pos, lens[face][spoke] + pos[spoke]])
    order = np.lexsort((p_all, f_all))
    return u[order], v[order], ftag[f_all[order]], cent


def _unique_first(code):
    """Sorted distinct values of an int array, each one's first index, and the inverse."""
    order = np.argsort(code, kind="stable")
    s = code[order]
    head = np.r_[True, s[1:] != s[:-1]] if len(s) else np.zeros(0, bool)
    inv = np.empty(len(code), int)
    inv[order] = np.cumsum(head) - 1
    return s[head], order[head], inv


def _edge_dict(raw, tags, n_nodes):
    """``{(a, b): set of plane tags}`` in first-occurrence order of the merged raw edges."""
    a, b = raw[:, 0], raw[:, 1]
    keep = a != b
    lo, hi, tg = np.minimum(a, b)[keep], np.maximum(a, b)[keep], tags[keep]
    code = lo * n_nodes + hi
    uniq, first, inv = _unique_first(code)
    rank = np.empty(len(uniq), int)
    rank[np.argsort(first, kind="stable")] = np.arange(len(uniq))
    sets = [set() for _ in range(len(uniq))]
    pos = tg >= 0
    if pos.any():
        for r, t in set(zip(rank[inv[pos]].tolist(), tg[pos].tolist(), strict=True)):
            sets[r].add(t)
    keys = np.empty((len(uniq), 2), int)
    keys[rank, 0], keys[rank, 1] = uniq // n_nodes, uniq % n_nodes
    return dict(zip(map(tuple, keys.tolist()), sets, strict=True))


def build_graph(cells, planes, field, r_min, lower, upper):
    """The roadmap: ``(G_full, G_free, nodes, h)``.

    Edge attributes: ``weight`` (length), ``clearance``, ``planes`` (indices into ``planes``,
    empty for joins), ``bottleneck`` (point of least clearance), ``nearest`` (obstacle there).
    """
    d = len(lower)
    diag = float(np.linalg.norm(np.asarray(upper) - lower))
    h = H_FRACTION * diag
    verts, raw, tags = [], [], []
    base = 0
    for cell in cells:
        V = cell.vertices
        u, v, tg, cent = _cell_edges(V, cell.faces, cell.face_planes, d)
        raw.append(np.stack([u, v], 1) + base)
        tags.append(tg)
        verts.append(np.vstack([V, cent]) if len(cent) else V)
        base += len(verts[-1])
    G = nx.Graph()
    if not verts:
        return G, G.copy(), np.zeros((0, d)), h
    allv = np.vstack(verts)
    nodes, label = _merge(allv, 1e-7 * diag)
    raw = label[np.concatenate(raw)].reshape(-1, 2)
    tags = np.concatenate(tags)
    E = _edge_dict(raw, tags, len(nodes))
    E = _split_t_junctions(nodes, E, 1e-6 * diag)
    # Joins across holes: within h, and each node's nearest few within 4 h.
    keys = np.array(list(E.keys()), int).reshape(-1, 2)
    if len(nodes) > 1:
        tree = cKDTree(nodes)
        j1 = tree.query_pairs(h, output_type="ndarray").reshape(-1, 2)
        k = min(K_JOIN + 1, len(nodes))
        dist, idx = tree.query(nodes, k=k, distance_upper_bound=4 * h)
        a = np.repeat(np.arange(len(nodes)), k - 1)
        bb = idx[:, 1:].ravel()
        ok = np.isfinite(dist[:, 1:].ravel()) & (bb != a)
        j2 = np.stack([a[ok], bb[ok]], 1)
        joins = np.vstack([j1, j2])
        joins = np.sort(joins, axis=1)
        allk = np.vstack([keys, joins])
        code = allk[:, 0] * len(nodes) + allk[:, 1]
        _, first, _ = _unique_first(code)
        new = np.sort(first[first >= len(keys)])
        for a_, b_ in allk[new].tolist():
            E[(a_, b_)] = set()
        keys = np.vstack([keys, allk[new]])
    G.add_nodes_from(range(len(nodes)))
    G_free = nx.Graph()
    G_free.add_nodes_from(range(len(nodes)))
    if len(keys):
        step = max(r_min / 2.0, 1e-4 * diag)
        A, B = nodes[keys[:, 0]], nodes[keys[:, 1]]
        clear, where, near = segment_clearance(field, A, B, step)
        L = np.linalg.norm(A - B, axis=1)
        data = [
            {
                "weight": float(length),
                "clearance": float(c),
                "planes": tuple(sorted(E[(a, b)])),
                "bottleneck": w,
                "nearest": int(nr),
            }
            for (a, b), length, c, w, nr in zip(
                keys.tolist(), L.tolist(), clear.tolist(), where, near.tolist(), strict=True
            )
        ]
        kl = keys.tolist()
        G.add_edges_from((a, b, dd) for (a, b), dd in zip(kl, data, strict=True))
        # The free graph's edges in the full graph's iteration order (by the smaller end,
        # then insertion), as networkx lists them.
        order = np.lexsort((np.arange(len(keys)), keys[:, 0]))
        G_free.add_edges_from(
            (kl[i][0], kl[i][1], dict(data[i])) for i in order.tolist() if data[i]["clearance"] > 0
        )
    return G, G_free, nodes, h
