"""Path-check properties that hand mutations of ``retrieval/validation.py`` showed untested.

Each test is named after the wrong check it pins: a loosened endpoint tolerance, the start
orientation compared up to the body's symmetry, the 3D goal compared without it, a coarser
certification slack, a wrong turning total.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from retrieval.geometry import Superellipse, Superquadric
from retrieval.scenario import Scenario
from retrieval.validation import body_clearances, check_path, densify, path_metrics

ROBOT = Superellipse(0.035, 0.01, 0.8)
DISK = Superellipse(0.05, 0.05, 1.0, (0.5, 0.62))


def _scene(obstacles=(), goal=(0.9, 0.5)):
    return Scenario("t", 2, (0, 0), (1, 1), ROBOT, (0.1, 0.5, 0.0), goal, tuple(obstacles))


@pytest.mark.parametrize("off", [1e-5, 1e-3])
def test_path_starting_off_the_start_position_is_rejected(off):
    chk = check_path(_scene(), [[0.1 + off, 0.5, 0.0], [0.9, 0.5, 0.0]])
    assert not chk.ok and "does not start at the start pose" in chk.reason
    assert check_path(_scene(), [[0.1 + 1e-8, 0.5, 0.0], [0.9, 0.5, 0.0]]).ok


@pytest.mark.parametrize("off", [1e-5, 1e-3])
def test_path_ending_off_the_goal_position_is_rejected(off):
    chk = check_path(_scene(), [[0.1, 0.5, 0.0], [0.9, 0.5 + off, 0.0]])
    assert not chk.ok and "does not end at the goal" in chk.reason
    assert check_path(_scene(), [[0.1, 0.5, 0.0], [0.9, 0.5 - 1e-8, 0.0]]).ok


def test_start_heading_is_exact_not_up_to_the_body_symmetry():
    # The goal heading is free up to theta + pi (the same body); the start heading is the
    # robot's actual pose and must match as given.
    chk = check_path(_scene(), [[0.1, 0.5, np.pi], [0.9, 0.5, np.pi]])
    assert not chk.ok and "start orientation" in chk.reason


def _quat(R):
    return list(R.as_quat())


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_3d_goal_orientation_up_to_the_body_half_turns(axis):
    robot = Superquadric((0.3, 0.1, 0.05), 1.0, 1.0)
    goal_R = Rotation.from_euler("z", 0.5)
    goal = (3.5, 0.0, 1.0, *_quat(goal_R))
    scn = Scenario("t3", 3, (0, -2, 0), (4, 2, 2), robot, (0.5, 0, 1, 0, 0, 0, 1), goal, ())
    start = [0.5, 0, 1, 0, 0, 0, 1]
    flipped = goal_R * Rotation.from_euler(axis, np.pi)  # the same body
    assert check_path(scn, [start, [3.5, 0, 1, *_quat(flipped)]]).ok
    quarter = goal_R * Rotation.from_euler(axis, np.pi / 2)  # a different body pose
    chk = check_path(scn, [start, [3.5, 0, 1, *_quat(quarter)]])
    assert not chk.ok and "goal orientation" in chk.reason


@pytest.mark.parametrize("apex", [0.5304, 0.5317, 0.5333])
@pytest.mark.parametrize("max_step", [1e-3, 2e-4])
def test_reported_minimum_is_exact_on_a_head_on_approach(apex, max_step):
    # Straight at the disk and back: the clearance falls at slope 1 to a sharp minimum, where
    # the motion bound is tight and an anchor between two evaluated poses hides the minimum
    # unless the certification slack is the stated one.
    tol = 1e-3
    poses = [[0.1, 0.5, 0.0], [0.5, 0.4, 0.0], [0.5, apex, 0.0], [0.5, 0.4, 0.0], [0.9, 0.5, 0.0]]
    chk = check_path(_scene([DISK]), poses, max_step=max_step, certified_tol=tol)
    D = densify(poses, 2, max_step)
    brute = body_clearances(ROBOT, (DISK,), D, 2).min()
    assert chk.ok
    assert chk.min_body_clearance == pytest.approx(brute, abs=tol)


def test_path_metrics_sum_arc_length_and_turning():
    m2 = path_metrics([[0, 0, 0.0], [3, 4, 0.5], [3, 5, -0.5]], 2)
    assert m2 == {
        "arc_length": pytest.approx(6.0),
        "total_turning": pytest.approx(1.5),
        "n_poses": 3,
    }
    q1 = _quat(Rotation.from_euler("x", 0.7))
    m3 = path_metrics([[0, 0, 0, 0, 0, 0, 1], [1, 0, 0, *q1], [1, 2, 0, 0, 0, 0, 1]], 3)
    assert m3["arc_length"] == pytest.approx(3.0)
    assert m3["total_turning"] == pytest.approx(1.4)
    assert path_metrics([[0, 0, 0.0]], 2) == {"arc_length": 0.0, "total_turning": 0.0, "n_poses": 1}
