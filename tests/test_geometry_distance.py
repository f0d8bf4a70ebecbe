"""Distances between superquadrics against an independent reference, and their invariants."""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from retrieval.geometry import (
    Superellipse,
    Superquadric,
    distance,
    distances,
    pairwise_distances,
    point_distances,
)
from tests._fixtures_geometry import (
    _nearest,
    _ref_samples,
    random_pairs,
    random_superellipse,
    random_superquadric,
    ref_F_world,
    reference_distance,
)

N_PAIRS = 200


def _depth_inside(A, B, n):
    """How deep the deepest boundary sample of A lies inside B (0 if none is inside)."""
    _, pa = _ref_samples(A, n)
    _, pb = _ref_samples(B, n)
    inside = ref_F_world(B, pa) < 0
    if not inside.any():
        return 0.0
    d, _ = _nearest(pa[inside], pb)
    return float(d.max())


@pytest.mark.parametrize("dim", [2, 3])
def test_distance_matches_independent_reference(dim):
    pairs = random_pairs(dim, N_PAIRS, seed=100 + dim)
    A = [p[0] for p in pairs]
    B = [p[1] for p in pairs]
    res = distances(A, B)
    n_ref = 4000 if dim == 2 else 3000
    checked_dist = checked_overlap = 0
    for k, (a, b) in enumerate(pairs):
        tol = 1e-4 * max(np.max(a.axes), np.max(b.axes))
        ref_d, ref_ov = reference_distance(a, b, n=n_ref)
        if not ref_ov:
            # Sampling + refinement can only over-estimate the true distance.
            assert res.distance[k] <= ref_d + tol, (k, res.distance[k], ref_d)
            assert abs(res.distance[k] - ref_d) <= tol, (k, res.distance[k], ref_d, a, b)
            checked_dist += 1
            if ref_d > tol:
                assert not res.overlap[k], (k, ref_d)
                checked_overlap += 1
        else:
            depth = max(_depth_inside(a, b, n_ref), _depth_inside(b, a, n_ref))
            if depth > tol:
                assert res.overlap[k] and res.distance[k] == 0.0, (k, depth)
                checked_overlap += 1
    # The generator must actually exercise both branches.
    assert checked_dist >= 0.6 * N_PAIRS
    assert checked_overlap >= 0.7 * N_PAIRS


@pytest.mark.parametrize("dim", [2, 3])
def test_closest_points_on_boundaries_and_separating_plane(dim):
    pairs = random_pairs(dim, 60, seed=7 + dim)
    res = distances([p[0] for p in pairs], [p[1] for p in pairs])
    for k, (a, b) in enumerate(pairs):
        if res.overlap[k]:
            continue
        size = max(np.max(a.axes), np.max(b.axes))
        assert abs(a.gauge(res.points_a[k]) - 1.0) < 1e-9
        assert abs(b.gauge(res.points_b[k]) - 1.0) < 1e-9
        # The closest points are as far apart as the distance (up to flat-face slack along the
        # normal-orthogonal directions, which does not change the gap along the normal).
        n = res.normal[k]
        gap_along_n = n @ (res.points_b[k] - res.points_a[k])
        assert abs(gap_along_n - res.distance[k]) <= 1e-6 * size
        # The bisecting plane separates the two shapes' boundary samples.
        mid = res.midpoint[k]
        sa = (a.sample_boundary(2000) - mid) @ n
        sb = (b.sample_boundary(2000) - mid) @ n
        half = 0.5 * res.distance[k]
        assert sa.max() <= -half + 1e-6 * size
        assert sb.min() >= half - 1e-6 * size


@pytest.mark.parametrize("dim", [2, 3])
def test_distance_symmetric_and_rigid_invariant(dim):
    rng = np.random.default_rng(11 + dim)
    pairs = random_pairs(dim, 80, seed=31 + dim)
    A = [p[0] for p in pairs]
    B = [p[1] for p in pairs]
    d_ab = distances(A, B)
    d_ba = distances(B, A)
    scale = np.array([max(np.max(a.axes), np.max(b.axes)) for a, b in pairs])
    assert np.all(np.abs(d_ab.distance - d_ba.distance) <= 1e-7 * scale)
    assert np.array_equal(d_ab.overlap, d_ba.overlap)
    # A common rigid motion of both shapes leaves the distance unchanged.
    if dim == 2:
        th, t = rng.uniform(-np.pi, np.pi), rng.uniform(-5, 5, 2)
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])

        def move(s):
            return s.with_pose(tuple(R @ s.position + t), s.theta + th)

    else:
        rot, t = Rotation.random(random_state=3), rng.uniform(-5, 5, 3)

        def move(s):
            q = (rot * Rotation.from_quat(s.quaternion)).as_quat()
            return s.with_pose(tuple(rot.apply(s.position) + t), tuple(q))

    moved = distances([move(a) for a in A], [move(b) for b in B])
    assert np.all(np.abs(moved.distance - d_ab.distance) <= 1e-7 * scale)
    assert np.array_equal(moved.overlap[~d_ab.overlap], d_ab.overlap[~d_ab.overlap])


def test_pairwise_is_the_batched_form_of_distance():
    rng = np.random.default_rng(5)
    shapes = [random_superellipse(rng, scale=0.2, spread=1.0) for _ in range(12)]
    pairs, res = pairwise_distances(shapes)
    assert len(pairs) == 12 * 11 // 2
    for (i, j), d in zip(pairs[::7], res.distance[::7], strict=True):
        single, *_ = distance(shapes[i], shapes[j])
        assert abs(single - d) <= 1e-8 * 0.2


@pytest.mark.parametrize("dim", [2, 3])
def test_pairwise_within_max_distance_finds_every_close_pair(dim):
    """The KD-tree pruned form (for scenes too large for all n^2 pairs) keeps every pair closer
    than ``max_distance``, with the distances of the all-pairs batch, in its order."""
    rng = np.random.default_rng(40 + dim)
    make = random_superellipse if dim == 2 else random_superquadric
    shapes = [make(rng, scale=0.1, spread=1.5 if dim == 2 else 0.8) for _ in range(60)]
    md = 0.15
    full_pairs, full = pairwise_distances(shapes)
    pairs, res = pairwise_distances(shapes, max_distance=md)
    close = full_pairs[full.distance < md]
    assert len(close) >= 10 and len(pairs) < len(full_pairs)
    code = lambda p: p[:, 0] * len(shapes) + p[:, 1]  # noqa: E731
    assert np.all(np.diff(code(pairs)) > 0)
    assert np.isin(code(close), code(pairs)).all()
    at = np.searchsorted(code(full_pairs), code(pairs))
    np.testing.assert_allclose(res.distance, full.distance[at], rtol=0, atol=1e-7)


@pytest.mark.parametrize("dim", [2, 3])
def test_point_distances_match_dense_boundary(dim):
    rng = np.random.default_rng(21 + dim)
    make = random_superellipse if dim == 2 else random_superquadric
    shapes = [make(rng, spread=0.0) for _ in range(5)]
    pts = rng.uniform(-1.5, 1.5, (40, dim))
    D = point_distances(shapes, pts)
    for j, s in enumerate(shapes):
        _, bnd = _ref_samples(s, 4000 if dim == 2 else 40000)
        ref, _ = cKDTree(bnd).query(pts)
        inside = ref_F_world(s, pts) < 0
        assert np.all(D[inside, j] == 0.0)
        out = ~inside
        # Dense samples over-estimate; the spacing bounds by how much.
        spacing = np.max(np.linalg.norm(np.diff(bnd, axis=0), axis=1)) if dim == 2 else 0.02
        assert np.all(D[out, j] <= ref[out] + 1e-7 * np.max(s.axes))
        assert np.all(ref[out] - D[out, j] <= spacing * np.max(s.axes) + 1e-6)


def test_touching_boxes_face_to_face_regression():
    """Near-rectangles (eps=0.05) at 20:1, parallel faces 1e-3 apart: flat faces stall naive
    Newton iterations; the certified bracket must still close."""
    a = Superellipse(1.0, 0.05, 0.05, (0.0, 0.0), 0.0)
    b = Superellipse(1.0, 0.05, 0.05, (0.3, 0.101), 0.0)
    d, ov, pa, pb = distance(a, b)
    assert not ov
    assert abs(d - 0.001) < 1e-6


def test_nested_shapes_overlap_regression():
    """One shape wholly inside another: boundaries never meet, yet they overlap."""
    outer = Superquadric((1.0, 1.0, 1.0), 0.5, 0.5)
    inner = Superquadric((0.1, 0.2, 0.05), 1.0, 1.0, (0.1, 0.1, 0.1))
    d, ov, *_ = distance(outer, inner)
    assert ov and d == 0.0
