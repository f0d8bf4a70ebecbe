"""Sufficient tests that skip exact work in the planner's clearance field are conservative.

Every shortcut here must leave the planner's numbers unchanged: the body-sample pre-filter may
only drop samples the KD-tree would find no boundary sample for, and the column-wise sample
estimate must equal the (n, k, k) formulation it replaced bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from retrieval.planning import _field as field_module
from retrieval.planning import build_roadmap, builtin_scenario
from retrieval.planning._field import ClearanceField
from retrieval.planning._robot import robot_model
from retrieval.validation import pose_rotations
from tests._fixtures_geometry import random_superellipse, random_superquadric


def _random_field(dim, seed, n_obstacles=8, spread=1.0):
    rng = np.random.default_rng(seed)
    make = random_superellipse if dim == 2 else random_superquadric
    shapes = [make(rng, scale=0.4, spread=spread) for _ in range(n_obstacles)]
    lo, hi = -1.5 * np.ones(dim), 1.5 * np.ones(dim)
    robot = robot_model(make(rng, scale=0.25, spread=0.0))
    spacing = robot.r_min / (3.0 if dim == 2 else 1.0)
    return ClearanceField(shapes, 0.0, lo, hi, 0.0, spacing, cap=2.0), robot, rng


def _random_poses(dim, rng, n, field):
    # Around the obstacles' centres, so that many bodies touch or cross a boundary.
    c = field.arr.center[rng.integers(field.m, size=n)]
    P = c + rng.normal(scale=0.35, size=(n, dim))
    if dim == 2:
        R = pose_rotations(np.column_stack([P, rng.uniform(-np.pi, np.pi, n)]), 2)
    else:
        q = rng.normal(size=(n, 4))
        R = pose_rotations(np.column_stack([P, q / np.linalg.norm(q, axis=1)[:, None]]), 3)
    return P, R


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", range(4))
def test_body_sample_prefilter_keeps_every_sample_the_tree_finds(dim, seed):
    field, robot, rng = _random_field(dim, seed)
    P, R = _random_poses(dim, rng, 300, field)
    world = np.einsum("nij,kj->nki", R, robot.body_points) + P[:, None]
    rho = float(np.linalg.norm(robot.body_points, axis=1).max())
    for bound in (robot.r_max, 0.3 * robot.r_max, 2.0 * robot.r_max):
        keep = field._may_have_samples(P, R, robot.body_points, rho, bound)
        e, _ = field.tree.query(world.reshape(-1, dim), k=1, distance_upper_bound=bound)
        found = np.isfinite(e).reshape(keep.shape)
        assert not np.any(found & ~keep), "a sample with a boundary sample in reach was dropped"
        # The filter has teeth: it drops a good share of the samples the tree finds nothing for.
        assert np.sum(~keep) > 0.2 * np.sum(~found)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", range(3))
def test_point_prefilter_keeps_every_point_the_tree_finds(dim, seed):
    from retrieval.planning._prefilter import points_near

    field, _, rng = _random_field(dim, 20 + seed)
    x = field.arr.center[rng.integers(field.m, size=3000)] + rng.normal(size=(3000, dim))
    # With the voxel lists of grown spheres (some points outside the grid) and without.
    flat = field._voxels.flat(x)
    assert np.any(flat < 0) and np.any(flat >= 0)
    for bound in (0.05, 0.3, 1.0):
        e, _ = field.tree.query(x, k=1, distance_upper_bound=bound)
        found = np.isfinite(e)
        for f in (None, flat):
            keep = points_near(field, x, bound, f)
            assert not np.any(found & ~keep), "a point with a boundary sample in reach dropped"
            assert np.sum(~keep) > 0.5 * np.sum(~found)


def _keep_all_points(field, x, bound, flat=None):
    return np.ones(len(x), bool)


def _reference_estimate(field, q, e, j):
    """The (n, k, k) same-obstacle formulation the column-wise estimate replaced."""
    N = len(field.points)
    far = j >= N
    j = np.where(far, 0, j)
    t = np.einsum("nkd,nkd->nk", q[:, None] - field.points[j], field.normals_[j])
    t = np.where(far, np.inf, t)
    est = np.clip(t, 0.0, e)
    ob = np.where(far, -1, field.ids[j])
    same = ob[:, :, None] == ob[:, None, :]
    best = np.where(same, est[:, None, :], -np.inf).max(axis=2)
    kk = np.argmin(best, axis=1)
    r = np.arange(len(q))
    neg = t < 0
    dup = np.any(np.tril(same, -1) & neg[:, None, :], axis=2)
    return best[r, kk], ob[r, kk], neg & ~dup


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("columns_from", [0, 10**9])
def test_columnwise_sample_estimate_equals_the_array_formulation(dim, columns_from, monkeypatch):
    monkeypatch.setattr(field_module, "_COLUMNS_FROM", columns_from)
    field, robot, rng = _random_field(dim, 10 + dim, spread=0.3)
    q = field.arr.center[rng.integers(field.m, size=4000)] + rng.normal(scale=0.4, size=(4000, dim))
    e, j = field.tree.query(q, k=3, distance_upper_bound=0.3)
    rows = j[:, 0] < len(field.points)
    q, e, j = q[rows], e[rows], j[rows]
    got = field._sample_estimate(q, e, j)
    ref = _reference_estimate(field, q, e, j)
    for g, r in zip(got, ref, strict=True):
        np.testing.assert_array_equal(g, r)
    # Without the insideness candidates (full inside tests): the same estimate.
    dist, nearest, none = field._sample_estimate(q, e, j, behind=False)
    assert none is None
    np.testing.assert_array_equal(dist, ref[0])
    np.testing.assert_array_equal(nearest, ref[1])
    # Mixed cases occur: points with candidates of two obstacles and with missing candidates.
    ids = np.where(j < len(field.points), field.ids[np.minimum(j, len(field.points) - 1)], -1)
    assert np.any((ids[:, 0] != ids[:, 1]) & (ids[:, 1] >= 0))
    assert np.any(j[:, 2] == len(field.points))
    assert ref[2].any()


@pytest.mark.parametrize("name", ["paper-narrow-2d", "trap-3d"])
def test_body_clearance_unchanged_by_the_prefilters(name, monkeypatch):
    scn = builtin_scenario(name)
    rm = build_roadmap(scn)
    p = rm.query(scn.start, scn.goal)
    from retrieval.planning._orient import densify_blocks

    pos, rots, _ = densify_blocks(p.raw_poses, scn.dim, rm.step, rm.ang_step)
    f = rm.body_field
    fast = [f.body_clearance(rm.robot, pos, rots, above=a) for a in (None, 0.0)]

    def keep_all(self, P, R, body, rho, bound):
        return np.ones((len(P), len(body)), bool)

    monkeypatch.setattr(ClearanceField, "_may_have_samples", keep_all)
    monkeypatch.setattr(field_module, "points_near", _keep_all_points)
    slow = [f.body_clearance(rm.robot, pos, rots, above=a) for a in (None, 0.0)]
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_array_equal(a, b)


def test_roadmap_clearances_unchanged_by_the_point_prefilter(monkeypatch):
    """complex-3d: its edge samples are batches large enough for the prefilter to run."""
    scn = builtin_scenario("complex-3d")
    calls = []
    real = field_module.points_near

    def counting(f, x, b, flat=None):
        calls.append(len(x))
        return real(f, x, b, flat)

    monkeypatch.setattr(field_module, "points_near", counting)
    fast = build_roadmap(scn).G
    assert calls, "the prefilter did not run: the test has no teeth"
    monkeypatch.setattr(field_module, "points_near", _keep_all_points)
    slow = build_roadmap(scn).G
    assert list(fast.edges) == list(slow.edges)
    for a, b, data in fast.edges(data=True):
        assert data["clearance"] == slow.edges[a, b]["clearance"]
        assert data["nearest"] == slow.edges[a, b]["nearest"]


@pytest.mark.parametrize("dim", [2, 3])
def test_endpoint_separation_test_is_conservative(dim):
    """The support-slab test that skips the exact endpoint query only certifies pairs whose
    exact distance exceeds the threshold (shapes and points)."""
    from retrieval.geometry import SQArray, distances
    from retrieval.planning._connect import _separated
    from tests._fixtures_geometry import random_pairs

    pairs = random_pairs(dim, 150, seed=40 + dim)
    A = SQArray.from_shapes([a for a, _ in pairs])
    B = SQArray.from_shapes([b for _, b in pairs])
    rng = np.random.default_rng(dim)
    P = SQArray.points(B.center + rng.normal(scale=0.5, size=B.center.shape))
    certified = 0
    for other in (B, P):
        exact = distances(A, other).distance
        for above in (0.0, 0.05):
            for i in range(len(A)):
                idx = np.array([i])
                if _separated(A.take(idx), other.take(idx), [above]):
                    certified += 1
                    assert exact[i] > above
    assert 50 < certified < 4 * len(A) - 50  # both outcomes occur
