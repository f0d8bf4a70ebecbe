"""Shared helpers for the episode tests: a fake episode function for the batch machinery, and
small real episodes (320x240 images) cached per test session."""

from __future__ import annotations

import os
import time

FAKE_FN = "tests._fixtures_episode:fake_episode"
SIZE = (640, 480)  # the pipeline default; perception raises on some scenes at 320x240


def fake_episode(seed, *, crash_seeds=(), raise_seeds=(), hang_seeds=(), sleep=0.0, marker=None):
    """A deterministic stand-in for one episode: success iff seed % 3 != 0.

    ``crash_seeds`` kill the worker process outright (no Python exception to catch),
    ``raise_seeds`` raise, ``hang_seeds`` sleep far beyond any test timeout. ``marker``: a
    folder where each call leaves a file, so tests can count how often a seed actually ran.
    """
    if marker:
        with open(os.path.join(marker, f"{seed}-{time.monotonic_ns()}"), "w"):
            pass
    if seed in crash_seeds:
        os._exit(3)
    if seed in raise_seeds:
        raise RuntimeError(f"boom at seed {seed}")
    if seed in hang_seeds:
        time.sleep(3600)
    time.sleep(sleep)
    ok = seed % 3 != 0
    return {
        "seed": seed,
        "success": ok,
        "reason": None if ok else "no_path",
        "detail": None if ok else "passage_too_narrow",
        "ground_truth_feasible": ok or seed % 2 == 0,
        "times": {"plan": 0.01 * (seed % 5), "total": 0.1},
        "execution": {"contacts": [], "max_displacement": 0.0},
        "pid": os.getpid(),
    }


# -- hand-made shelf scenes ------------------------------------------------------------------
# The arm holds the target from above (suction on its top face): a target taller than its
# neighbours keeps the wrist clear of them, as in the default scene.
TALL = 0.33


def _shelf():
    import robots

    return robots.default_scene().shelf


def detour_scene(intrusion=0.01):
    """A block reaching down from the upper side wall cuts ``intrusion`` metres into the band
    the target (20 mm wide) would sweep on the straight way out: it must go round below, where
    there is ample room. Seen 2 cm higher than it is, the block looks clear of the straight
    way, which then runs through it."""
    import robots
    from retrieval.geometry import Superellipse

    sh = _shelf()
    y0 = -0.116
    tgt = robots.SceneObject("target", Superellipse(0.035, 0.01, 1.0, (0.06, y0), 0.0), TALL)
    lo, hi = y0 + 0.01 - intrusion, sh.y_max - 0.004
    blk = Superellipse(0.04, (hi - lo) / 2, 0.2, (0.25, (lo + hi) / 2), 0.0)
    return robots.ShelfScene(
        sh, (tgt, robots.SceneObject("block", blk, 0.25)), "target", name="detour"
    )


def hidden_scene():
    """A tall box stands across the lower part of the shelf in front of the target, from the
    lower wall up to y = -0.09: the way out goes above it. In its shadow, seen from the main
    view, a low cylinder (3 cm tall) stands just above the target's straight line to the box's
    upper corner: the shortest way out runs through it."""
    import robots
    from retrieval.geometry import Superellipse

    sh = _shelf()
    tgt = robots.SceneObject("target", Superellipse(0.035, 0.01, 1.0, (0.06, -0.116), 0.0), TALL)
    lo, hi = sh.y_min + 0.004, -0.09
    box = Superellipse(0.03, (hi - lo) / 2, 0.1, (0.28, (lo + hi) / 2), 0.0)
    low = Superellipse(0.012, 0.012, 1.0, (0.17, -0.095), 0.0)
    objs = (
        tgt,
        robots.SceneObject("box", box, 0.3),
        robots.SceneObject("low", low, 0.03, kind="cylinder"),
    )
    return robots.ShelfScene(sh, objs, "target", name="hidden")


def blocked_scene(gap=0.008):
    """A row of blocks across the whole shelf in front of the target, every gap (also at the
    walls) ``gap`` wide: narrower than the target's 20 mm minor width, so no exit exists."""
    import robots
    from retrieval.geometry import Superellipse

    sh = _shelf()
    n = 5
    w = (sh.width - (n + 1) * gap) / n
    tgt = robots.SceneObject("target", Superellipse(0.035, 0.01, 1.0, (0.06, -0.116), 0.0), TALL)
    objs = [tgt]
    for k in range(n):
        yc = sh.y_min + gap + w / 2 + k * (w + gap)
        objs.append(
            robots.SceneObject(f"block_{k}", Superellipse(0.03, w / 2, 0.2, (0.30, yc), 0.0), 0.25)
        )
    return robots.ShelfScene(sh, tuple(objs), "target", name="blocked")


def flat_target_scene(height=0.004):
    """Only a target lower than perception's object threshold (8 mm): the camera sees an
    empty shelf."""
    import robots
    from retrieval.geometry import Superellipse

    tgt = robots.SceneObject("target", Superellipse(0.035, 0.01, 1.0, (0.2, -0.116), 0.0), height)
    return robots.ShelfScene(_shelf(), (tgt,), "target", name="flat")
