"""The roadmap build's fast paths decide exactly what their plain forms decide.

Each fast path (column-wise gauge kernels, the voxel index of the clearance field, the
endpoint reuse and known-far skip of ``segment_clearance``, the vectorized graph assembly)
is compared with a plain reference written out here, bit for bit where the fast path claims
the same arithmetic.
"""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from scipy.spatial import cKDTree

from retrieval.geometry import Superellipse, Superquadric
from retrieval.geometry import _superquadric as sqm
from retrieval.planning import build_roadmap
from retrieval.planning._field import ClearanceField
from retrieval.planning._graph import (
    _edge_dict,
    _merge,
    _unique_rows,
    sample_segments,
    segment_clearance,
)
from tests._fixtures_planning import random_scene_2d, random_scene_3d


# -- references: the plain forms the fast paths replace -----------------------------------
def _ref_lp(v, p):
    a = np.abs(v)
    m = np.max(a, axis=-1, keepdims=True)
    safe = np.where(m > 0, m, 1.0)
    s = np.sum((a / safe) ** p, axis=-1, keepdims=True) ** (1.0 / p)
    return np.squeeze(m * s, axis=-1)


def _ref_gauge(t, eps):
    p1 = 2.0 / eps[..., 0]
    if t.shape[-1] == 2:
        return _ref_lp(t, p1[..., None])
    r = _ref_lp(t[..., :2], (2.0 / eps[..., 1])[..., None])
    return _ref_lp(np.stack([r, t[..., 2]], -1), p1[..., None])


def _ref_dual(w, q):
    n = _ref_lp(w, q[..., None])
    safe = np.where(n > 0, n, 1.0)[..., None]
    return np.sign(w) * (np.abs(w) / safe) ** (q[..., None] - 1.0), n


def _ref_support(w, eps):
    q1 = 2.0 / (2.0 - eps[..., 0])
    if w.shape[-1] == 2:
        y, h = _ref_dual(w, q1)
        return h, y
    yi, r = _ref_dual(w[..., :2], 2.0 / (2.0 - eps[..., 1]))
    yo, h = _ref_dual(np.stack([r, w[..., 2]], -1), q1)
    return h, np.concatenate([yi * yo[..., :1], yo[..., 1:]], axis=-1)


def _ref_segment_clearance(field, a, b, step, coarse=8):
    """Every sample of both grids evaluated, no reuse, no skips (the original two levels)."""

    def sampled(a, b, s):
        pts, starts = sample_segments(a, b, s)
        c, near = field.point_clearance(pts)
        mins = np.minimum.reduceat(c, starts)
        seg = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(c)]))
        hit = np.nonzero(c == mins[seg])[0]
        first = hit[np.r_[True, np.diff(seg[hit]) > 0]]
        return mins, pts[first], near[first]

    big = coarse * step
    mins, where, near = sampled(a, b, big)
    L = np.linalg.norm(b - a, axis=1)
    redo = (L > step) & (mins - 0.5 * big <= field.wall_radius)
    if redo.any():
        mins[redo], where[redo], near[redo] = sampled(a[redo], b[redo], step)
    return mins, where, near


def _ref_merge(vertices, tol):
    pairs = cKDTree(vertices).query_pairs(tol, output_type="ndarray")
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


def _field_for(scn):
    rm = build_roadmap(scn)
    return rm, rm.field


# -- geometry kernels -----------------------------------------------------------------------
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", range(4))
def test_columnwise_gauge_kernels_agree_with_axis_reductions(dim, seed):
    rng = np.random.default_rng(seed)
    shape = [(50, dim), (3, 20, dim)][seed % 2]
    t = rng.standard_normal(shape) * 10.0 ** rng.uniform(-6, 6, shape)
    t[rng.random(shape) < 0.15] = 0.0  # zero coordinates and all-zero rows
    t[0] = 0.0
    eps = rng.uniform(0.05, 1.95, shape[:-1] + (2,))
    if seed >= 2:  # one shape broadcast to every row, as the samplers call it
        eps = np.broadcast_to(eps.reshape(-1, 2)[0], shape[:-1] + (2,))
    assert np.array_equal(sqm.gauge_local(t, eps), _ref_gauge(t, eps))
    h, y = sqm.support_local(t, eps)
    h0, y0 = _ref_support(t, eps)
    assert np.array_equal(h, h0)
    # The maximizer is computed in a form that stays inside the body up to eps = 2; it agrees
    # with the axis-reduction formula to round-off (normalized coordinates, |y| <= 1).
    np.testing.assert_allclose(y, y0, rtol=1e-12, atol=1e-13)


def test_sample_boundaries_equals_per_shape_sampling_with_shared_exponents():
    shapes = [
        Superquadric((1.0, 2.0, 0.5), 0.1, 0.1, (0, 0, 0), (0, 0, 0.3, 0.95)),
        Superquadric((0.5, 0.7, 1.5), 0.1, 0.1, (3, 1, 0)),  # same exponents, other axes
        Superquadric((0.8, 0.8, 0.8), 1.0, 0.6, (0, 4, 1)),
        Superellipse(0.3, 0.1, 0.4, (1.0, 2.0), 0.7),
    ]
    counts = [300, 300, 500, 120]
    got = sqm.sample_boundaries(shapes, counts)
    for s, n, g in zip(shapes, counts, got, strict=True):
        assert np.array_equal(g, s.sample_boundary(n))


# -- clearance field --------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(3))
def test_voxel_index_never_drops_a_point_with_a_sample_within_the_cap(seed):
    scn = random_scene_3d(2000 + seed, n_obstacles=8) if seed < 2 else random_scene_2d(seed)
    _, f = _field_for(scn)
    rng = np.random.default_rng(seed)
    lo, hi = scn.lower - 2.0 * f.cap, scn.upper + 2.0 * f.cap
    q = rng.uniform(lo, hi, (20000, scn.dim))
    # Points exactly around samples too (the boundary of the cap ball).
    j = rng.integers(0, len(f.points), 3000)
    dirs = rng.standard_normal((3000, scn.dim))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    q = np.vstack([q, f.points[j] + dirs * f.cap * rng.uniform(0.9, 1.0, (3000, 1))])
    vox = f._voxels.flat(q)
    for cap in (f.cap, 0.5 * f.cap, 1.3 * f.cap):
        e, _ = f.tree.query(q, k=1, distance_upper_bound=cap)
        may = f._voxels.may_be_near(vox, cap)
        assert np.all(may[np.isfinite(e)]), cap
    # Candidate sphere pairs contain every (point, obstacle) with the point in the sphere.
    ip, io = f._voxels.sphere_pairs(vox)
    d2 = ((q[:, None] - f.arr.center[None]) ** 2).sum(axis=2)
    want = set(zip(*np.nonzero(d2 <= f.brad[None] ** 2), strict=True))
    assert want <= set(zip(ip.tolist(), io.tolist(), strict=True))


@pytest.mark.parametrize("seed", range(3))
def test_core_distance_probe_and_known_far_change_no_result(seed):
    scn = random_scene_3d(3000 + seed, n_obstacles=8)
    _, f = _field_for(scn)
    rng = np.random.default_rng(seed)
    q = rng.uniform(scn.lower, scn.upper, (5000, 3))
    d0, n0 = f.core_distance(q)
    d1, n1, e1 = f.core_distance(q, probe=1.5 * f.cap)
    assert np.array_equal(d0, d1) and np.array_equal(n0, n1)
    e_ref, _ = f.tree.query(q, k=1, distance_upper_bound=1.5 * f.cap)
    assert np.array_equal(e1, e_ref)
    far = np.isinf(f.tree.query(q, k=1, distance_upper_bound=f.cap)[0])
    d2, n2 = f.core_distance(q, known_far=far)
    assert np.array_equal(d0, d2) and np.array_equal(n0, n2)


# -- roadmap graph ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "scene", [("2d", s) for s in range(6)] + [("3d", 4000 + s) for s in range(3)]
)
def test_segment_clearance_equals_full_two_level_sampling(scene):
    kind, seed = scene
    scn = random_scene_2d(seed, 4 + seed) if kind == "2d" else random_scene_3d(seed, 10)
    rm, f = _field_for(scn)
    keys = np.array(list(rm.G.edges()), int)
    rng = np.random.default_rng(seed)
    # Roadmap edges (shared start nodes) plus random segments from one query point.
    a = np.vstack([rm.nodes[keys[:, 0]], np.repeat(rm.nodes[:1], 40, 0)])
    b = np.vstack([rm.nodes[keys[:, 1]], rng.uniform(scn.lower, scn.upper, (40, scn.dim))])
    step = rm.step
    got = segment_clearance(f, a, b, step)
    want = _ref_segment_clearance(f, a, b, step)
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g, w)


def test_segment_clearance_known_far_path_is_exercised_and_exact():
    # A large sparse 3D scene: most fine samples are provably far from every sample.
    scn = random_scene_3d(4100, 20)
    rm, f = _field_for(scn)
    keys = np.array(list(rm.G.edges()), int)
    a, b = rm.nodes[keys[:, 0]], rm.nodes[keys[:, 1]]
    assert len(sample_segments(a, b, 8 * rm.step)[0]) >= 2048  # the probe is used
    got = segment_clearance(f, a, b, rm.step)
    want = _ref_segment_clearance(f, a, b, rm.step)
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g, w)


@pytest.mark.parametrize("seed", range(4))
def test_merge_matches_connected_components_of_all_vertices(seed):
    rng = np.random.default_rng(seed)
    base = rng.uniform(0, 1, (60, 3))
    # Clusters of 1 to 5 near-coincident copies, shuffled.
    reps = rng.integers(1, 6, len(base))
    v = np.repeat(base, reps, axis=0) + rng.normal(0, 1e-9, (reps.sum(), 3))
    v = v[rng.permutation(len(v))]
    got, lab = _merge(v, 1e-7)
    want, lab0 = _ref_merge(v, 1e-7)
    assert np.array_equal(lab, lab0) and np.array_equal(got, want)


def test_edge_dict_keeps_first_occurrence_order_and_tags():
    rng = np.random.default_rng(7)
    raw = rng.integers(0, 30, (400, 2))
    tags = rng.integers(-4, 12, 400)
    ref = {}
    for (u, v), tag in zip(raw.tolist(), tags.tolist(), strict=True):
        if u == v:
            continue
        key = (min(u, v), max(u, v))
        ref.setdefault(key, set())
        if tag >= 0:
            ref[key].add(tag)
    got = _edge_dict(raw, tags, 30)
    assert list(got) == list(ref) and all(got[k] == ref[k] for k in ref)


def test_unique_rows_matches_numpy_unique():
    rng = np.random.default_rng(3)
    a = rng.integers(0, 5, (300, 3)).astype(float)
    u, inv = _unique_rows(a)
    u0, inv0 = np.unique(a, axis=0, return_inverse=True)
    assert np.array_equal(u, u0) and np.array_equal(inv, np.ravel(inv0))
    assert np.array_equal(u[inv], a)


def test_free_graph_lists_edges_in_full_graph_order_with_copied_attributes():
    rm = build_roadmap(random_scene_2d(5))
    free = [(a, b) for a, b, c in rm.G.edges(data="clearance") if c > 0.0]
    assert list(rm.G_free.edges()) == free
    for a, b in free:
        assert rm.G_free.edges[a, b] == rm.G.edges[a, b]
        assert rm.G_free.edges[a, b] is not rm.G.edges[a, b]


@pytest.mark.parametrize(
    "case", ["3d", "2d", "tiny-cap", "no-cap", "one-obstacle", "many-large-spheres"]
)
def test_voxel_path_of_core_distance_changes_no_result(case, monkeypatch):
    import retrieval.planning._field as fm

    rng = np.random.default_rng(11)
    if case == "3d":
        scn = random_scene_3d(5000, 10)
        shapes, lo, hi, cap = scn.obstacles, scn.lower, scn.upper, 1.8
    elif case == "2d":
        scn = random_scene_2d(3, 8)
        shapes, lo, hi, cap = scn.obstacles, scn.lower, scn.upper, 0.09
    else:
        lo, hi = np.zeros(3), np.full(3, 10.0)
        n = {"tiny-cap": 6, "no-cap": 6, "one-obstacle": 1, "many-large-spheres": 40}[case]
        shapes = [
            Superquadric(
                tuple(rng.uniform(0.3, 4.0, 3)), *rng.uniform(0.1, 1.9, 2), rng.uniform(0, 10, 3)
            )
            for _ in range(n)
        ]
        cap = {"tiny-cap": 1e-4, "no-cap": np.inf}.get(case, 1.0)
    if case == "many-large-spheres":
        monkeypatch.setattr(fm._VoxelIndex, "MAX_SPHERE_ENTRIES", 100)
    f = ClearanceField(shapes, 0.1, lo, hi, 0.1, 0.3 if len(lo) == 3 else 0.003, cap)
    assert f._voxels.shape.prod() <= 4 * fm._VoxelIndex.MAX_VOXELS
    q = rng.uniform(lo - 0.5, hi + 0.5, (4000, len(lo)))
    near = f.points[:500]
    q = np.vstack([q, near + rng.normal(0, 0.05, near.shape)])
    out = {}
    for label, start in (("voxels", 0), ("plain", 10**15)):
        monkeypatch.setattr(fm, "_VOXELS_FROM", start)
        out[label] = [
            f.core_distance(q),
            f.core_distance(q, full_inside=False),
            f.core_distance(q, cap=0.5 * min(cap, 1.0)),
            f.point_clearance(q),
        ]
    for a, b in zip(out["voxels"], out["plain"], strict=True):
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("dim", [2, 3])
def test_centre_pairs_from_the_tree_equal_the_dense_test(dim):
    """The chunked KD-tree path of the pre-filter's candidate pairs (used above DENSE_PAIRS_MAX,
    where the dense arrays would not fit) finds exactly the brute-force pairs."""
    from retrieval.planning import _prefilter

    rng = np.random.default_rng(dim)
    x = rng.uniform(0, 10, (3 * _prefilter._CHUNK // 2, dim))  # two chunks
    c = rng.uniform(0, 10, (400, dim))
    r = rng.uniform(0.01, 0.5, 400)
    ip, io = _prefilter.centre_pairs(x, c, r, dense_max=0)
    d2 = ((x[:, None] - c[None]) ** 2).sum(-1)
    jp, jo = np.nonzero(d2 <= r[None] ** 2)
    assert len(jp) > 1000
    np.testing.assert_array_equal(ip, jp)
    np.testing.assert_array_equal(io, jo)


def test_segment_clearance_in_blocks_equals_one_batch(monkeypatch):
    """Large edge sets are evaluated in blocks of segments (bounded memory): the same minima,
    argmin points and nearest obstacles as one batch, also when one segment exceeds a block."""
    from retrieval.planning import _graph

    scn = random_scene_2d(7)
    field = ClearanceField(scn.obstacles, 0.01, scn.lower, scn.upper, 0.01, 0.003, 0.09)
    rng = np.random.default_rng(7)
    a = rng.uniform(scn.lower, scn.upper, (40, 2))
    b = rng.uniform(scn.lower, scn.upper, (40, 2))
    whole = segment_clearance(field, a, b, 0.002)
    monkeypatch.setattr(_graph, "_BLOCK_SAMPLES", 200)
    blocks = segment_clearance(field, a, b, 0.002)
    for x, y in zip(whole, blocks, strict=True):
        np.testing.assert_array_equal(x, y)
