"""Sub-pixel outline points of an object's top face, from the depth image.

A boundary cell of a height map lies on average half a point spacing *inside* the true outline
(the last sample before the edge is, on average, half a spacing short of it), which at 0.5-0.7 m
range is 0.5-1 mm of systematic shrinkage. Instead, each outline point here is the midpoint of
an inside/outside pixel pair: the rays of a top-face pixel and of its 4-neighbour outside the top
face are both intersected with the horizontal plane at the inside point's height, and the edge
is put halfway between. That estimate is unbiased to first order, whatever the range and the
viewing angle.

The same pair says what is outside the edge: if the outside pixel is markedly closer to the
camera than the inside one, something in front hides the object there (an occlusion edge,
not the outline); a missing outside pixel says nothing and the pair is skipped.
"""

from __future__ import annotations

import numpy as np

__all__ = ["top_edge_points"]

_DIRS = ((0, 1), (0, -1), (1, 0), (-1, 0))


def _rays(K, T, rows, cols):
    yn = (rows - K[1, 2]) / K[1, 1]
    xn = (cols - K[0, 2] - K[0, 1] * yn) / K[0, 0]
    cam = np.stack([xn, yn, np.ones_like(xn)], axis=-1)
    return cam @ T[:3, :3].T


def top_edge_points(member, own, offset, depth, heights, K, T, plane, occlusion_tol):
    """Outline points of one object's top face.

    Parameters
    ----------
    member : ndarray, shape (h, w), bool
        Pixels of the object's top face in a crop of the image with a margin of one pixel
        (where the image allows).
    own : ndarray, shape (h, w), bool
        All pixels of the object (top face and side walls) in the same crop.
    offset : tuple (row, col)
        Image position of the crop's first pixel.
    depth : ndarray, shape (H, W)
        Validated depth (NaN missing).
    heights : ndarray, shape (H, W)
        Height above the shelf plane of every valid pixel.
    K : ndarray, shape (3, 3)
    T : ndarray, shape (4, 4)
        ``world_from_camera``.
    plane : PlaneModel
    occlusion_tol : float
        An outside pixel closer than the inside one by more than this (m) marks an
        occlusion edge.

    Returns
    -------
    uv : ndarray, shape (n, 2)
        Edge points in plane coordinates.
    occluded : ndarray, shape (n,), bool
    """
    from perception._objects_jit import edge_pairs

    if depth.dtype != np.float32:
        return _top_edge_points_numpy(
            member, own, offset, depth, heights, K, T, plane, occlusion_tol
        )
    o = np.ascontiguousarray(T[:3, 3], float)
    n = np.ascontiguousarray(plane.normal, float)
    edge, occluded = edge_pairs(
        np.ascontiguousarray(member, bool),
        np.ascontiguousarray(own, bool),
        depth,
        np.asarray(heights, float),
        int(offset[0]),
        int(offset[1]),
        np.ascontiguousarray(K, float),
        np.ascontiguousarray(T[:3, :3], float),
        o,
        n,
        float(plane.offset + n @ o),
        # The reference compares in the depth image's precision.
        np.float32(occlusion_tol),
    )
    if len(edge) == 0:
        return np.zeros((0, 2)), occluded
    return plane.to_plane(edge), occluded


def _top_edge_points_numpy(member, own, offset, depth, heights, K, T, plane, occlusion_tol):
    """:func:`top_edge_points` in array operations (the compiled kernel's reference)."""
    r0, c0 = int(offset[0]), int(offset[1])
    m = member
    h, w = m.shape
    d = depth[r0 : r0 + h, c0 : c0 + w]
    # One padded copy (False / not finite beyond the crop); each neighbour is a view into it.
    mp = np.zeros((h + 2, w + 2), bool)
    mp[1:-1, 1:-1] = m
    fp = np.zeros((h + 2, w + 2), bool)
    fp[1:-1, 1:-1] = np.isfinite(d)
    open_nb = fp & ~mp
    pin, pout = [], []
    for dr, dc in _DIRS:
        # sel[i, j]: m[i, j] and its neighbour (i + dr, j + dc) is a finite pixel off the face.
        sel = m & open_nb[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]
        ri, ci = np.nonzero(sel)
        pin.append(np.stack([ri, ci], 1))
        pout.append(np.stack([ri + dr, ci + dc], 1))
    pin = np.concatenate(pin) + (r0, c0)
    pout = np.concatenate(pout) + (r0, c0)
    if pin.size == 0:
        return np.zeros((0, 2)), np.zeros(0, bool)
    hp = heights[pin[:, 0], pin[:, 1]].astype(float)
    o = T[:3, 3]
    n = plane.normal
    base = plane.offset + n @ o
    pts = []
    for pix in (pin, pout):
        ray = _rays(K, T, pix[:, 0].astype(float), pix[:, 1].astype(float))
        denom = ray @ n
        t = (hp - base) / np.where(np.abs(denom) > 1e-12, denom, -1e-12)
        pts.append(o + t[:, None] * ray)
    edge = 0.5 * (pts[0] + pts[1])
    # The outside pixel on the object's own side wall: a vertical wall stands on the outline,
    # so that pixel's own point is the outline (the midpoint would sit in front of the wall).
    wall = own[pout[:, 0] - r0, pout[:, 1] - c0]
    if wall.any():
        pw = pout[wall]
        ray = _rays(K, T, pw[:, 0].astype(float), pw[:, 1].astype(float))
        edge[wall] = o + depth[pw[:, 0], pw[:, 1]].astype(float)[:, None] * ray
    occluded = depth[pout[:, 0], pout[:, 1]] < depth[pin[:, 0], pin[:, 1]] - occlusion_tol
    return plane.to_plane(edge), occluded & ~wall
