"""Shelf scenes, generator, collision meshes, observation, execution contacts, video, drone."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import robots
from retrieval.geometry import Superellipse, Superquadric, distance, pairwise_distances
from robots._default import DEFAULT_SCENE_PATH, build_default_scene
from robots._mesh import footprint_ring, hull_support_error
from tests._fixtures_robots import corridor_scene, straight_path, wall_slot_scene

pb = pytest.importorskip("pybullet")


# -- scenes ---------------------------------------------------------------------------------
def test_default_scene_file_matches_builder():
    assert robots.default_scene().to_dict() == json.loads(
        json.dumps(build_default_scene().to_dict())
    )
    assert DEFAULT_SCENE_PATH.exists()


PAPER_SCENE = Path(__file__).resolve().parents[1] / "retrieval/scenes/paper_narrow_2d.txt"


def test_default_scene_is_the_paper_scene_with_a_free_target_and_an_exit():
    sc = robots.default_scene()
    # The verbatim copy of the paper's scene file shipped with the planner (CI has no fixed
    # path to the shared folder).
    rows = np.loadtxt(PAPER_SCENE)
    obst = [o.footprint for o in sc.obstacles]
    got = np.array([[s.a, s.b, s.eps, s.center[0], s.center[1], s.theta] for s in obst])
    np.testing.assert_allclose(got, rows, atol=1e-12)
    t = sc.target_object.footprint
    assert (t.a, t.b) == (0.035, 0.010)
    d = [distance(t, o)[0] for o in obst]
    assert min(d) > 0.01  # the target overlaps nothing
    ex = robots.check_exit(sc)
    assert ex.feasible and ex.radius >= t.b
    # ...but not for the disk circumscribing the target (radius a): it has to turn to get out.
    assert not robots.check_exit(sc, margin=t.a - t.b).feasible


def test_scene_scenario_round_trip(tmp_path):
    sc = robots.default_scene()
    scn = sc.to_scenario()
    assert scn.dim == 2 and len(scn.obstacles) == len(sc.objects) - 1
    assert scn.goal[0] > sc.shelf.x_max and scn.workspace_upper[0] > scn.goal[0]
    back = robots.ShelfScene.from_scenario(scn)
    assert back == sc
    from retrieval.scenario import Scenario

    assert Scenario.from_dict(json.loads(json.dumps(scn.to_dict()))).to_dict() == scn.to_dict()
    sc.save(tmp_path / "s.json")
    assert robots.load_scene(tmp_path / "s.json") == sc


def test_from_scenario_without_meta_uses_given_heights():
    scn = robots.default_scene().to_scenario().replace(meta={})
    sc = robots.ShelfScene.from_scenario(scn, heights=0.27, target_height=0.33)
    assert all(o.height == 0.27 for o in sc.obstacles)
    assert sc.to_scenario().obstacles == scn.obstacles


def test_bad_scene_fields_are_named():
    from retrieval.errors import ValidationError

    d = robots.default_scene().to_dict()
    d["objects"][2]["footprint"]["eps"] = 3.0
    with pytest.raises(ValidationError, match=r"objects\[2\]\.footprint\.eps"):
        robots.ShelfScene.from_dict(d)


@pytest.mark.parametrize("seed", [0, 3])
def test_generator_properties(seed):
    sc = robots.generate_scene(seed)
    assert sc == robots.generate_scene(seed)  # seeded determinism
    assert len(sc.objects) == 9 and sc.seed == seed
    shapes = [o.footprint for o in sc.objects]
    _, res = pairwise_distances(shapes)
    assert res.distance.min() >= 0.0015  # non-overlapping after settling
    for s in shapes:
        lo, hi = s.bounds()
        assert lo[0] >= sc.shelf.x_min and hi[0] <= sc.shelf.x_max
        assert lo[1] >= sc.shelf.y_min and hi[1] <= sc.shelf.y_max
    assert robots.narrow_passages(sc)  # some gap narrower than the target's minor width
    assert robots.check_exit(sc).feasible


def test_generator_seeds_differ():
    assert robots.generate_scene(1, n_objects=4) != robots.generate_scene(2, n_objects=4)


def test_exit_check_detects_a_walled_in_target():
    sc = corridor_scene()
    wall = robots.SceneObject("wall", Superellipse(0.01, 0.16, 0.1, (0.2, -0.12), 0.0), 0.28)
    blocked = sc.with_objects((*sc.objects, wall))
    assert robots.check_exit(sc).feasible
    assert not robots.check_exit(blocked).feasible


@pytest.mark.parametrize("seed", [0, 1])
def test_cup_clears_side_wall_regression(seed):
    """The suction cup hit the side walls while the footprint cleared them (batch seeds 54,
    91, 93, 101, 135, 187): the planning box must keep the cup's centre CUP_RADIUS +
    TOOL_CLEARANCE from every wall at every heading at which the footprint fits the box."""
    from robots._scene import TOOL_CLEARANCE
    from robots._urdf import CUP_RADIUS

    sc = robots.generate_scene(seed, n_objects=4)
    (x0, y0), (x1, y1) = sc.workspace()
    sh, fp = sc.shelf, sc.target_object.footprint
    assert sc.target_object.height < sh.wall_height  # the cup is at wall height
    for th in np.random.default_rng(seed).uniform(-np.pi, np.pi, 200):
        lo, hi = fp.with_pose((0.0, 0.0), th).bounds()
        # Centres as close to the back and side walls as the box allows at this heading.
        assert x0 - lo[0] - sh.x_min >= CUP_RADIUS + TOOL_CLEARANCE - 1e-6
        assert y0 - lo[1] - sh.y_min >= CUP_RADIUS + TOOL_CLEARANCE - 1e-6
        assert sh.y_max - (y1 - hi[1]) >= CUP_RADIUS + TOOL_CLEARANCE - 1e-6


def test_slot_along_a_wall_is_too_narrow_for_the_cup_but_not_above_the_walls():
    from retrieval.planning import plan

    low = wall_slot_scene(target_height=0.33)  # top below the 0.34 m walls
    high = wall_slot_scene(target_height=0.35)  # cup above the walls: only the footprint counts
    assert high.tool_keepout() == 0.0 and low.tool_keepout() > 0.0
    ok = plan(high.to_scenario())
    assert ok.status == "success"
    assert np.min(ok.poses[:, 1]) < low.shelf.y_min + 0.015  # it used the slot by the wall
    blocked = plan(low.to_scenario())
    assert blocked.status == "failure" and blocked.reason == "passage_too_narrow"
    assert not robots.check_exit(low).feasible and robots.check_exit(high).feasible


# -- collision meshes -----------------------------------------------------------------------
@pytest.mark.parametrize("eps", [0.0945, 0.5, 1.0, 1.6])
def test_collision_hull_matches_superellipse_within_half_mm(eps):
    """Support function of the PyBullet collision shape (probed with a large box) vs exact."""
    shape = Superellipse(0.066, 0.034, eps, (0.0, 0.0), 0.4)
    assert hull_support_error(shape, shape.to_world(footprint_ring(shape))) < 1e-4
    cid = pb.connect(pb.DIRECT)
    try:
        from robots._world import build_object

        obj = robots.SceneObject("o", shape, 0.2)
        body = build_object(pb, cid, obj, 0.0, [1, 0, 0, 1], mass=0.0)
        probe_col = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=[0.01, 0.5, 0.5], physicsClientId=cid
        )
        probe = pb.createMultiBody(0, probe_col, -1, [1, 0, 0.1], physicsClientId=cid)
        errs = []
        for phi in np.linspace(-np.pi, np.pi, 72, endpoint=False):
            u = np.array([np.cos(phi), np.sin(phi)])
            h_true = shape.support(u[None])[0][0]
            off = 0.2  # probe face this far beyond the true support plane
            c = (h_true + off + 0.01) * u
            pb.resetBasePositionAndOrientation(
                probe,
                [c[0], c[1], 0.1],
                pb.getQuaternionFromEuler([0, 0, phi]),
                physicsClientId=cid,
            )
            pts = pb.getClosestPoints(body, probe, 1.0, physicsClientId=cid)
            errs.append(min(p[8] for p in pts) - off)
        assert np.max(np.abs(errs)) < 5e-4
    finally:
        pb.disconnect(physicsClientId=cid)


# -- simulation -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def default_obs():
    with robots.Simulation(robots.default_scene()) as sim:
        obs = sim.observe(160, 120)
        truth = sim.ground_truth()
    return obs, truth


def test_observation_geometry_matches_ground_truth(default_obs):
    obs, truth = default_obs
    assert obs.depth.shape == (120, 160) and obs.rgb.shape == (120, 160, 3)
    assert obs.depth.dtype == np.float32
    T = obs.camera_pose
    assert T[2, 3] > robots.default_scene().shelf.ceiling_height  # above the shelf
    assert T[2, 2] < -0.5  # looking down
    K = obs.intrinsics
    inv = np.linalg.inv(T)
    ids = {v: k for k, v in obs.seg_names.items()}
    for o in truth:
        top = np.array([*o.footprint.center, o.height])
        pc = inv[:3, :3] @ top + inv[:3, 3]
        u, v = (K @ pc)[:2] / pc[2]
        ui, vi = int(round(u)), int(round(v))
        assert obs.segmentation[vi, ui] == ids[o.name], o.name
        assert abs(obs.depth[vi, ui] - pc[2]) < 0.01, o.name


def test_regression_touching_paper_objects_are_not_pushed_apart(default_obs):
    # The paper's fitted footprints 1-7, 2-3, 4-5 touch; colliding, they jumped 10-22 mm apart.
    _, truth = default_obs
    for a, b in zip(truth, robots.default_scene().objects, strict=True):
        assert np.linalg.norm(np.subtract(a.footprint.center, b.footprint.center)) < 1e-3, a.name
        assert abs(a.footprint.theta - b.footprint.theta) < 1e-2


def test_bad_execution_inputs_are_named():
    from retrieval.errors import ValidationError

    with robots.Simulation(corridor_scene()) as sim:
        with pytest.raises(ValidationError, match="poses"):
            sim.execute_se2_path(np.zeros((3, 2)))
        with pytest.raises(ValidationError, match="lift"):
            sim.execute_se2_path(np.zeros((2, 3)), lift=0.5)
        with pytest.raises(ValidationError, match="video.path"):
            sim.execute_se2_path(np.zeros((2, 3)), video="out.avi")


def test_path_through_an_object_reports_contact_and_displacement():
    sc = corridor_scene(0.0)
    with robots.Simulation(sc) as sim:
        rep = sim.execute_se2_path(straight_path(sc), speed=0.1)
    assert not rep.success
    assert any(c["body_b"] == "block" for c in rep.contacts)
    assert rep.displacements["block"] > 5e-3
    assert rep.min_clearance < 0


def test_same_path_beside_the_object_is_clean(tmp_path):
    sc = corridor_scene(0.07)
    video = tmp_path / "run.mp4"
    with robots.Simulation(sc) as sim:
        rep = sim.execute_se2_path(
            straight_path(sc, x_end=0.50),
            speed=0.1,
            video={"path": str(video), "width": 96, "height": 72, "fps": 10},
        )
    assert rep.contacts == ()
    assert rep.displacements["block"] < 1e-3
    # The simulated clearance is the exact one of the carried footprint within 1 mm.
    from retrieval.validation import body_clearances, densify

    t = sc.target_object.footprint
    body = Superellipse(t.a, t.b, t.eps)
    poses = densify(straight_path(sc, x_end=0.50), 2)
    exact = body_clearances(body, [sc.object("block").footprint], poses, 2).min()
    assert 0.02 < exact < 0.045
    assert rep.min_clearance_pair == ("target", "block")
    assert abs(rep.min_clearance - exact) < 1e-3
    assert 0.002 < rep.min_clearance_shelf <= 0.0031  # carried 3 mm above the board
    assert rep.target_out_of_shelf and rep.success
    assert rep.tracking_error_mm["max"] < 2.0 and rep.tracking_error_deg["max"] < 1.0
    json.dumps(rep.to_dict())
    # The video decodes to the frames written: one at the start, one every 1/fps of sim time,
    # one at the end.
    import imageio_ffmpeg

    n, _ = imageio_ffmpeg.count_frames_and_secs(str(video))
    frame_every = round(1 / (10 * sim.time_step))
    assert n == rep.video_frames == 2 + rep.n_steps // frame_every
    assert not list(tmp_path.glob(".*.mp4"))  # the temporary file was moved in


def test_snapshot_png(tmp_path):
    import imageio.v3 as iio

    with robots.Simulation(corridor_scene()) as sim:
        path = sim.snapshot_png(tmp_path / "s.png", 64, 48)
    img = iio.imread(path)
    assert img.shape == (48, 64, 3) and img.std() > 5


# -- drone ----------------------------------------------------------------------------------
def _drone_scenario():
    from retrieval.scenario import Scenario

    robot = Superquadric((0.1, 0.05, 0.03), 1.0, 1.0)
    box = Superquadric((0.2, 0.2, 0.2), 0.2, 0.2, (1.0, 0.0, 0.5))
    return Scenario(
        "drone", 3, (-1, -1, 0), (3, 1, 1), robot, (0, 0, 0.5, 0, 0, 0, 1), (2.0, 0, 0.5), (box,)
    )


@pytest.mark.parametrize("dy, hits", [(0.0, True), (0.4, False)])
def test_drone_flight_contacts(dy, hits):
    scn = _drone_scenario()
    path = np.array([[0, dy, 0.5, 0, 0, 0, 1], [2.0, dy, 0.5, 0, 0, 0, 1]])
    with robots.DroneSimulation(scn) as d:
        rep = d.fly(path, max_step=0.01)
    assert bool(rep.contacts) is hits
    if hits:
        assert rep.min_clearance < -0.1  # the ellipsoid passes through the cube's core
    else:
        # Exact clearance along y: 0.4 - 0.2 (box half-width) - 0.05 (ellipsoid semi-axis).
        assert abs(rep.min_clearance - 0.15) < 2e-3


def test_grasp_is_made_at_the_true_pose_not_the_paths_first_row():
    sc = corridor_scene(0.07)
    path = straight_path(sc, x_end=0.20, n=3)
    path[:, 1] += 0.004  # a plan whose start is 4 mm off the true target
    with robots.Simulation(sc) as sim:
        rep = sim.execute_se2_path(path, speed=0.1, settle_time=0.1)
    assert abs(rep.extra["start_offset_mm"] - 4.0) < 0.5
    np.testing.assert_allclose(rep.target_final_pose[:2], path[-1, :2], atol=1e-3)


def test_grasp_heading_off_by_a_half_turn_does_not_spin_the_object_regression():
    """A plan whose start heading is the true one plus pi (the same footprint) used to be
    prefixed with a half turn in place, and once that was fixed the grasp constraint twisted
    the object by pi on attaching (batch seed 103: the spinning target hit a neighbour)."""
    sc = corridor_scene(0.07)
    path = straight_path(sc, x_end=0.20, n=3)
    path[:, 2] += np.pi
    with robots.Simulation(sc) as sim:
        rep = sim.execute_se2_path(path, speed=0.1, settle_time=0.1)
    assert rep.extra["start_offset_deg"] < 0.1  # settling turns it by about 0.001 deg
    assert not rep.contacts and not rep.ik_failed
    assert rep.target_tracking_error_deg["max"] < 1.0  # the object never turned away
    final = rep.target_final_pose
    np.testing.assert_allclose(final[:2], path[-1, :2], atol=1e-3)
    assert abs(0.5 * np.angle(np.exp(2j * (final[2] - path[-1, 2])))) < np.deg2rad(1.0)
