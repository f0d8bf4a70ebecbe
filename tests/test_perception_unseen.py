"""Unseen shelf as obstacles (perception._unseen): the cover is exact on the grid, keeps clear of
the moved body, and contains an object that no view saw."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from perception import (
    FloorCoverage,
    PerceptionParams,
    Prism,
    floor_coverage,
    look_at_pose,
    perceive,
    render_prisms,
    unseen_obstacles,
    view_coverage,
)
from perception._containment import stick_out
from perception._unseen import RECT_EPS, RECT_MAX_CELLS, _rectangles
from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse
from tests._fixtures_perception import SHELF_LOWER, SHELF_UPPER, K

RES = 0.004


def _blank(ny=40, nx=50, seen=False):
    z = np.zeros((ny, nx), bool)
    return FloorCoverage(z | seen, z.copy(), 0.0, 0.0, RES, 0.008)


def _cells_inside(rects, pts):
    inside = np.zeros(len(pts), bool)
    for r in rects:
        inside |= r.gauge(pts) <= 1.0
    return inside


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.05, 0.7))
def test_rectangles_cover_the_mask_exactly_and_stay_small(seed, density):
    rng = np.random.default_rng(seed)
    mask = rng.random((23, 37)) < density
    rects = _rectangles(mask, 5)
    raster = np.zeros_like(mask)
    for r0, r1, c0, c1 in rects:
        assert 0 < r1 - r0 <= 5 and 0 < c1 - c0 <= 5
        assert mask[r0:r1, c0:c1].all()  # a rectangle holds mask cells only
        raster[r0:r1, c0:c1] = True
    np.testing.assert_array_equal(raster, mask)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_obstacles_contain_every_corner_of_their_cells(seed):
    rng = np.random.default_rng(seed)
    cov = _blank()
    free = rng.random(cov.shape) < 0.3
    cov = FloorCoverage(free, np.zeros_like(free), 0.0, 0.0, RES, 0.008)
    rects = unseen_obstacles(cov, min_width=0.0)
    ny, nx = cov.shape
    rows, cols = np.nonzero(~free)
    corners = np.concatenate(
        [np.c_[(cols + dx) * RES, (rows + dy) * RES] for dx in (0, 1) for dy in (0, 1)]
    )
    # Corners shared with a free cell lie on the cover's edge: shrink toward the cell centre by
    # 1e-9 m so that the test asks for the cell, not for its free neighbour.
    centres = np.tile(np.c_[(cols + 0.5) * RES, (rows + 0.5) * RES], (4, 1))
    corners = corners + 1e-9 * np.sign(centres - corners)
    assert _cells_inside(rects, corners).all()
    # And no obstacle reaches into a free cell by more than its corner growth.
    fr, fc = np.nonzero(free)
    free_centres = np.c_[(fc + 0.5) * RES, (fr + 0.5) * RES]
    assert not _cells_inside(rects, free_centres).any()
    grow = 2.0 ** (RECT_EPS / 2.0) - 1.0
    for r in rects:
        assert max(r.a, r.b) <= 0.5 * RECT_MAX_CELLS * RES * (1 + grow) * (1 + 1e-5)


@settings(max_examples=30, deadline=None)
@given(
    st.floats(0.06, 0.14),
    st.floats(0.05, 0.11),
    st.floats(0.008, 0.04),
    st.floats(0.2, 1.0),
    st.floats(0.1, 2.0),
    st.floats(-3.2, 3.2),
)
def test_obstacles_keep_clear_of_the_moved_body_and_cover_the_rest(x, y, a, ratio, eps, theta):
    cov = _blank()
    body = Superellipse(a, a * ratio, eps, (x, y), theta)
    margin = 0.006
    rects = unseen_obstacles(cov, clear=[body], clear_margin=margin, min_width=0.0)
    ring = body.sample_boundary(2048)
    grid = cov.centers()
    corner = np.concatenate([r.sample_boundary(256) for r in rects])
    d_rect, _ = cKDTree(ring).query(corner)
    # Growth of the largest tile to contain its corners: 0.6 mm.
    grow = (2.0 ** (RECT_EPS / 2.0) - 1.0) * 0.5 * RECT_MAX_CELLS * RES
    assert (d_rect >= margin - grow - 1e-4).all()
    assert not _cells_inside(rects, body.sample_boundary(256)).any()
    # Everything farther than the margin plus a cell diagonal from the body is covered.
    d_grid, _ = cKDTree(ring).query(grid)
    far = (d_grid > margin + 2 * RES) & (body.gauge(grid) > 1.0)
    assert _cells_inside(rects, grid[far]).all()


def test_slivers_narrower_than_min_width_are_dropped_and_blocks_kept():
    free = np.ones((30, 30), bool)
    free[5, 5] = False  # one cell
    free[15:18, 15:18] = False  # 12 mm square
    cov = FloorCoverage(free, np.zeros_like(free), 0.0, 0.0, RES, 0.008)
    rects = unseen_obstacles(cov, min_width=0.008)
    assert not _cells_inside(rects, np.array([[5.5 * RES, 5.5 * RES]])).any()
    assert _cells_inside(rects, np.array([[16.5 * RES, 16.5 * RES]])).all()


def test_union_of_views_and_grid_mismatch():
    a = _blank()
    seen = np.zeros(a.shape, bool)
    seen[3, 4] = True
    occ = np.zeros(a.shape, bool)
    occ[7, 7] = True
    b = FloorCoverage(seen, occ, 0.0, 0.0, RES, 0.008)
    u = a.union(b)
    assert u.free[3, 4] and not u.free[7, 7] and u.free.sum() == 1
    with pytest.raises(ValidationError, match="coverage"):
        a.union(FloorCoverage(seen, occ, 0.001, 0.0, RES, 0.008))
    with pytest.raises(ValidationError, match="clear_margin"):
        unseen_obstacles(a, clear_margin=-1.0)


def test_floor_points_free_their_cell_and_object_points_block_theirs():
    pts = np.array([[0.0101, 0.0101, 0.001], [0.0501, 0.0501, 0.001], [0.0501, 0.0501, 0.03]])
    cov = floor_coverage(pts, pts[:, 2], ((0.0, 0.0), (0.1, 0.1)), band=0.008, resolution=RES)
    assert cov.free[2, 2]
    # The board under an overhang (a point above it in the same cell) is not free.
    assert cov.seen[12, 12] and not cov.free[12, 12]


# A low box hidden behind a tall one from the main camera.
_TALL = Prism(Superellipse(0.04, 0.02, 0.1, (0.0, -0.04), 0.0), 0.22)
_LOW = Prism(Superellipse(0.012, 0.012, 0.1, (0.0, 0.05), 0.0), 0.03)


def _render(T):
    return render_prisms(
        [_TALL, _LOW], K, T, 640, 480, SHELF_LOWER, SHELF_UPPER, return_labels=True
    )


def test_object_hidden_behind_a_tall_box_is_inside_the_obstacles():
    T = look_at_pose((0.0, -0.40, 0.55), (0.0, 0.0, 0.0))
    depth, labels = _render(T)
    assert not (labels == 1).any()  # the premise: no pixel of the low box
    roi = (tuple(np.add(SHELF_LOWER, 0.01)), tuple(np.subtract(SHELF_UPPER, 0.01)))
    perc = perceive(depth, K, T, params=PerceptionParams(roi=roi))
    assert len(perc.objects) == 1
    unseen = unseen_obstacles(perc.coverage, known=perc.obstacles)
    poly = [_LOW.footprint.sample_boundary(256)]
    # Without the unseen cover the hidden box is outside every obstacle; with it, inside.
    assert stick_out(poly, perc.obstacles)[0] > 0.01
    assert stick_out(poly, perc.obstacles + unseen)[0] <= 1e-3
    # A side view sees the board beside the tall box: the cover shrinks, the box stays in.
    T2 = look_at_pose((0.3, -0.35, 0.5), (0.0, 0.0, 0.0))
    d2, _ = _render(T2)
    both = perc.coverage.union(view_coverage(d2, K, T2, perc.plane, perc.coverage))
    assert both.free.sum() > perc.coverage.free.sum()
    unseen2 = unseen_obstacles(both, known=perc.obstacles)
    assert stick_out(poly, perc.obstacles + unseen2)[0] <= 1e-3
