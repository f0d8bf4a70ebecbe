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


# -- certified intervals: the motion between checked poses -------------------------------------


def _dense_reference(scn, poses, step, angle):
    """Brute force: the body clearance at densely interpolated poses, and the sampling bound
    (half the largest motion of any body point between two reference poses)."""
    dim = scn.dim
    D = densify(poses, dim, step, angle)
    f = body_clearances(scn.robot, scn.obstacles, D, dim).min(axis=1)
    return f, 0.5 * (step + scn.robot.bounding_radius * angle)


def _sweep_case(rng, kind):
    """A coarsely checked motion that crosses a small obstacle between two checked poses: every
    checked pose is clear, the motion between them is not. The bodies are chosen so that the
    motion bound is nearly tight (a small disk translating, thin ellipses turning about their
    centre, their tips at the bounding radius): a bound under-estimated by a fifth would
    certify these motions."""
    eps = rng.uniform(0.3, 2.0)
    if kind == "translate":
        # Checked poses 0.1 m apart, the 10 mm disk in between passes over a sliver.
        robot = Superellipse(0.005, 0.005, 1.0)
        x = 0.1 + 0.1 * rng.integers(2, 6) + 0.05 + rng.uniform(-0.01, 0.01)
        c = (x, 0.5 + rng.uniform(-0.004, 0.004))
        obs = Superellipse(*rng.uniform(1e-4, 3e-4, 2), eps, c, rng.uniform(-3, 3))
        scn = Scenario("t", 2, (0, 0), (1, 1), robot, (0.1, 0.5, 0.0), (0.9, 0.5), (obs,))
        return scn, np.array([[0.1, 0.5, 0.0], [0.9, 0.5, 0.0]]), dict(max_step=0.1)
    phi = 0.3 + rng.uniform(-0.02, 0.02)  # checked headings 0, 0.6, 1.2 rad
    if kind == "rotate":
        robot = Superellipse(0.035, 0.004, 1.0)
        r = rng.uniform(0.97, 0.99) * robot.a
        c = (0.5 + r * np.cos(phi), 0.5 + r * np.sin(phi))
        obs = Superellipse(*rng.uniform(1e-4, 3e-4, 2), eps, c, rng.uniform(-3, 3))
        scn = Scenario("t", 2, (0, 0), (1, 1), robot, (0.5, 0.5, 0.0), (0.5, 0.5), (obs,))
        return scn, np.array([[0.5, 0.5, 0.0], [0.5, 0.5, 1.2]]), dict(max_angle=0.6)
    # 3D: a turn about z by slerp, the thin ellipsoid's tip crossing a small plate.
    robot = Superquadric((0.3, 0.03, 0.03), 1.0, 1.0)
    r = rng.uniform(0.97, 0.99) * 0.3
    q = (0.0, 0.0, np.sin(phi / 2), np.cos(phi / 2))
    c = (1 + r * np.cos(phi), 1 + r * np.sin(phi), 1.0 + rng.uniform(-1e-3, 1e-3))
    plate = Superquadric(tuple(rng.uniform(5e-4, 2e-3, 3)), eps, 1.0, c, q)
    start = (1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    end = (1.0, 1.0, 1.0, 0.0, 0.0, np.sin(0.6), np.cos(0.6))
    scn = Scenario("t3", 3, (0, 0, 0), (2, 2, 2), robot, start, (1.0, 1.0, 1.0), (plate,))
    return scn, np.array([start, end]), dict(max_step=0.1, max_angle=0.6)


@pytest.mark.parametrize("kind", ["translate", "rotate", "rotate3d"])
@pytest.mark.parametrize("seed", range(4))
def test_crossing_an_obstacle_between_clear_checked_poses_is_rejected(kind, seed):
    """Falsifies the interval certificate: were the motion bound wrong (or only the checked poses
    tested), these paths would pass, since each checked pose is clear."""
    scn, poses, res = _sweep_case(np.random.default_rng(seed), kind)
    dim = scn.dim
    grid = densify(poses, dim, res.get("max_step", 1e-3), res.get("max_angle", np.deg2rad(0.5)))
    assert body_clearances(scn.robot, scn.obstacles, grid, dim).min() > 0.0  # the premise
    ref, _ = _dense_reference(scn, poses, 1e-4, 1e-4)
    assert ref.min() <= 0.0  # the brute force sees the crossing
    chk = check_path(scn, poses, **res)
    assert not chk.ok and "collides" in chk.reason
    assert chk.first_collision is not None and chk.first_collision < len(grid) - 1


def test_touching_between_checked_poses_is_rejected():
    """A diamond's vertex exactly at the height of the body's top point, between two checked
    poses: the clearance is zero at one instant only."""
    top = 0.5 + ROBOT.b  # the body's highest point, on its short axis
    diamond = Superellipse(0.003, 0.004, 2.0, (0.55, top + 0.004))
    scn = _scene([diamond])
    poses = np.array([[0.1, 0.5, 0.0], [0.9, 0.5, 0.0]])
    grid = densify(poses, 2, 0.1)
    assert body_clearances(ROBOT, [diamond], grid, 2).min() > 1e-3
    assert not check_path(scn, poses, max_step=0.1).ok
    # Lifted by 1e-4 m (ten times the rejection resolution), the same motion passes.
    lifted = Superellipse(0.003, 0.004, 2.0, (0.55, top + 0.004 + 1e-4))
    chk = check_path(_scene([lifted]), poses, max_step=0.1)
    assert chk.ok and chk.min_body_clearance > 1e-3


@pytest.mark.parametrize("seed", range(8))
def test_agrees_with_dense_brute_force_on_random_scenes(seed):
    """A coarse check (10 mm, 0.1 rad) against brute force at 0.2 mm / 2 mrad: a collision the
    reference sees is never accepted; a path the reference sees clear by more than twice its
    sampling bound is accepted; the reported minimum is bracketed by both."""
    rng = np.random.default_rng(100 + seed)
    scn = _random_scene(rng, k=8)
    mid = rng.uniform(0.2, 0.8, (2, 2))
    pts = np.vstack([[0.1, 0.5], mid, [0.9, 0.5]])
    poses = np.column_stack([pts, np.r_[0.0, rng.uniform(-3, 3, 3)]])
    chk = check_path(scn, poses, max_step=0.01, max_angle=0.1)
    ref, bound = _dense_reference(scn, poses, 2e-4, 2e-3)
    grid = densify(poses, 2, 0.01, 0.1)
    inside = check_path(_scene([]), poses, max_step=2e-4, max_angle=2e-3).ok
    if ref.min() <= 0.0:
        assert not chk.ok
    elif ref.min() > 2.0 * bound and inside:
        assert chk.ok
    if chk.ok:
        on_grid = body_clearances(scn.robot, scn.obstacles, grid, 2).min()
        assert ref.min() - bound - chk.certified_tol <= chk.min_body_clearance
        assert chk.min_body_clearance == pytest.approx(on_grid, abs=chk.certified_tol)


@pytest.mark.parametrize("seed", range(3))
def test_indexed_candidate_pairs_give_the_dense_result(seed, monkeypatch):
    """Large scenes take each round's candidate obstacles from a KD-tree instead of dense
    pose x obstacle bounds: same verdicts, minima within the certified tolerance."""
    import retrieval.validation as V

    rng = np.random.default_rng(200 + seed)
    scn = _random_scene(rng, k=12)
    # Seeds 0 and 1 keep near the free band y = 0.5 (clear paths), seed 2 crosses obstacles.
    mid = [[0.4, 0.5], [0.6, 0.5]] + rng.uniform(-0.02, 0.02, (2, 2)) if seed < 2 else None
    mid = rng.uniform(0.2, 0.8, (2, 2)) if mid is None else mid
    poses = np.column_stack([np.vstack([[0.1, 0.5], mid, [0.9, 0.5]]), rng.uniform(-1, 1, 4)])
    poses[0, 2] = 0.0
    dense = check_path(scn, poses)
    assert dense.ok == (seed < 2)
    monkeypatch.setattr(V, "_DENSE_PAIRS", 0)
    monkeypatch.setattr(V, "_K_NEAR", 2)
    indexed = check_path(scn, poses)
    assert indexed.ok == dense.ok and indexed.first_collision == dense.first_collision
    if dense.ok:
        tol = dense.certified_tol
        assert indexed.min_body_clearance == pytest.approx(dense.min_body_clearance, abs=tol)
        assert indexed.min_point_clearance == pytest.approx(dense.min_point_clearance, abs=tol)
