"""Shared synthetic scenes for the perception tests (analytic renders, no simulator)."""

from __future__ import annotations

import functools

import numpy as np

from perception import Prism, default_intrinsics, look_at_pose, render_prisms
from retrieval.geometry import Superellipse

# A wrist-camera-like view: 0.55 m above the board, looking down and forward at 54 degrees.
CAMERA_EYE = (0.0, -0.40, 0.55)
CAMERA_TARGET = (0.0, 0.0, 0.0)
SHELF_LOWER = (-0.35, -0.25)
SHELF_UPPER = (0.35, 0.25)
K = default_intrinsics(640, 480, 60.0)
T = look_at_pose(CAMERA_EYE, CAMERA_TARGET)


def render(prisms, camera_pose=T, intrinsics=K):
    """Clean depth image (float32, NaN off the shelf board) of the prisms."""
    return render_prisms(
        prisms, intrinsics, camera_pose, 640, 480, shelf_lower=SHELF_LOWER, shelf_upper=SHELF_UPPER
    )


def row_of_shapes(eps_values, a, b, y=0.0, height=0.08, theta=0.35, spacing=0.1):
    """Prisms in a row along x, one per exponent, all with semi-axes ``a, b``."""
    n = len(eps_values)
    xs = (np.arange(n) - (n - 1) / 2) * spacing
    return [
        Prism(Superellipse(a, b, float(e), (float(x), y), theta + 0.4 * i), height)
        for i, (e, x) in enumerate(zip(eps_values, xs, strict=True))
    ]


@functools.cache
def cached_render(key):
    """Render of one of the named scenes below (each render takes about a second)."""
    return render(SCENES[key]())


def _touching_same_height():
    r = 0.03
    return [
        Prism(Superellipse(r, r, 1.0, (-r, 0.0), 0.0), 0.09),
        Prism(Superellipse(r, r, 1.0, (r + 0.0005, 0.0), 0.0), 0.09),
    ]


def _touching_box_cylinder():
    # A box and a cylinder 1 mm apart, of different heights (10 and 6 cm).
    return [
        Prism(Superellipse(0.04, 0.025, 0.1, (-0.04, 0.0), 0.0), 0.10),
        Prism(Superellipse(0.025, 0.025, 1.0, (0.0 + 0.026, 0.0), 0.0), 0.06),
    ]


def _occluded():
    # A taller box in front of (closer to the camera than) a low cylinder: it hides about the
    # third of the cylinder's top nearest to it.
    return [
        Prism(Superellipse(0.05, 0.02, 0.2, (0.0, -0.03), 0.0), 0.09),
        Prism(Superellipse(0.03, 0.03, 1.0, (0.0, 0.035), 0.0), 0.05),
    ]


SCENES = {
    "aspect1": lambda: row_of_shapes([0.1, 0.6, 1.0, 1.5, 1.9], 0.03, 0.03),
    "aspect2.5": lambda: row_of_shapes([0.1, 0.6, 1.0, 1.5, 1.9], 0.045, 0.018),
    "aspect5": lambda: row_of_shapes([0.1, 0.6, 1.0, 1.5, 1.9], 0.05, 0.01),
    "touching_same_height": _touching_same_height,
    "touching_box_cylinder": _touching_box_cylinder,
    "occluded": _occluded,
    "empty": lambda: [],
}


# Bench scene 54 (robots generator) with sigma = 2 mm merged two objects 3.9 mm apart whose
# tops differ by 8.8 mm: the camera and the nine footprints of that scene, rendered
# analytically (29-33 cm tall prisms on a board at z = 0).
SCENE54_K = np.array([[415.69219382, 0.0, 320.0], [0.0, 415.69219382, 239.0], [0.0, 0.0, 1.0]])
SCENE54_T = np.array(
    [
        [2.18686317e-07, 9.35886139e-01, -3.52302618e-01, 5.55002391e-01],
        [1.0, -1.13040060e-07, 3.20445225e-07, -1.20001622e-01],
        [2.60075935e-07, -3.52302618e-01, -9.35886139e-01, 8.69994640e-01],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
SCENE54_SHELF = ((0.0, -0.27), (0.455, 0.03))


# Rows (a, b, eps, x, y, theta, height); objects 2 and 3 are the pair that merged.
SCENE54_ROWS = (
    (0.032225, 0.010556, 0.463723, 0.094539, -0.213376, -0.281013, 0.33),
    (0.028214, 0.048159, 0.05, 0.275694, -0.056485, 2.71183, 0.307894),
    (0.029335, 0.044227, 0.639909, 0.185438, -0.071048, 2.032655, 0.289781),
    (0.026016, 0.025776, 0.718141, 0.126276, -0.117661, 0.82031, 0.298573),
    (0.038624, 0.049672, 0.415095, 0.348434, -0.168432, -1.067222, 0.272623),
    (0.025382, 0.025382, 1.0, 0.159892, -0.011452, 3e-06, 0.290774),
    (0.038233, 0.032191, 1.314452, 0.181919, -0.153826, -2.64488, 0.262457),
    (0.037187, 0.033697, 0.212896, 0.369203, -0.012206, -2.998222, 0.266001),
    (0.039661, 0.026333, 0.05, 0.184477, -0.216584, 3.085679, 0.282887),
)


@functools.cache
def scene54_render():
    """The prisms of bench scene 54 and their clean depth image from its camera."""
    prisms = [Prism(Superellipse(r[0], r[1], r[2], (r[3], r[4]), r[5]), r[6]) for r in SCENE54_ROWS]
    depth = render_prisms(
        prisms,
        SCENE54_K,
        SCENE54_T,
        640,
        480,
        shelf_lower=SCENE54_SHELF[0],
        shelf_upper=SCENE54_SHELF[1],
    )
    return prisms, depth


def scene54_noisy_frames():
    """Scene 54's clean depth and a noisy copy (sigma 2 mm, 3 % dropout), with its camera and
    the benchmark's parameters (the shelf's region of interest)."""
    from perception._cli import ROI_MARGIN
    from perception._synthetic import add_depth_noise
    from perception._types import PerceptionParams

    _prisms, depth = scene54_render()
    noisy = add_depth_noise(depth, 0.002, 0.03, np.random.default_rng(5))
    (x0, y0), (x1, y1) = SCENE54_SHELF
    m = ROI_MARGIN
    params = PerceptionParams(roi=((x0 + m, y0 + m), (x1 - m, y1 - m)))
    return [depth, noisy], SCENE54_K, SCENE54_T, params
