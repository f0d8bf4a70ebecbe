"""The shipped default scene: the paper's real 2D narrow-passage scene on the shelf.

Obstacles: the 8 superellipses fitted by the paper's authors to their tabletop objects
(``/work/shared/scenes/paper_narrow_2d.txt``; public code synergylab-ntu/Voronoi-Superquadrics,
columns a, b, eps, cx, cy, theta, metres/radians), kept at the paper's coordinates (translation
zero): the shelf interior ``[0, 0.455] x [-0.300, 0.060]`` is built around them (the side
walls where the planner's built-in ``paper-narrow-2d`` workspace has its edges), open at +x
where the paper's goal ``[0.4, -0.17]`` lies.

Target: an ellipse (eps = 1) of semi-axes 35 mm x 10 mm at the paper's start
``[0.0489, -0.1493]``, long axis along y (theta = pi/2), 0.33 m tall (the tallest object: it is
held by a suction cup on its top, see :mod:`robots._world`); it fits the 23-32 mm gaps only
when aligned with them, and never the 12.5 mm one. Goal: ``[0.50, -0.17]``, the paper's
goal row moved just past the open front.

``build_default_scene()`` recomputes the scene; ``robots/data/default_scene.json`` is its saved
form (a test checks they agree).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from retrieval.geometry import Superellipse
from robots._scene import SceneObject, ShelfScene, ShelfSpec, load_scene, save_scene

__all__ = ["PAPER_OBSTACLES", "DEFAULT_SCENE_PATH", "build_default_scene", "default_scene"]

DEFAULT_SCENE_PATH = Path(__file__).parent / "data" / "default_scene.json"

# a, b, eps, cx, cy, theta (paper_narrow_2d.txt, verbatim).
PAPER_OBSTACLES = np.array(
    [
        [0.0673554782636699, 0.0689576082024499, 1.01007586094759, 0.296194685907200, -0.174536214946745, -2.79222308821738],  # noqa: E501
        [0.0340295535849556, 0.0659625880289237, 0.0945537135123447, 0.381786466689170, -0.0722233215126290, -2.22233009241378],  # noqa: E501
        [0.0521446041515254, 0.0351803824503460, 0.159659543191639, 0.137036912664411, -0.198639544958104, 1.62650781418238],  # noqa: E501
        [0.0357651835637329, 0.0349964770985397, 0.226706897873248, 0.135841649546474, -0.135097286683826, 1.53352141203512],  # noqa: E501
        [0.0342646170996485, 0.0345984413894670, 0.111619106118759, 0.234588947338938, -0.0650102329067118, 3.15724743228591],  # noqa: E501
        [0.0343028914441385, 0.0341800477259898, 0.0869580898838730, 0.234288502557136, -0.0179071551079991, 1.52677014555401],  # noqa: E501
        [0.0345298888513869, 0.0349615120388748, 0.159838157548769, 0.135003590103764, -0.0349963425929118, -1.86213602247859],  # noqa: E501
        [0.0358937942069177, 0.0348269957041967, 0.192622812265083, 0.394895966251423, -0.0221823306398295, -2.73692008148004],  # noqa: E501
    ]
)  # fmt: skip
PAPER_START = (0.0489, -0.1493)
OFFSET = (0.0, 0.0)  # translation applied to the paper's coordinates
OBSTACLE_HEIGHTS = (0.29, 0.27, 0.31, 0.28, 0.30, 0.26, 0.29, 0.31)
TARGET_HEIGHT = 0.33


def build_default_scene():
    """The default scene computed from the paper's numbers (see the module docstring)."""
    shelf = ShelfSpec(x_min=0.0, x_max=0.455, y_min=-0.300, y_max=0.060)
    dx, dy = OFFSET
    objs = [
        SceneObject(
            "target",
            Superellipse(0.035, 0.010, 1.0, (PAPER_START[0] + dx, PAPER_START[1] + dy), np.pi / 2),
            TARGET_HEIGHT,
        )
    ]
    for i, (a, b, e, x, y, th) in enumerate(PAPER_OBSTACLES):
        objs.append(
            SceneObject(
                f"obj_{i}", Superellipse(a, b, e, (x + dx, y + dy), th), OBSTACLE_HEIGHTS[i]
            )
        )
    return ShelfScene(
        shelf=shelf,
        objects=tuple(objs),
        target="target",
        seed=None,
        goal=(0.50 + dx, -0.17 + dy),
        name="paper-narrow-shelf",
    )


def default_scene():
    """The shipped default scene (loaded from ``robots/data/default_scene.json``)."""
    return load_scene(DEFAULT_SCENE_PATH)


if __name__ == "__main__":  # pragma: no cover - regeneration helper
    save_scene(build_default_scene(), DEFAULT_SCENE_PATH)
    print(DEFAULT_SCENE_PATH)
