"""Compile perception's Numba kernels ahead of their first use: ``python -m perception._warmup``.

The kernels compile the first time a process calls them and are cached next to their modules
(``perception/__pycache__``). On a fresh clone that first call takes about a minute on the
2-core machine, and whatever ran it (an episode, a benchmark) would report that minute as its
perception time; ``scripts/setup.sh`` runs this once instead. With the cache in place a process
only loads the kernels it calls.
"""

from __future__ import annotations

import time

import numpy as np

from perception._pipeline import perceive
from perception._synthetic import (
    add_depth_noise,
    default_intrinsics,
    look_at_pose,
    random_prisms,
    render_prisms,
)
from retrieval.geometry._enclose import enclose, hull_points

__all__ = ["warm_up"]


def warm_up(seed=0):
    """Run :func:`perception.perceive` on two analytic frames (clean, and with noise and
    dropout) of random prisms, compiling or loading every kernel of its default path.

    Returns
    -------
    float
        Seconds taken.
    """
    t = time.perf_counter()
    rng = np.random.default_rng(seed)
    K = default_intrinsics(640, 480, 60.0)
    T = look_at_pose((0.0, -0.40, 0.55), (0.0, 0.0, 0.0))
    prisms = random_prisms(rng, 8)
    depth = render_prisms(
        prisms, K, T, 640, 480, shelf_lower=(-0.35, -0.25), shelf_upper=(0.35, 0.25)
    )
    for frame in (depth, add_depth_noise(depth, 0.002, 0.03, rng)):
        result = perceive(frame, K, T)
        if result.status != "ok":
            raise RuntimeError(f"warm-up frame not perceived: {result.status} {result.message}")
    # The enclosing-superellipse kernels outside perceive's default path: without growth
    # (episode bodies, mesh bounds: retrieval.geometry._enclose.enclose) and the hull alone.
    enclose(hull_points(rng.normal(0.0, 0.02, (32, 2))))
    return time.perf_counter() - t


if __name__ == "__main__":
    print(f"perception kernels ready ({warm_up():.1f} s)")
