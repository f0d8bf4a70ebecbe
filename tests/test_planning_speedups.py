"""The query-side fast paths compute what the straightforward code computes.

Each test pins one rewrite against an independent or library reference: the closed-form DMP
against movement_primitives, the column-layout support mapping and quaternion slerp against
scipy/the closed-form formulas, the lockstep certified minima against separate runs, the
warm-started batched GJK against cold starts, and repeated queries against a graph that must
come back unchanged.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from retrieval.errors import ValidationError
from retrieval.geometry import (
    SQArray,
    Superellipse,
    Superquadric,
    distances,
    point_distances,
    support_local,
)
from retrieval.planning import build_roadmap, builtin_scenario
from retrieval.validation import body_clearances, check_path, densify, pose_rotations
from tests._fixtures_geometry import random_superellipse, random_superquadric


def _random_shapes(dim, n, seed):
    rng = np.random.default_rng(seed)
    make = random_superellipse if dim == 2 else random_superquadric
    return [make(rng) for _ in range(n)]


@pytest.mark.parametrize("dim", [2, 3])
def test_support_points_and_values_match_the_closed_form(dim):
    shapes = _random_shapes(dim, 200, seed=dim)
    S = SQArray.from_shapes(shapes)
    u = np.random.default_rng(5).normal(size=(len(S), dim))
    # Reference: support_local of the scaled local direction, mapped back to the world.
    w = np.einsum("nij,ni->nj", S.rotation, u) * S.axes
    h_loc, y = support_local(w, S.eps)
    ref = np.einsum("nij,nj->ni", S.rotation, y * S.axes) + S.center
    np.testing.assert_allclose(S.support(u), ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    h = S.support_values(u)
    np.testing.assert_allclose(h, h_loc + np.einsum("nd,nd->n", u, S.center), atol=1e-12)
    # The support value is attained by the support point.
    np.testing.assert_allclose(h, np.einsum("nd,nd->n", u, S.support(u)), atol=1e-11)


@pytest.mark.parametrize("dim", [2, 3])
def test_warm_started_gjk_agrees_with_the_cold_start(dim):
    shapes = _random_shapes(dim, 240, seed=10 + dim)
    A, B = shapes[:120], shapes[120:]
    cold = distances(A, B)
    # Warm start from perturbed normals (the check uses a nearby pose's normal).
    rng = np.random.default_rng(dim)
    init = -cold.normal + 0.2 * rng.normal(size=cold.normal.shape)
    warm = distances(A, B, init=init)
    np.testing.assert_array_equal(warm.overlap, cold.overlap)
    size = np.maximum(SQArray.from_shapes(A).size, SQArray.from_shapes(B).size)
    # Both are certified to 1e-8 of the size: they agree within the two brackets.
    assert np.all(np.abs(warm.distance - cold.distance) <= 2e-8 * size + warm.gap + cold.gap)
    with pytest.raises(ValidationError) as e:
        distances(A, B, init=np.zeros((3, dim)))
    assert e.value.field == "init"


@pytest.mark.parametrize("dim", [2, 3])
def test_grouped_gjk_keeps_each_group_minimum(dim):
    """check_path asks only for each pose's nearest obstacle: rows provably farther than
    another row of their group stop early, their lower bounds stay certified and every
    group's minimum is the one of the full run."""
    shapes = _random_shapes(dim, 300, seed=20 + dim)
    A, B = shapes[:150], shapes[150:]
    groups = np.repeat(np.arange(30), 5)
    full = distances(A, B)
    part = distances(A, B, groups=groups)
    lo_full = full.distance - full.gap
    lo_part = part.distance - part.gap
    assert np.all(lo_part <= full.distance + 1e-12)  # still lower bounds
    np.testing.assert_array_equal(
        np.minimum.reduceat(lo_part, np.arange(0, 150, 5)),
        np.minimum.reduceat(lo_full, np.arange(0, 150, 5)),
    )
    np.testing.assert_array_equal(
        np.minimum.reduceat(part.distance, np.arange(0, 150, 5)),
        np.minimum.reduceat(full.distance, np.arange(0, 150, 5)),
    )
    size = np.maximum(SQArray.from_shapes(A).size, SQArray.from_shapes(B).size)
    assert np.any(part.gap > 1e-8 * size)  # some rows did stop early
    with pytest.raises(ValidationError) as e:
        distances(A, B, groups=groups[::-1])
    assert e.value.field == "groups"


def test_points_as_zero_axis_shapes_give_point_distances():
    """check_path batches point clearances with body pairs: a point is the SQ with zero
    semi-axes, whose GJK distance equals ``point_distances``."""
    shapes = _random_shapes(2, 50, seed=3)
    pts = np.random.default_rng(1).uniform(-3, 3, (50, 2))
    got = distances(SQArray.from_shapes(shapes), SQArray.points(pts)).distance
    ref = np.array([point_distances([s], p[None])[0, 0] for s, p in zip(shapes, pts, strict=True)])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-7)
    # Concatenated batches keep their rows in order.
    both = SQArray.concat(SQArray.from_shapes(shapes[:20]), SQArray.points(pts[:30]))
    assert len(both) == 50
    np.testing.assert_array_equal(both.center[20:], pts[:30])
    np.testing.assert_array_equal(both.axes[:20], SQArray.from_shapes(shapes[:20]).axes)


def test_slerp_densify_and_angles_equal_scipy():
    from retrieval.validation import _segment_angles

    rng = np.random.default_rng(2)
    q = Rotation.random(6, random_state=3).as_quat()
    q[3] = -q[2]  # the same rotation as its neighbour, opposite sign: no turn
    P = np.column_stack([rng.uniform(0, 1, (6, 3)), q])
    D = densify(P, 3, 0.01, np.deg2rad(2.0))
    R = Rotation.from_quat(P[:, 3:])
    rel = (R[:-1].inv() * R[1:]).as_rotvec()
    # Reference slerp per segment: every densified rotation lies on its segment's geodesic.
    ang = _segment_angles(D, 3)
    np.testing.assert_allclose(
        ang,
        (Rotation.from_quat(D[:-1, 3:]).inv() * Rotation.from_quat(D[1:, 3:])).magnitude(),
        atol=1e-12,
    )
    assert ang.max() <= np.deg2rad(2.0) + 1e-12
    total = np.linalg.norm(rel, axis=1).sum()
    assert ang.sum() == pytest.approx(total, abs=1e-9)
    np.testing.assert_allclose(D[-1], P[-1])
    assert np.isfinite(D).all()


def test_zero_quaternion_is_a_typed_error():
    # The slerp is written out (no scipy Rotation to reject it): a zero quaternion must not
    # turn into NaN poses that no distance could flag.
    P = np.array([[0, 0, 0, 0, 0, 0, 1.0], [1, 0, 0, 0, 0, 0, 0.0]])
    with pytest.raises(ValidationError) as e:
        densify(P, 3)
    assert e.value.field == "poses"


def test_lockstep_certified_minima_equal_separate_runs():
    from retrieval.validation import _certified_minima, _certified_minimum

    rng = np.random.default_rng(4)
    n = 400
    s1 = np.r_[0.0, np.cumsum(rng.uniform(0, 0.01, n - 1))]
    s2 = np.r_[0.0, np.cumsum(rng.uniform(0, 0.02, n - 1))]
    f1 = 0.05 + 0.5 * np.abs(np.sin(s1 * 7.0)) * 0.2
    f2 = 0.03 + 0.2 * np.abs(np.cos(s2 * 3.0)) * 0.2
    calls = []

    def joint(idx):
        calls.append([i.copy() for i in idx])
        return [f1[idx[0]], f2[idx[1]]]

    (v1, l1), (v2, l2) = _certified_minima(n, [s1, s2], joint, 1e-4, 10)
    a1, b1 = _certified_minimum(n, s1, lambda i: f1[i], 1e-4, 10)
    a2, b2 = _certified_minimum(n, s2, lambda i: f2[i], 1e-4, 10)
    np.testing.assert_array_equal(v1, a1)
    np.testing.assert_array_equal(v2, a2)
    np.testing.assert_array_equal(l1, b1)
    np.testing.assert_array_equal(l2, b2)
    assert len(calls) >= 2  # more than the anchor round
    # The lower bounds hold and the minima are exact to the tolerance.
    assert np.all(l1 <= f1 + 1e-15) and np.all(l2 <= f2 + 1e-15)
    assert abs(np.nanmin(v1) - f1.min()) <= 1e-4 and abs(np.nanmin(v2) - f2.min()) <= 1e-4


def test_check_path_point_and_body_minima_equal_brute_force_3d():
    robot = Superquadric((0.3, 0.2, 0.1), 0.6, 1.0)
    obs = (
        Superquadric((0.4, 0.25, 1.0), 0.3, 0.5, center=(1.0, 0.3, 1.0)),
        Superquadric((0.3, 0.3, 0.3), 1.2, 0.4, center=(1.2, 1.7, 1.0)),
        Superquadric((0.2, 0.6, 0.25), 0.2, 1.5, center=(2.2, 1.0, 0.35)),
    )
    from retrieval.scenario import Scenario

    start = (0.3, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    goal = (2.7, 1.0, 1.0, *Rotation.from_rotvec([0.3, 0.8, 0.2]).as_quat())
    scn = Scenario("t3", 3, (0, 0, 0), (3, 2, 2), robot, start, goal, obs)
    poses = np.array([start, (1.6, 1.05, 1.0, *Rotation.from_rotvec([0, 0, 0.7]).as_quat()), goal])
    chk = check_path(scn, poses, max_step=0.01)
    D = densify(poses, 3, 0.01, np.deg2rad(0.5))
    body = body_clearances(robot, obs, D, 3).min(axis=1)
    pt = point_distances(obs, D[:, :3]).min(axis=1)
    assert chk.ok and chk.n_checked == len(D)
    assert abs(chk.min_body_clearance - body.min()) <= chk.certified_tol
    assert abs(chk.min_point_clearance - pt.min()) <= chk.certified_tol
    # The workspace test: a pose pushed through the ceiling is caught.
    high = poses.copy()
    high[1, 2] = 1.95
    bad = check_path(scn, high, max_step=0.01)
    assert not bad.ok and "workspace" in bad.reason


@pytest.mark.parametrize("n_weights", [10, 33, 80])
@pytest.mark.parametrize("n_dims", [3, 6])
def test_closed_form_dmp_rollout_equals_movement_primitives(n_weights, n_dims):
    from movement_primitives.dmp import DMP

    from retrieval.planning._smooth import _dmp_fit, _dmp_rollout

    rng = np.random.default_rng(n_weights + n_dims)
    T = np.linspace(0.0, 1.0, 60)
    Y = np.cumsum(rng.normal(size=(60, n_dims)), axis=0)
    ref = DMP(n_dims, execution_time=1.0, dt=1 / 59, n_weights_per_dim=n_weights)
    ref.imitate(T, Y, regularization_coefficient=1e-8)
    _, y_ref = ref.open_loop()
    y = _dmp_rollout(_dmp_fit(T, Y, n_weights, 1e-8), Y[0], Y[-1], 60)
    assert y.shape == (60, n_dims)
    assert np.abs(y - y_ref[:60]).max() <= 1e-7 * np.abs(Y).max()


def test_shared_pose_evaluation_keeps_the_body_check_decisions():
    """Consecutive pose pairs share their joint pose; evaluating it once must flag the same
    samples (and so the same pairs) as evaluating every densified sample."""
    scn = builtin_scenario("maze-2d")
    rm = build_roadmap(scn)
    p = rm.query(scn.start, scn.goal)
    rows = p.raw_poses
    from retrieval.planning._orient import densify_blocks

    pos, rots, pair = densify_blocks(rows, 2, rm.step, rm.ang_step)
    for tol in (0.0, 0.3 * rm.robot.r_min, 0.9 * rm.robot.r_min):
        full = rm.body_field.body_clearance(rm.robot, pos, rots, above=tol) > tol
        ok, pr = rm._body_ok(rows, tol)
        np.testing.assert_array_equal(pr, pair)
        np.testing.assert_array_equal(ok, full)
    assert not full.all()  # the largest tolerance flags samples: the test has teeth


def _graph_state(G):
    return [(n, list(G.adj[n].items())) for n in G.nodes]


@pytest.mark.parametrize("name", ["paper-narrow-2d", "blocked-gap-2d", "pillars-3d"])
def test_queries_restore_the_roadmap_and_repeat_exactly(name):
    scn = builtin_scenario(name)
    rm = build_roadmap(scn)
    before = _graph_state(rm.G_free)
    first = rm.query(scn.start, scn.goal)
    assert _graph_state(rm.G_free) == before
    # A query stopped by its time limit mid-way also leaves the graph as built.
    stopped = rm.query(scn.start, scn.goal, time_limit=1e-4)
    assert stopped.reason == "time_limit"
    assert _graph_state(rm.G_free) == before
    again = rm.query(scn.start, scn.goal)
    assert (again.status, again.reason, again.smoothing) == (
        first.status,
        first.reason,
        first.smoothing,
    )
    np.testing.assert_array_equal(again.poses, first.poses)
    if first.ok:
        # The plan is certified by the exact check on its own.
        chk = check_path(scn, first.poses, max_step=rm.options.max_step)
        assert chk.ok


@pytest.mark.parametrize("box", [False, True])
def test_body_wall_bound_leaves_values_unchanged_near_walls(box):
    """The sampled wall distance is skipped only where a pose's centre is too far from every
    wall for it to be the minimum: no pose may end up above its sampled wall distance. The
    box-like robot's corners lie beyond its longest semi-axis (the bound must cover them)."""
    from retrieval.planning._robot import robot_model

    scn = builtin_scenario("paper-narrow-2d")
    rm = build_roadmap(scn)
    f = rm.body_field
    rob = robot_model(Superellipse(0.03, 0.02, 0.1)) if box else rm.robot
    rng = np.random.default_rng(0)
    n = 400
    th = rng.uniform(-np.pi, np.pi, n)
    P = np.column_stack(
        [
            rng.uniform(scn.lower[0], scn.upper[0], n),
            scn.lower[1] + rng.uniform(0.0, 2.5 * rob.r_max, n),
        ]
    )
    R = pose_rotations(np.column_stack([P, th]), 2)
    world = np.einsum("nij,kj->nki", R, rob.body_points) + P[:, None]
    wall = np.minimum(world.min(axis=1) - f.lower, f.upper - world.max(axis=1)).min(axis=1)
    for above in (None, 0.0, 0.5 * rob.r_min):
        c = f.body_clearance(rob, P, R, above=above)
        assert np.all(c <= wall)
        # The wall decides many of these poses (the test is not vacuous).
        assert np.sum(c == wall) > n // 10
