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
    from perception._synthetic import add_depth_noise
    from perception._types import ROI_MARGIN, PerceptionParams

    _prisms, depth = scene54_render()
    noisy = add_depth_noise(depth, 0.002, 0.03, np.random.default_rng(5))
    (x0, y0), (x1, y1) = SCENE54_SHELF
    m = ROI_MARGIN
    params = PerceptionParams(roi=((x0 + m, y0 + m), (x1 - m, y1 - m)))
    return [depth, noisy], SCENE54_K, SCENE54_T, params


def split_markers_by_levels(dt, ratio, min_peak):
    """Brute-force reference of ``perception._segment._split_markers``: the component tree
    of the upper level sets ``{dt >= t}`` with one OpenCV connected-components labelling per
    level of the ladder (the definition, level by level; the production kernel grows the same
    tree by union-find in one pass)."""
    import cv2

    from perception._segment import _ladder, _u8

    full = np.zeros(dt.shape, np.int32)
    ladder = _ladder(dt, min_peak)
    if ladder is None:
        return full
    crop, levels = ladder
    dt = np.ascontiguousarray(dt[crop])
    markers = full[crop]  # a view: writes land in ``full``
    # The cells that reach the lowest level, grouped by the first level they reach: the cells
    # of level i are then a prefix and its ring (the cells new at level i) a slice, so each
    # level costs one connected-components call plus work on its ring and components only.
    cells = np.flatnonzero(dt.ravel() >= min_peak)
    vals = dt.ravel()[cells].astype(np.float64)  # same dtype as peaks: ufunc.at fast path
    first_level = np.searchsorted(-levels, -vals, side="left")  # smallest i: val >= levels[i]
    # Few levels: a stable sort of 16-bit keys is a radix sort.
    order = np.argsort(first_level.astype(np.uint16), kind="stable")
    cells, vals = cells[order], vals[order]
    ends = np.cumsum(np.bincount(first_level, minlength=levels.size))
    flat_markers = markers.ravel()
    prev_labr, prev = None, {}
    prev_rep = np.zeros(0, np.int64)  # one cell of each previous component (index = label)
    k_prev = 0
    n_mark = 0
    for t, k_t in zip(levels, ends.tolist(), strict=True):
        n, lab_img = cv2.connectedComponents(_u8(dt >= t), connectivity=8)
        labr = lab_img.ravel()
        ring_cells, ring_vals = cells[k_prev:k_t], vals[k_prev:k_t]
        ring_lab = labr[ring_cells]
        # Only components born at this level need their peak: all their cells are in the ring.
        peaks = np.zeros(n)
        np.maximum.at(peaks, ring_lab, ring_vals)
        # Every component holds a previous one or was born in the ring: one cell of each
        # (any, whichever write lands) comes from those two small sets.
        rep = np.zeros(n, np.int64)
        rep[ring_lab] = ring_cells
        children = {}
        if prev:
            ids = np.arange(1, len(prev_rep))
            parents = labr[prev_rep[1:]]
            rep[parents] = prev_rep[1:]
            for cid, par in zip(ids.tolist(), parents.tolist(), strict=True):
                children.setdefault(par, []).append(cid)
        cur = {}
        for k in range(1, n):
            kids = children.get(k, [])
            if not kids:
                cur[k] = (float(peaks[k]), False)
                continue
            strong = [c for c in kids if t < ratio * prev[c][0]]
            split = any(prev[c][1] for c in kids)
            if len(strong) + sum(prev[c][1] for c in kids if c not in strong) >= 2:
                prev_cells = cells[:k_prev]
                prev_lab = prev_labr[prev_cells]
                for c in strong:
                    if not prev[c][1]:
                        n_mark += 1
                        flat_markers[prev_cells[prev_lab == c]] = n_mark
                split = True
            cur[k] = (max(prev[c][0] for c in kids), split)
        prev_labr, prev, prev_rep, k_prev = labr, cur, rep, k_t
    # Components of the lowest level never split: one marker each, on their unmarked cells.
    new_id = np.zeros(len(prev_rep), np.int32)
    for k, (_pk, split) in prev.items():
        if not split:
            n_mark += 1
            new_id[k] = n_mark
    last = cells[:k_prev]
    ids = new_id[prev_labr[last]]
    fill = (ids > 0) & (flat_markers[last] == 0)
    flat_markers[last[fill]] = ids[fill]
    markers[:] = flat_markers.reshape(markers.shape)
    return full
