"""Seeded trial start/goal poses, drawn from the free space around each scene's own start/goal.

Trial 0 is the scene as given. Trial ``k > 0`` moves the start and the goal independently: the
position uniformly in a ball around the nominal one and, when the body can turn there, a random
heading (2D) / yaw (3D); otherwise the heading is jittered by up to 0.3 rad. The ball's radius is
the nominal point's free radius minus the body's bounding radius (so the whole ball is reachable
by translating and turning in place), at least the body's smallest semi-axis. A candidate is kept
only if the straight motion from the nominal pose to it is free (exact body check), so every
trial stays in the nominal pose's free-space component: a start inside a trap stays inside.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.geometry import point_distances
from retrieval.planning._collision import BodyChecker

__all__ = ["trial_scenarios", "perturb_pose"]


def _free_radius(scenario, p):
    d = scenario.dim
    walls = np.min(np.concatenate([p - scenario.lower, scenario.upper - p]))
    if not scenario.obstacles:
        return float(walls)
    return float(min(walls, point_distances(scenario.obstacles, p[None, :d]).min()))


def perturb_pose(scenario, checker, pose, rng, free_orientation=False, attempts=200):
    """A random free pose connected to ``pose`` by a free straight motion (or ``pose``)."""
    d = scenario.dim
    pose = np.asarray(pose, float)
    full = pose if len(pose) > d else np.concatenate([pose, scenario.start[d:]])
    slack = _free_radius(scenario, full[:d]) - checker.r_body
    radius = max(slack, float(np.min(scenario.robot.axes)))
    can_turn = slack > 0
    for _ in range(attempts):
        v = rng.normal(size=d)
        v *= radius * rng.uniform() ** (1.0 / d) / np.linalg.norm(v)
        cand = full.copy()
        cand[:d] += v
        if d == 2:
            cand[2] += rng.uniform(-np.pi, np.pi) if can_turn else rng.uniform(-0.3, 0.3)
        else:
            yaw = rng.uniform(-np.pi, np.pi) if can_turn else rng.uniform(-0.3, 0.3)
            q = Rotation.from_euler("z", yaw) * Rotation.from_quat(full[3:])
            cand[3:] = q.as_quat()
        if checker.motion_valid(full, cand):
            return cand[:d] if (free_orientation and len(pose) == d) else cand
    return pose


def trial_scenarios(scenario, n_trials, seed=0):
    """``n_trials`` scenarios with seeded start/goal (trial 0 = the scene itself)."""
    rng = np.random.default_rng([int(seed), 0x5EED])
    checker = BodyChecker(scenario, margin=0.0)
    free_goal = scenario.goal_orientation is None
    out = [scenario]
    for k in range(1, int(n_trials)):
        s = perturb_pose(scenario, checker, scenario.start, rng)
        g = perturb_pose(scenario, checker, scenario.goal, rng, free_orientation=free_goal)
        out.append(
            scenario.replace(start=tuple(s), goal=tuple(g), meta=dict(scenario.meta, trial=k))
        )
    return out
