"""The shared path check: certified minima equal brute force, and every failure mode is caught."""

import numpy as np
import pytest

from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse, Superquadric, point_distances
from retrieval.scenario import Scenario
from retrieval.validation import body_clearances, check_path, densify

ROBOT = Superellipse(0.035, 0.01, 0.8)


def _scene(obstacles, goal=(0.9, 0.5)):
    return Scenario("t", 2, (0, 0), (1, 1), ROBOT, (0.1, 0.5, 0.0), goal, tuple(obstacles))


def _random_scene(rng, k=6):
    obs = []
    while len(obs) < k:
        c = rng.uniform(0.15, 0.85, 2)
        if abs(c[1] - 0.5) < 0.08:
            continue
        obs.append(
            Superellipse(
                *rng.uniform(0.02, 0.08, 2), rng.uniform(0.1, 1.9), tuple(c), rng.uniform(-3, 3)
            )
        )
    return _scene(obs)


@pytest.mark.parametrize("seed", range(6))
def test_certified_minimum_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    scn = _random_scene(rng)
    mid = rng.uniform(0.3, 0.7, (3, 2))
    pts = np.vstack([[0.1, 0.5], mid, [0.9, 0.5]])
    th = np.concatenate([[0.0], rng.uniform(-2, 2, 4)])
    poses = np.column_stack([pts, th])
    chk = check_path(scn, poses)
    D = densify(poses, 2)
    full = body_clearances(scn.robot, scn.obstacles, D, 2).min(axis=1)
    pt = point_distances(scn.obstacles, D[:, :2]).min(axis=1)
    assert chk.n_checked == len(D)
    if full.min() > 0:
        assert chk.min_body_clearance == pytest.approx(full.min(), abs=chk.certified_tol)
        assert chk.min_point_clearance == pytest.approx(pt.min(), abs=chk.certified_tol)
        assert chk.ok
    else:
        assert not chk.ok and chk.first_collision == int(np.argmax(full <= 0))


def test_colliding_path_fails_with_first_collision():
    obs = Superellipse(0.05, 0.05, 1.0, (0.5, 0.5))
    chk = check_path(_scene([obs]), [[0.1, 0.5, 0.0], [0.9, 0.5, 0.0]])
    assert not chk.ok and "collides" in chk.reason
    x = densify([[0.1, 0.5, 0.0], [0.9, 0.5, 0.0]], 2)[chk.first_collision, 0]
    assert x == pytest.approx(0.5 - 0.05 - 0.035, abs=1.5e-3)


def test_leaving_the_workspace_fails():
    chk = check_path(_scene([]), [[0.1, 0.5, 0.0], [0.1, 0.995, 0.0], [0.9, 0.5, 0.0]])
    assert not chk.ok and "workspace" in chk.reason


def test_wrong_start_orientation_fails_regression():
    """Only positions used to be compared: a path starting at the wrong heading passed."""
    chk = check_path(_scene([]), [[0.1, 0.5, 1.0], [0.9, 0.5, 1.0]])
    assert not chk.ok and "start orientation" in chk.reason


def test_goal_orientation_up_to_body_symmetry():
    scn = _scene([], goal=(0.9, 0.5, 0.5))
    assert check_path(scn, [[0.1, 0.5, 0.0], [0.9, 0.5, 0.5 + np.pi]]).ok
    assert not check_path(scn, [[0.1, 0.5, 0.0], [0.9, 0.5, 0.0]]).ok


def test_3d_path_and_quaternion_goal():
    robot = Superquadric((0.3, 0.1, 0.05), 1.0, 1.0)
    box = Superquadric((0.2, 0.2, 0.2), 0.3, 0.3, (2.0, 0.0, 1.0))
    scn = Scenario(
        "t3", 3, (0, -2, 0), (4, 2, 2), robot, (0.5, 0, 1, 0, 0, 0, 1), (3.5, 0, 1), (box,)
    )
    assert not check_path(scn, [[0.5, 0, 1, 0, 0, 0, 1], [3.5, 0, 1, 0, 0, 0, 1]]).ok
    detour = [[0.5, 0, 1, 0, 0, 0, 1], [2.0, 1.0, 1, 0, 0, 0, 1], [3.5, 0, 1, 0, 0, 0, 1]]
    chk = check_path(scn, detour)
    assert chk.ok and chk.min_body_clearance > 0.3


def test_bad_pose_array_is_named():
    with pytest.raises(ValidationError) as e:
        check_path(_scene([]), np.zeros((3, 2)))
    assert e.value.field == "poses"


@pytest.mark.parametrize("dim", [2, 3])
def test_fast_simplex_solvers_equal_the_generic_face_enumeration(dim):
    """The check's GJK runs written-out 2D/3D closest-point solvers: same supporting faces and
    points as the generic face-by-face code, also on degenerate simplices."""
    from retrieval.geometry import _distance as D

    def generic(W, active):
        m, k, d = W.shape
        best = np.full(m, np.inf)
        v_best, mask_best = np.zeros((m, d)), np.zeros((m, k), bool)
        for face in D._FACES[d]:
            v, mask, valid = D._solve_face(W, face, active)
            n2 = np.einsum("md,md->m", v, v)
            better = valid & (n2 < best)
            best = np.where(better, n2, best)
            v_best = np.where(better[:, None], v, v_best)
            mask_best = np.where(better[:, None], mask, mask_best)
        return v_best, mask_best

    rng = np.random.default_rng(dim)
    for _ in range(20):
        W = rng.normal(size=(300, dim + 1, dim)) * rng.uniform(0.01, 10.0)
        W[:30, -1] = W[:30, -2]  # repeated point
        W[30:60, 1] = 2.0 * W[30:60, 0]  # collinear with the origin
        W[60:90, ..., -1] = 0.0  # flat simplex
        active = rng.uniform(size=(300, dim + 1)) < 0.75
        active[:, 0] = True
        v1, a1 = generic(W, active)
        v2, a2 = D._closest_on_simplex(W, active)
        np.testing.assert_array_equal(a1, a2)
        np.testing.assert_allclose(v1, v2, rtol=0, atol=1e-12 * np.abs(W).max())


def test_loose_gjk_minimum_stays_within_the_certified_tolerance():
    """check_path runs GJK only to a tenth of its certified tolerance and uses GJK's lower
    bounds: the reported minimum is within ``certified_tol`` of the tight brute force."""
    rng = np.random.default_rng(11)
    for _ in range(3):
        scn = _random_scene(rng)
        poses = [[0.1, 0.5, 0.0], [0.5, 0.5, 0.3], [0.9, 0.5, 0.0]]
        chk = check_path(scn, poses)
        D = densify(poses, 2)
        exact = body_clearances(scn.robot, scn.obstacles, D, 2).min()
        assert exact > 0
        assert abs(chk.min_body_clearance - exact) <= chk.certified_tol
