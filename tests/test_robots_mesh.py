"""Mesh objects from pybullet_data on the shelf: generator mixes, determinism, ground truth."""

import json

import numpy as np
import pytest

import robots
from retrieval.errors import ValidationError
from retrieval.geometry import pairwise_distances
from robots._mesh import BLOB_IDS, MESH_KINDS, mesh_footprint, mesh_kind


def _kinds(scene):
    return [o.kind for o in scene.obstacles]


@pytest.mark.parametrize("mix", ["mesh", "mixed"])
def test_mesh_scenes_are_deterministic_and_round_trip(mix):
    a = robots.generate_scene(5, n_objects=5, objects=mix)
    assert a == robots.generate_scene(5, n_objects=5, objects=mix)
    back = robots.ShelfScene.from_dict(json.loads(json.dumps(a.to_dict())))
    assert back == a
    assert a.target_object.kind == "superellipse"  # the target stays one of the shapes


def test_mix_option_sets_the_neighbours():
    sq = robots.generate_scene(3, n_objects=6, objects="sq")
    mesh = robots.generate_scene(3, n_objects=6, objects="mesh")
    assert "mesh" not in _kinds(sq)
    assert set(_kinds(mesh)) == {"mesh"}
    # Over a few seeds, "mixed" holds both, about half meshes.
    kinds = sum(
        (_kinds(robots.generate_scene(s, n_objects=6, objects="mixed")) for s in range(4)), []
    )
    frac = kinds.count("mesh") / len(kinds)
    assert 0.25 <= frac <= 0.75, frac
    assert robots.generate_scene(3, n_objects=6) == robots.generate_scene(
        3, n_objects=6, objects="mixed"
    )


def test_sq_scenes_do_not_depend_on_the_mesh_stream():
    # objects="sq" draws exactly as before the option existed: the mesh stream is separate.
    sq = robots.generate_scene(3, n_objects=6, objects="sq")
    assert all(o.mesh is None for o in sq.objects)
    assert sq.meta == {}


def test_bad_mix_is_named():
    with pytest.raises(ValidationError, match="objects"):
        robots.generate_scene(0, objects="meshes")
    with pytest.raises(ValidationError, match="mesh"):
        mesh_kind("blob/12")


def test_mesh_scene_properties():
    sc = robots.generate_scene(2, n_objects=6, objects="mesh")
    shapes = [o.footprint for o in sc.objects]
    _, res = pairwise_distances(shapes)
    assert res.distance.min() >= 0.0015  # bounding superellipses apart after settling
    assert robots.check_exit(sc).feasible
    for o in sc.obstacles:
        polys = o.footprint_polygons()
        pts = np.concatenate(polys)
        # The bounding superellipse contains the exact footprint.
        assert np.all(o.footprint.gauge(pts) <= 1 + 1e-6)
        assert mesh_kind(o.mesh) in MESH_KINDS
        if o.mesh.startswith("blob/"):
            assert int(o.mesh.split("/")[1]) in BLOB_IDS


def test_mesh_footprint_matches_the_rendered_object():
    """Every pixel the simulator draws for a mesh lies in its footprint polygons (0.6 mm
    pixels seen straight down from far away; 1 mm tolerance for the pixel and the height)."""
    from matplotlib.path import Path

    from robots._camera import PinholeCamera, look_at_pose, render

    sc = robots.generate_scene(2, n_objects=4, objects="mesh")
    with robots.Simulation(sc) as sim:
        for o in sc.obstacles:
            P = sim.object_pose(o.name)
            truth = o.with_pose3d(P[:3], P[3:])
            cx, cy = truth.footprint.center
            cam = PinholeCamera(400, 400, 1.6, near=1.0, far=20.0)
            T = look_at_pose((cx, cy, 8.0), (cx, cy, 0.0), (0.0, 1.0, 0.0))
            with sim._ceiling_hidden():
                _rgb, _d, seg = render(sim._p, sim.cid, cam, T, sim._render_flag)
            v, u = np.nonzero(seg == sim.bodies[o.name])
            K = cam.intrinsics
            rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(len(u))], -1)
            rays = rays @ T[:3, :3].T
            z = 0.5 * truth.height
            w = T[:3, 3] + ((z - T[2, 3]) / rays[:, 2])[:, None] * rays
            inside = np.zeros(len(w), bool)
            for pl in truth.footprint_polygons():
                inside |= Path(pl).contains_points(w[:, :2], radius=0.002)
            assert len(w) > 1000 and inside.mean() > 0.995, (o.mesh, inside.mean())


def test_mesh_object_pose_moves_its_footprint():
    from scipy.spatial.transform import Rotation

    o = robots.SceneObject.from_mesh("m", "mug", 0.7, (0.1, 0.2, 0.05), (0, 0, 0, 1))
    moved = o.with_pose(0.15, 0.25, 0.5)
    assert np.allclose(moved.pose, [0.15, 0.25, 0.5])
    a = np.concatenate(o.footprint_polygons())
    b = np.concatenate(moved.footprint_polygons())
    R = Rotation.from_euler("z", 0.5).as_matrix()[:2, :2]
    assert np.allclose(np.sort((a - [0.1, 0.2]) @ R.T + [0.15, 0.25], 0), np.sort(b, 0), atol=1e-9)
    polys, (z0, z1) = mesh_footprint("mug", 0.7, (0.1, 0.2, 0.05), (0, 0, 0, 1))
    assert abs(o.height - (z1 - z0)) < 1e-12
    with pytest.raises(ValidationError, match="pose3d"):
        robots.SceneObject("m", o.footprint, 0.1, "mesh", "mug", 1.0, (0, 0, 0))
