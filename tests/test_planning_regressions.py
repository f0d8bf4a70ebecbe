"""Regressions pinned while speeding up the planner: unbounded corner cuts, goal symmetry, and
the equivalence of every fast path with the code it replaces."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from retrieval.planning import build_roadmap, builtin_scenario, plan
from retrieval.planning._pathing import _MAX_CUT_DEPTH, _PathMixin
from retrieval.validation import pose_rotations


def test_pillars_trial_corner_cuts_stay_bounded_regression(monkeypatch):
    """pillars-3d benchmark trials 1 and 4 (seed 0) failed on the 10 s time limit: a corner cut
    replaced a vertex by two new ones, each cut again without end (7804 cuts, 30 s in the
    orientation stage). Cut lineages are now at most ``_MAX_CUT_DEPTH`` deep."""
    from retrieval.benchmark import trial_scenarios

    scn = trial_scenarios(builtin_scenario("pillars-3d"), 2, seed=0)[1]
    sizes = []
    real_realize, real_cut = _PathMixin._realize, _PathMixin._cut

    def realize(self, W, *a, **k):
        sizes.append([len(W), len(W)])
        return real_realize(self, W, *a, **k)

    def cut(self, W, *a, **k):
        ok = real_cut(self, W, *a, **k)
        sizes[-1][1] = max(sizes[-1][1], len(W))
        return ok

    monkeypatch.setattr(_PathMixin, "_realize", realize)
    monkeypatch.setattr(_PathMixin, "_cut", cut)
    p = plan(scn, time_limit=30.0)
    assert p.status == "success", p.message
    assert p.check.ok
    # Each corner becomes at most 2**depth corners (before the fix: hundreds).
    for n0, n_max in sizes:
        assert n_max <= 2**_MAX_CUT_DEPTH * n0, (n0, n_max)


def _last_turn_2d(rows):
    d = np.abs(np.diff(rows[:, 2]))
    moved = np.linalg.norm(np.diff(rows[:, :2], axis=0), axis=1) > 0
    # The turn in place at the goal: rows after the last translation.
    k = int(np.flatnonzero(moved)[-1]) + 1 if moved.any() else 0
    return float(d[k:].sum()), rows[k, 2]


@pytest.mark.parametrize("offset", [np.pi - 0.3, -np.pi + 0.25, 2 * np.pi + 0.2])
def test_goal_heading_is_matched_modulo_half_turn_2d_regression(offset):
    """The 2D goal heading was matched modulo 2 pi: a goal half a turn from the arrival
    heading made the body spin almost pi at the goal, though it is the same occupied set."""
    scn = builtin_scenario("t-block-2d")
    free = plan(scn, smoothing=False, shortcut=False)
    assert free.status == "success"
    arrive = float(free.raw_poses[-1, 2])
    goal = arrive + offset
    p = plan(scn.replace(goal=(*scn.goal[:2], goal)), smoothing=False, shortcut=False)
    assert p.status == "success", p.message
    turn, before = _last_turn_2d(p.raw_poses)
    nearest = np.min(np.abs(before - (goal + np.pi * np.arange(-4, 5))))
    assert turn <= nearest + 1e-9
    assert turn <= np.pi / 2 + 1e-9


def test_goal_orientation_is_matched_modulo_body_symmetry_3d_regression():
    """3D goals were slerped to as given: a goal a half turn about the body's own axis from the
    arrival orientation (the same occupied set) made the drone turn by pi at the goal."""
    scn = builtin_scenario("trap-3d")
    free = plan(scn, smoothing=False, shortcut=False)
    assert free.status == "success"
    R_arrive = Rotation.from_quat(free.raw_poses[-1, 3:])
    half = Rotation.from_rotvec(np.pi * R_arrive.as_matrix()[:, 0])  # about a body axis
    goal = (half * R_arrive * Rotation.from_rotvec([0.0, 0.0, 0.1])).as_quat()
    p = plan(scn.replace(goal=(*scn.goal[:3], *goal)), smoothing=False, shortcut=False)
    assert p.status == "success", p.message
    rows = p.raw_poses
    R_prev, R_last = Rotation.from_quat(rows[-2, 3:]), Rotation.from_quat(rows[-1, 3:])
    turn = (R_prev.inv() * R_last).magnitude()
    G = Rotation.from_quat(goal).as_matrix()
    flips = [np.diag(f) for f in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))]
    nearest = min((R_prev.inv() * Rotation.from_matrix(G @ F)).magnitude() for F in flips)
    assert turn <= nearest + 1e-6
    assert turn < 0.5  # the 0.1 rad twist plus the arrival turn, not a half turn


@pytest.mark.parametrize("name", ["paper-narrow-2d", "trap-3d"])
def test_body_clearance_prefilter_keeps_every_decision(name):
    """``above=t`` skips the body samples of poses far from everything: every ``> t`` decision
    is the same as without the filter, and no value is raised."""
    scn = builtin_scenario(name)
    rm = build_roadmap(scn)
    rng = np.random.default_rng(3)
    d = scn.dim
    n = 400
    pos = scn.lower + rng.uniform(size=(n, d)) * (scn.upper - scn.lower)
    if d == 2:
        rows = np.column_stack([pos, rng.uniform(-np.pi, np.pi, n)])
    else:
        rows = np.column_stack([pos, Rotation.random(n, random_state=4).as_quat()])
    P, R = rows[:, :d], pose_rotations(rows, d)
    full = rm.body_field.body_clearance(rm.robot, P, R)
    centre_inside = rm.body_field.core_distance(P)[0] < 0
    for t in (0.0, 0.3 * rm.robot.r_min):
        fast = rm.body_field.body_clearance(rm.robot, P, R, above=t)
        np.testing.assert_array_equal(fast > t, full > t)
        # Values at or below t are unchanged, except that a centre inside an obstacle now
        # reports its (deeper) penetration.
        low = (full <= t) & ~centre_inside
        np.testing.assert_allclose(fast[low], full[low], rtol=0, atol=1e-12)
        assert np.all(fast <= full + 1e-12)
    assert np.any(full > 0.3 * rm.robot.r_min) and np.any(full <= 0.0)


@pytest.mark.parametrize("n_weights", [10, 40, 80])
def test_cholesky_imitation_equals_the_library_imitation(n_weights):
    """The DMP weights solved by Cholesky equal movement_primitives' pinv solution."""
    from movement_primitives.dmp import DMP

    from retrieval.planning._smooth import _imitate

    rng = np.random.default_rng(n_weights)
    T = np.linspace(0.0, 1.0, 60)
    Y = np.cumsum(rng.normal(size=(60, 4)), axis=0)
    a = DMP(4, execution_time=1.0, dt=1 / 59, n_weights_per_dim=n_weights)
    a.imitate(T, Y, regularization_coefficient=1e-8)
    b = DMP(4, execution_time=1.0, dt=1 / 59, n_weights_per_dim=n_weights)
    _imitate(b, T, Y, 1e-8)
    _, ya = a.open_loop()
    _, yb = b.open_loop()
    assert np.abs(ya - yb).max() <= 1e-7 * np.abs(Y).max()


def test_t_junction_edges_are_split():
    from retrieval.planning._graph import _split_t_junctions

    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [0.4, 0.0], [0.7, 1e-9], [0.5, 0.3]])
    E = {(0, 1): {7}, (2, 4): set(), (3, 4): set()}
    out = _split_t_junctions(nodes, E, 1e-6)
    # Nodes 2 and 3 lie on edge (0, 1): it becomes the chain 0-2-3-1 with its plane tag.
    assert set(out) == {(0, 2), (2, 3), (1, 3), (2, 4), (3, 4)}
    assert out[(0, 2)] == out[(2, 3)] == out[(1, 3)] == {7}
    # Node 4, 0.3 off the edge, is not inserted; a node within the tolerance (node 3) is.
    far = _split_t_junctions(nodes[[0, 1, 4]], {(0, 1): {7}}, 1e-6)
    assert far == {(0, 1): {7}}


def test_t_junction_route_along_the_wall_is_found_regression():
    """Shelf scene whose exit runs along a side wall, through a cell vertex lying on the
    middle of a neighbouring cell's edge: it was reported as 'passage too narrow' (a 2.6 mm
    gap elsewhere) while A* and RRT-Connect found validated paths."""
    from retrieval.scenario import load_scenario
    from retrieval.validation import check_path
    from tests._fixtures_planning import SHELF_T_JUNCTION, independent_check_2d

    scn = load_scenario(SHELF_T_JUNCTION)
    p = plan(scn)
    assert p.status == "success", p.message
    assert check_path(scn, p.poses).ok
    assert independent_check_2d(scn, p.poses)[0]
