"""Execution speed-ups keep what the simulator reports (issue 19).

* the box-prefiltered contact sample equals the every-pair reference at every step;
* the held object driven into a neighbour, grazing it, or passing it 1 mm away: the same
  contacts at the adaptive step (kinematic waypoints, then coarse steps where nothing is close)
  and at the 1/240 s step;
* coarse steps and kinematic waypoints are taken only after a sample with no contact and
  everything clear; the kinematic waypoints' motion bound holds for the links' points as
  PyBullet moves them;
* the path IK (Newton on the numpy chain) reaches the poses the PyBullet solver reaches;
* a reused simulator gives bit-identical physics to a fresh one; the shipped observation pose
  is the searched one.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import robots
import robots._sim as sim_mod
from robots._ik import REST_POSE, TCP_LINK, IKSolver, tool_down_matrices, tool_down_quat
from robots._world import arm_base_pose
from tests._fixtures_robots import corridor_scene, straight_path

pb = pytest.importorskip("pybullet")

# corridor_scene(dy): the true clearance of the carried footprint to the block along
# straight_path is dy - 0.0385 m (exact distances, retrieval.validation.body_clearances).
DY_CLEAR_1MM = 0.0395
DY_OVERLAP_HALF_MM = 0.0380


def _summary(rep):
    first = rep.contacts[0] if rep.contacts else None
    return {
        "bodies": sorted({(c["body_a"], c["body_b"]) for c in rep.contacts}),
        "first": None if first is None else (first["body_a"], first["body_b"], first["step"]),
        "success": rep.success,
    }


@pytest.fixture
def spy_samples(monkeypatch):
    """Record (step length, min distance, shelf distance, hits) of every contact sample, and
    check each against the every-pair reference of the same state."""
    log = []
    orig = sim_mod._ContactMonitor.sample

    def sample(self, h):
        out = orig(self, h)
        ref = self.sim._contacts_now(self.target, self.others)
        assert out[:3] == ref[:3]
        assert out[3] == ref[3]
        log.append((h, *out))
        return out

    monkeypatch.setattr(sim_mod._ContactMonitor, "sample", sample)
    return log


def test_driving_into_a_neighbour_reports_the_contact_and_the_push(spy_samples):
    sc = corridor_scene(0.0)
    reps = {}
    for coarse in (True, False):
        with robots.Simulation(sc, coarse=coarse) as sim:
            reps[coarse] = sim.execute_se2_path(straight_path(sc), speed=0.1)
    for rep in reps.values():
        assert not rep.success and rep.contacts
        assert {(c["body_a"], c["body_b"]) for c in rep.contacts} == {("target", "block")}
        assert rep.displacements["block"] > 5e-3 and rep.min_clearance < 0
    fast, fine = reps[True], reps[False]
    # The same first contact, at the same simulated instant: the physics steps at the fine
    # rate from COARSE_CLEARANCE on. (How often a pushed block loses and regains contact
    # afterwards differs between any two integrations of the push, 85-93 episodes here.)
    for key in ("body_a", "link_a", "body_b", "step", "time"):
        assert fast.contacts[0][key] == fine.contacts[0][key]
    assert fast.displacements["block"] == pytest.approx(fine.displacements["block"], rel=0.1)
    # Every sampled state agreed with the every-pair reference (spy_samples); near and in
    # contact the physics stepped at the fine step only.
    _assert_coarse_only_when_clear(spy_samples, 1 / 240)


def _assert_coarse_only_when_clear(log, dt):
    for prev, cur in zip(log, log[1:], strict=False):
        if cur[0] > dt * 1.5:  # a coarse step: the sample before it was clear
            _, d, _, dshelf, hits = prev
            assert not hits
            assert d > sim_mod.COARSE_CLEARANCE and dshelf > sim_mod.COARSE_CLEARANCE


@pytest.mark.parametrize(
    "dy, touches", [(DY_OVERLAP_HALF_MM, True), (DY_CLEAR_1MM, False)], ids=["graze", "miss"]
)
def test_grazing_and_near_miss_are_the_same_at_both_rates(spy_samples, dy, touches):
    sc = corridor_scene(dy)
    reps = {}
    for coarse in (True, False):
        with robots.Simulation(sc, coarse=coarse) as sim:
            reps[coarse] = sim.execute_se2_path(straight_path(sc, x_end=0.50), speed=0.1)
    fast, fine = reps[True], reps[False]
    assert _summary(fast)["bodies"] == _summary(fine)["bodies"]
    assert bool(fast.contacts) == bool(fine.contacts) == touches
    if touches:
        for key in ("body_a", "link_a", "body_b", "step", "time"):
            assert fast.contacts[0][key] == fine.contacts[0][key]
    else:
        # 1 mm of clearance is measured as 1 mm at either rate (the step is fine near it).
        assert abs(fast.min_clearance - 0.001) < 5e-4
        assert abs(fast.min_clearance - fine.min_clearance) < 2e-4
        assert fast.success and fine.success
    _assert_coarse_only_when_clear(spy_samples, 1 / 240)


def test_free_carrying_motion_takes_fewer_physics_steps_and_tracks_as_closely():
    sc = corridor_scene(0.07)
    reps = {}
    for coarse in (True, False):
        with robots.Simulation(sc, coarse=coarse) as sim:
            reps[coarse] = sim.execute_se2_path(straight_path(sc, x_end=0.50), speed=0.1)
    fast, fine = reps[True], reps[False]
    assert fast.n_steps == fine.n_steps  # the same simulated time, in steps of 1/240 s
    assert fast.extra["physics_steps"] < 0.75 * fine.extra["physics_steps"]
    assert fine.extra["coarse_steps"] == 0
    assert fast.success and fine.success and not fast.contacts
    assert abs(fast.min_clearance - fine.min_clearance) < 2e-4
    for key in ("tracking_error_mm", "target_tracking_error_mm"):
        assert fast.__dict__[key]["max"] < fine.__dict__[key]["max"] + 0.1
    np.testing.assert_allclose(fast.target_final_pose[:2], fine.target_final_pose[:2], atol=2e-4)


@pytest.mark.parametrize("coarse", [True, False], ids=["adaptive", "fine"])
def test_prefiltered_sample_equals_the_every_pair_reference_in_clutter(spy_samples, coarse):
    sc = robots.generate_scene(2)
    t = sc.target_object.footprint
    # A short move and a turn in place among the neighbours, then the settle.
    path = np.array(
        [[*t.center, t.theta], [t.center[0] + 0.02, t.center[1], t.theta + 0.3]], dtype=float
    )
    with robots.Simulation(sc, coarse=coarse) as sim:
        rep = sim.execute_se2_path(path, settle_time=0.2)
    # Each sample was compared in the spy: fine steps, and with the adaptive step coarse
    # steps and kinematic waypoints (the settle, far from everything, is one).
    assert len(spy_samples) > (50 if coarse else 100)
    assert (rep.extra["kinematic_waypoints"] > 0) == coarse


def test_kinematic_waypoints_take_no_physics_where_everything_is_clear():
    sc = corridor_scene(0.07)
    with robots.Simulation(sc) as sim:
        rep = sim.execute_se2_path(straight_path(sc, x_end=0.50), speed=0.1)
    # Most waypoints far from the block (31 mm) are placed, not stepped.
    assert rep.extra["kinematic_waypoints"] > 0.7 * rep.n_waypoints
    assert rep.extra["physics_steps"] < 0.1 * rep.n_steps
    assert rep.success and not rep.contacts


def test_waypoint_motion_bound_holds_for_the_points_pybullet_moves():
    # Brute force: points fixed in each link (its box corners and random points within the
    # bound's reach), moved by PyBullet's own forward kinematics from one waypoint to the
    # next, never travel farther than the bound (nor vertically farther than its vertical
    # bound).
    sc = corridor_scene(0.07)
    rng = np.random.default_rng(7)
    with robots.Simulation(sc) as sim:
        p, cid = sim._p, sim.cid
        t = sc.target_object.footprint
        z = sc.shelf.z_board + sc.target_object.height + sim_mod.CARRY_LIFT
        r0 = sim.ik.solve([*t.center, z], tool_down_quat(t.theta), seed=REST_POSE)
        sim._set_arm(r0.q)
        n = 40
        pos = np.c_[
            t.center[0] + np.cumsum(rng.uniform(0, 2e-3, n)),
            t.center[1] + np.cumsum(rng.uniform(-1e-3, 1e-3, n)),
            np.full(n, z),
        ]
        th = t.theta + np.cumsum(rng.uniform(-0.0175, 0.0175, n))
        res, jumps = sim.ik.solve_path(pos, tool_down_matrices(th), r0.q)
        target = sim.bodies["target"]
        move, move_z = sim._waypoint_moves(r0.q, res, jumps, 0.25, target)
        # The bound's reach per link, recomputed the same way: points within it are covered.
        links = [j for j in sim.arm_links if j >= 0]
        qs = [r0.q] + [r.q for r in res]

        def frames(q):
            sim._set_arm(q)
            out = []
            for f in range(7):
                ls = p.getLinkState(sim.arm, f, computeForwardKinematics=True, physicsClientId=cid)
                out.append((np.array(ls[4]), Rotation.from_quat(ls[5]).as_matrix()))
            return out

        sim._set_arm(r0.q)
        pts = {}
        F0 = frames(r0.q)
        for j in links:
            f = min(j, 6)
            lo, hi = p.getAABB(sim.arm, j, physicsClientId=cid)
            corners = np.array(np.meshgrid(*zip(lo, hi, strict=True))).reshape(3, -1).T
            o, R = F0[f]
            local = (corners - o) @ R  # in the link frame
            pts.setdefault(f, []).append(local)
        for f in pts:
            local = np.concatenate(pts[f])
            reach = np.linalg.norm(local, axis=1).max()
            u = rng.normal(size=(200, 3))
            u *= (reach * rng.uniform(0, 1, (200, 1)) ** (1 / 3)) / np.linalg.norm(u, axis=1)[
                :, None
            ]
            pts[f] = np.concatenate([local, u])
        prev = F0
        for k in range(1, len(qs)):
            cur = frames(qs[k])
            for f, local in pts.items():
                a = prev[f][0] + local @ prev[f][1].T
                b = cur[f][0] + local @ cur[f][1].T
                d = b - a
                assert np.linalg.norm(d, axis=1).max() <= move[k - 1, f] + 1e-7
                assert np.abs(d[:, 2]).max() <= move_z[k - 1, f] + 1e-7
            prev = cur
        assert move.max() < 0.01  # waypoints 2 mm apart move no link point by a centimetre


def test_motor_gain_keeps_the_error_decay_per_second():
    assert sim_mod.motor_gain(1 / 240) == sim_mod.MOTOR_GAIN_240
    g2 = sim_mod.motor_gain(1 / 120)
    assert (1 - g2) == pytest.approx((1 - sim_mod.MOTOR_GAIN_240) ** 2)


# -- inverse kinematics ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def ik():
    with IKSolver(*arm_base_pose(robots.ShelfSpec())) as solver:
        yield solver


def test_numpy_chain_matches_pybullet_forward_kinematics(ik):
    rng = np.random.default_rng(3)
    Q = rng.uniform(-2.0, 2.0, (10, 7))
    O, Rs = ik.kin.frames(Q)
    for q, o, rs in zip(Q, O, Rs, strict=True):
        for link in (6, TCP_LINK, 10):
            x, R = ik.kin.fk(q, link)
            pos, quat = ik.fk(q, link)
            assert np.abs(x - pos).max() < 1e-6
            assert np.abs(R - Rotation.from_quat(quat).as_matrix()).max() < 1e-6
        # Every joint link's frame, for all joint vectors at once.
        for link in range(7):
            pos, quat = ik.fk(q, link)
            assert np.abs(o[link] - pos).max() < 1e-6
            assert np.abs(rs[link] - Rotation.from_quat(quat).as_matrix()).max() < 1e-6
    # The Jacobian is the derivative of the chain.
    q = rng.uniform(-2.0, 2.0, 7)
    x, R, J = ik.kin.fk_jacobian(q)
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = 1e-7
        x2, R2 = ik.kin.fk(q + dq)
        np.testing.assert_allclose((x2 - x) / 1e-7, J[:3, j], atol=1e-5)


def test_path_ik_reaches_the_poses_of_the_pybullet_solver(ik):
    shelf = robots.ShelfSpec()
    z = shelf.z_board + 0.333
    n = 150
    xs = np.linspace(0.05, 0.5, n)
    ys = -0.12 + 0.05 * np.sin(np.linspace(0, 3, n))
    th = np.linspace(0.0, np.pi / 2, n)
    r0 = ik.solve([xs[0], ys[0], z], tool_down_quat(th[0]), seed=REST_POSE)
    res, jumps = ik.solve_path(np.c_[xs, ys, np.full(n, z)], tool_down_matrices(th), r0.q)
    assert len(res) == n and all(r.ok for r in res)
    assert max(jumps) < 0.05  # continuous: no branch switch
    q_prev = r0.q
    for k, r in enumerate(res):
        pos, _ = ik.fk(r.q)  # checked with PyBullet's own forward kinematics
        assert np.linalg.norm(pos - [xs[k], ys[k], z]) < 1e-6
        ref = ik.solve([xs[k], ys[k], z], tool_down_quat(th[k]), seed=q_prev)
        q_prev = ref.q
        # Same self-motion branch as the PyBullet solver, within a few milliradians.
        assert np.abs(ref.q - r.q).max() < 5e-3


# -- reuse -------------------------------------------------------------------------------------
def test_reused_simulator_gives_the_physics_of_a_fresh_one():
    def run(sim, sc):
        rep = sim.execute_se2_path(straight_path(sc), speed=0.1)
        return (
            len(rep.contacts),
            rep.min_clearance,
            rep.displacements,
            rep.target_final_pose,
            rep.n_steps,
        )

    a, other = corridor_scene(0.0), robots.generate_scene(3)
    with robots.Simulation(a) as sim:
        fresh = run(sim, a)
    sim_mod.set_reuse(True)
    try:
        with sim_mod.shared_simulation(other) as sim:
            t = other.target_object.footprint
            sim.execute_se2_path(
                np.array([[*t.center, t.theta], [t.center[0] + 0.03, t.center[1], t.theta]])
            )
            cid = sim.cid
        with sim_mod.shared_simulation(a) as sim:
            assert sim.cid == cid  # the same client, reset
            reused = run(sim, a)
    finally:
        sim_mod.set_reuse(False)
    assert reused == fresh


def test_failed_episode_does_not_leave_its_simulator_for_the_next():
    sim_mod.set_reuse(True)
    try:
        with pytest.raises(RuntimeError), sim_mod.shared_simulation(corridor_scene()) as sim:
            cid = sim.cid
            raise RuntimeError("episode failed")
        assert not sim_mod._REUSE["sims"]
        with sim_mod.shared_simulation(corridor_scene()) as sim:
            assert sim.cid is not None
    finally:
        sim_mod.set_reuse(False)
    assert cid is not None


def test_shipped_observation_pose_is_the_searched_one():
    with robots.Simulation(robots.default_scene()) as sim:
        key = sim_mod.observation_table_key(sim.scene.shelf)
        assert key in sim_mod._observation_table()
        shipped = sim.observation_q()
        searched = sim._search_observation_q()
        np.testing.assert_array_equal(shipped, searched)
        for dy in sim_mod.SIDE_VIEWS:
            key = sim_mod.observation_table_key(sim.scene.shelf, lateral=dy)
            assert key in sim_mod._observation_table()
            np.testing.assert_array_equal(
                sim.observation_q(lateral=dy), sim._search_observation_q(lateral=dy)
            )


def test_side_views_see_the_shelf_from_both_sides_and_the_arm_returns():
    with robots.Simulation(robots.default_scene()) as sim:
        views = sim.observe_views(160, 120)
        q_after = sim.arm_q()
        q_main = sim.observation_q()
    assert len(views) == 1 + len(sim_mod.SIDE_VIEWS)
    ys = sorted(v.camera_pose[1, 3] for v in views)
    # The side cameras stand 0.2 m to either side of the main one (IK to 1 mm).
    assert ys[-1] - ys[0] == pytest.approx(0.4, abs=0.01)
    shelf = robots.default_scene().shelf
    for v in views[1:]:
        # Below the ceiling's underside: every ray to the board descends outside the ceiling.
        assert v.camera_pose[2, 3] < shelf.z_board + shelf.ceiling_height
        assert np.isfinite(v.depth).mean() > 0.3
    np.testing.assert_allclose(q_after, q_main, atol=1e-9)
