"""Shared scenes for the robots tests."""

from __future__ import annotations

import numpy as np

from retrieval.geometry import Superellipse
from robots import SceneObject, ShelfScene, ShelfSpec

TARGET_Y = -0.12


def corridor_scene(obstacle_dy=0.0, kind="superellipse"):
    """Target at the back, one obstacle on the straight line to the front (offset by dy)."""
    shelf = ShelfSpec()
    target = SceneObject("target", Superellipse(0.035, 0.010, 1.0, (0.10, TARGET_Y), 0.0), 0.33)
    if kind == "cylinder":
        fp = Superellipse(0.03, 0.03, 1.0, (0.25, TARGET_Y + obstacle_dy), 0.0)
    else:
        fp = Superellipse(0.03, 0.025, 0.5, (0.25, TARGET_Y + obstacle_dy), 0.3)
    obst = SceneObject("block", fp, 0.28, kind)
    return ShelfScene(shelf, (target, obst), "target", goal=(0.50, TARGET_Y), name="corridor")


def straight_path(scene, x_end=0.40, n=5):
    t = scene.target_object.footprint
    xs = np.linspace(t.center[0], x_end, n)
    return np.c_[xs, np.full(n, t.center[1]), np.full(n, t.theta)]


def wall_slot_scene(target_height=0.33, slot=0.024):
    """A barrier across the shelf leaving one slot of width ``slot`` along the left side wall.

    The 20 mm wide target fits the default 24 mm slot, but its suction cup (radius 15 mm,
    centred on the target) would then overlap the wall when the target's top is below the
    wall tops.
    """
    shelf = ShelfSpec()
    mid = (shelf.y_min + slot + shelf.y_max) / 2
    half = (shelf.y_max - shelf.y_min - slot) / 2
    target = SceneObject("target", Superellipse(0.035, 0.010, 1.0, (0.10, mid), 0.0), target_height)
    barrier = SceneObject("barrier", Superellipse(0.03, half, 0.1, (0.25, mid), 0.0), 0.28)
    return ShelfScene(shelf, (target, barrier), "target", goal=(0.50, mid), name="wall-slot")
