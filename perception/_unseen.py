"""Unseen shelf as obstacles: what no view saw may hold an object.

One wrist view of a cluttered shelf does not see every object: a low toy behind a tall box
casts no pixel (measured on the mixed 200-seed batch at 653e8c3: 25 of the 30 episodes that
ended in a contact touched an object with fewer than 150 visible pixels, most with none). An
obstacle set built from the segments alone then lets the planner route through it. The rule
here makes the set safe by construction, for objects on the shelf surface:

* **Seen floor is free.** A cell of a top-down grid over the region of interest is *seen*
  when a depth point within ``band`` of the shelf plane falls in it: the camera saw the board
  there, so no object stands on it. One-cell holes between seen cells are closed (a 3 x 3
  closing): the board is sampled at one point per 2-3 mm at shelf range, finer than the
  cells, and no object is one cell wide. A cell where any view saw an object point (higher
  than ``band``) is not free, though the board under it was seen: a grazing side view sees
  the board under an overhang (a toy's arm) that the footprint still covers.
* **Everything else may be occupied**: cells neither seen nor inside a known obstacle (the
  perceived objects' parts) become obstacles, as axis-aligned rectangles (superellipses of
  exponent :data:`RECT_EPS`, scaled by ``2 ** (RECT_EPS / 2)`` so that they contain their
  cells' corners). Slivers narrower than ``min_width`` (an opening) are dropped: no object on
  the shelf is that thin in every direction.
* **The held object's own cells are its own.** Cells within ``clear_margin`` of the body
  being moved (its fitted footprint) are not obstacles: the body occupies them at the start,
  and its own hidden back lies there. An object hidden in that band is the one case this
  rule does not cover; it is narrower than the band and pressed against the target.

Views add up: the grid of each view is OR-ed (:meth:`FloorCoverage.union`), so a second view
from another arm pose shrinks the unseen set. What stays uncovered: objects lower than the
height threshold of the object points (their tops count as board), and objects thinner than
``min_width``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from perception._points import depth_to_points, validate_inputs
from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse

__all__ = ["RECT_EPS", "FloorCoverage", "floor_coverage", "unseen_obstacles", "view_coverage"]

# Exponent of the rectangles: nearly square corners, still a smooth convex shape. To contain
# its rectangle's corners the superellipse is scaled by 2 ** (RECT_EPS / 2) (1.7 %), and tiles
# of at most RECT_MAX_CELLS cells a side keep that growth under 0.6 mm.
RECT_EPS = 0.05
RECT_MAX_CELLS = 16
COVERAGE_RESOLUTION = 0.004  # metres per cell of the seen-floor grid
WALL_RIM = 0.012  # metres along the region's edge where object points do not block a cell


@dataclass(frozen=True)
class FloorCoverage:
    """Where the shelf surface was seen free, as a top-down grid in the world ``xy`` frame.

    Cell ``(row, col)`` covers ``x in [x0 + col * resolution, x0 + (col + 1) * resolution)``
    and the same for ``y`` and rows.

    Parameters
    ----------
    seen : ndarray, shape (ny, nx), bool
        A board point fell in the cell, in some view.
    occupied : ndarray, shape (ny, nx), bool
        An object point (above the board band) fell in the cell, in some view: a grazing view
        sees the board under an overhang (a toy's arm, a mug's handle) whose footprint still
        covers the cell.
    x0, y0 : float
        Lower corner of the grid (m).
    resolution : float
        Cell size (m).
    band : float
        Height (m) under which a point counts as board.
    roi : ((float, float), (float, float))
        The region of interest the grid covers (it may end inside the last cells).
    """

    seen: np.ndarray = field(repr=False)
    occupied: np.ndarray = field(repr=False)
    x0: float
    y0: float
    resolution: float
    band: float
    roi: tuple | None = None

    @property
    def shape(self):
        return self.seen.shape

    @property
    def free(self):
        """Cells seen as board and under no object point, shape (ny, nx), bool."""
        return self.seen & ~self.occupied

    def centers(self):
        """Cell centres, shape (ny * nx, 2), row-major."""
        ny, nx = self.seen.shape
        X, Y = np.meshgrid(
            self.x0 + self.resolution * (np.arange(nx) + 0.5),
            self.y0 + self.resolution * (np.arange(ny) + 0.5),
        )
        return np.column_stack([X.ravel(), Y.ravel()])

    def union(self, other):
        """What either view saw (the grids must be the same)."""
        same = (
            self.seen.shape == other.seen.shape
            and np.isclose(self.x0, other.x0)
            and np.isclose(self.y0, other.y0)
            and np.isclose(self.resolution, other.resolution)
        )
        if not same:
            raise ValidationError(
                "coverage", f"{other.seen.shape} at ({other.x0}, {other.y0})", "not this grid"
            )
        return FloorCoverage(
            self.seen | other.seen,
            self.occupied | other.occupied,
            self.x0,
            self.y0,
            self.resolution,
            max(self.band, other.band),
            self.roi,
        )

    @property
    def free_fraction(self):
        return float(self.free.mean()) if self.seen.size else 0.0


def floor_coverage(points, heights, roi, band, resolution=COVERAGE_RESOLUTION):
    """The seen-floor grid of one view.

    Parameters
    ----------
    points : ndarray, shape (n_points, 3)
        World points of the view's valid pixels.
    heights : ndarray, shape (n_points,)
        Their heights above the shelf plane (m).
    roi : ((float, float), (float, float))
        ``((x_min, y_min), (x_max, y_max))``: the grid's extent (the shelf interior).
    band : float
        Points within ``band`` of the plane are board (the object points' height threshold);
        higher ones are object points.
    resolution : float
        Cell size (m).

    Returns
    -------
    FloorCoverage
    """
    (x_lo, y_lo), (x_hi, y_hi) = roi
    nx = max(1, int(np.ceil((x_hi - x_lo) / resolution)))
    ny = max(1, int(np.ceil((y_hi - y_lo) / resolution)))
    h = np.asarray(heights, float)
    xy = np.asarray(points, float)[:, :2]
    ix = np.floor((xy[:, 0] - x_lo) / resolution).astype(np.int64)
    iy = np.floor((xy[:, 1] - y_lo) / resolution).astype(np.int64)
    # Only points over the region of interest: the shelf walls' inner faces stand just
    # outside it, and would mark the cells along them occupied.
    inside = (xy[:, 0] >= x_lo) & (xy[:, 0] <= x_hi) & (xy[:, 1] >= y_lo) & (xy[:, 1] <= y_hi)
    inside &= (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    board = inside & (np.abs(h) < band)
    # Depth noise scatters the walls' points along their rays, up to a centimetre into the
    # region from a grazing side view: object points within WALL_RIM of its edge do not count
    # (an object against a wall is wider than that and marks the cells next to it; the board
    # under it stays unseen).
    rim = (
        (xy[:, 0] < x_lo + WALL_RIM)
        | (xy[:, 0] > x_hi - WALL_RIM)
        | (xy[:, 1] < y_lo + WALL_RIM)
        | (xy[:, 1] > y_hi - WALL_RIM)
    )
    above = inside & (h >= band) & ~rim
    seen = np.zeros((ny, nx), np.uint8)
    seen[iy[board], ix[board]] = 1
    seen = cv2.morphologyEx(seen, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    occupied = np.zeros((ny, nx), np.uint8)
    occupied[iy[above], ix[above]] = 1
    # One cell of dilation: a rounded object's rim lower than the band (a duck's belly) is
    # board to this rule; it lies within a cell of the object points above it.
    occupied = cv2.dilate(occupied, np.ones((3, 3), np.uint8)).astype(bool)
    roi = ((float(x_lo), float(y_lo)), (float(x_hi), float(y_hi)))
    return FloorCoverage(
        seen.astype(bool), occupied, float(x_lo), float(y_lo), float(resolution), float(band), roi
    )


def view_coverage(depth, intrinsics, camera_pose, plane, like):
    """The seen-floor grid of another view of the same shelf.

    Parameters
    ----------
    depth : array-like, shape (H, W)
        Metric z-depth of the view (NaN, inf or 0: missing).
    intrinsics : array-like, shape (3, 3)
    camera_pose : array-like, shape (4, 4)
        ``world_from_camera`` of the view.
    plane : PlaneModel
        The shelf plane (from the main view's :func:`perception.perceive`).
    like : FloorCoverage
        The main view's grid: same extent, cells and board band.

    Returns
    -------
    FloorCoverage
    """
    depth, K, T = validate_inputs(depth, intrinsics, camera_pose)
    points, _ = depth_to_points(depth, K, T)
    roi = like.roi
    if roi is None:
        ny, nx = like.shape
        roi = ((like.x0, like.y0), (like.x0 + nx * like.resolution, like.y0 + ny * like.resolution))
    return floor_coverage(points, plane.height(points), roi, like.band, like.resolution)


def _rectangles(mask, max_cells):
    """Axis-aligned rectangles ``(r0, r1, c0, c1)`` (half-open) whose union is ``mask``, none
    more than ``max_cells`` cells on a side.

    Greedy, in row-major order from each cell no rectangle covers yet: the longest run to the
    right, then down while the whole run stays in the mask. Rectangles may overlap, which
    keeps them fewer (median 104 per episode over the mixed 200-seed batch of session 8).
    """
    mask = np.asarray(mask, bool)
    ny, nx = mask.shape
    covered = np.zeros_like(mask)
    out = []
    for r, c in np.argwhere(mask).tolist():
        if covered[r, c]:
            continue
        row = mask[r, c : min(c + max_cells, nx)]
        c1 = c + (int(np.argmin(row)) if not row.all() else row.size)
        r1 = r + 1
        while r1 < min(r + max_cells, ny) and mask[r1, c:c1].all():
            r1 += 1
        covered[r:r1, c:c1] = True
        out.append((r, r1, c, c1))
    return out


def unseen_obstacles(coverage, known=(), clear=(), clear_margin=0.006, min_width=0.008):
    """Obstacles covering the shelf cells that no view saw and no known obstacle covers.

    Parameters
    ----------
    coverage : FloorCoverage
    known : sequence of Superellipse
        Obstacles already handed to the planner (their cells need no second cover).
    clear : sequence of Superellipse
        The moved body's footprint(s): cells within ``clear_margin`` of them stay free.
    clear_margin : float
        Metres.
    min_width : float
        Unseen slivers narrower than this in every direction are dropped (m).

    Returns
    -------
    tuple of Superellipse
        Axis-aligned rectangles (exponent :data:`RECT_EPS`), each containing its cells.
    """
    if clear_margin < 0 or not np.isfinite(clear_margin):
        raise ValidationError("clear_margin", clear_margin, "expected metres >= 0")
    if min_width < 0 or not np.isfinite(min_width):
        raise ValidationError("min_width", min_width, "expected metres >= 0")

    res = coverage.resolution
    ny, nx = coverage.shape
    # A cell whose centre is inside a known obstacle is covered: the rest of it lies within
    # half a cell diagonal of that obstacle, too thin to hide an object.
    taken = np.zeros((ny, nx), bool)
    for s in known:
        _mark(coverage, s, 0.0, taken)
    # Every cell that comes within clear_margin of the body (its centre within clear_margin
    # plus half a cell diagonal of it) stays free: the cells left are all farther.
    free = np.zeros((ny, nx), bool)
    for s in clear:
        _mark(coverage, s, clear_margin + res / np.sqrt(2.0), free)
    # Object points over seen board block their cell even next to a known obstacle: there
    # they are its object's parts that the obstacle does not hold (tried: leaving those
    # within 8 mm of it free let an episode touch a toy's hidden arm).
    unseen = (~coverage.free & ~taken & ~free).astype(np.uint8)
    k = max(1, int(np.ceil(min_width / res)))
    if k > 1:
        unseen = cv2.morphologyEx(unseen, cv2.MORPH_OPEN, np.ones((k, k), np.uint8))
    grow = 2.0 ** (RECT_EPS / 2.0) * (1.0 + 1e-6)
    out = []
    for r0, r1, c0, c1 in _rectangles(unseen.astype(bool), RECT_MAX_CELLS):
        cx = coverage.x0 + res * 0.5 * (c0 + c1)
        cy = coverage.y0 + res * 0.5 * (r0 + r1)
        a, b = 0.5 * res * (c1 - c0) * grow, 0.5 * res * (r1 - r0) * grow
        out.append(Superellipse(a, b, RECT_EPS, (cx, cy), 0.0))
    return tuple(out)


def _mark(coverage, s, reach, out):
    """Set ``out`` (shape of the grid) where a cell centre is inside ``s`` or, with
    ``reach > 0``, within ``reach`` of it. Only the cells of the shape's bounding box (grown
    by ``reach``) are tested.

    Distances are to the nearest of 1024 boundary samples: the chords between samples lie
    inside a convex shape, so the sampled distance over-estimates by at most their sagitta,
    micrometres at centimetre size (a cell near the limit then stays an obstacle)."""
    res = coverage.resolution
    ny, nx = coverage.shape
    r = max(s.a, s.b) * np.sqrt(2.0) + reach
    c0 = max(0, int(np.floor((s.center[0] - r - coverage.x0) / res)))
    c1 = min(nx, int(np.ceil((s.center[0] + r - coverage.x0) / res)) + 1)
    r0 = max(0, int(np.floor((s.center[1] - r - coverage.y0) / res)))
    r1 = min(ny, int(np.ceil((s.center[1] + r - coverage.y0) / res)) + 1)
    if c0 >= c1 or r0 >= r1:
        return
    X, Y = np.meshgrid(
        coverage.x0 + res * (np.arange(c0, c1) + 0.5),
        coverage.y0 + res * (np.arange(r0, r1) + 0.5),
    )
    pts = np.column_stack([X.ravel(), Y.ravel()])
    hit = s.gauge(pts) <= 1.0
    if reach > 0 and not hit.all():
        rest = np.flatnonzero(~hit)
        d, _ = cKDTree(s.sample_boundary(1024)).query(pts[rest])
        hit[rest[d <= reach]] = True
    out[r0:r1, c0:c1] |= hit.reshape(r1 - r0, c1 - c0)
