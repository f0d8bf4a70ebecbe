"""Cheap certified tests that points have no obstacle boundary sample within a distance.

The clearance field's KD-tree query costs about as much for a point with no boundary sample
within the query bound as for one with neighbours, and most body samples and roadmap edge
samples are such points. Every boundary sample lies in its (convex) obstacle, so a lower bound
on the distance to the obstacle bounds the distance to its samples: the bounding sphere, the
box ``|local| <= semi-axes`` and the supporting plane facing the point. A point farther than the
bound from every obstacle by one of these is skipped; the tree would have found nothing for it,
so the field's results do not change. All tests are padded for round-off.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from retrieval.geometry._superquadric import _lp_cols, dual_exponent

__all__ = ["body_samples_near", "points_near", "plane_bound", "centre_pairs"]

# Above this many (point, obstacle) combinations the candidate pairs come from a KD-tree on the
# obstacle centres, a chunk of points at a time: memory linear in points and pairs, never the
# dense (points x obstacles) arrays (5,000 obstacles asked for 138 GiB). Below it the dense
# test is faster than building trees.
DENSE_PAIRS_MAX = 1 << 20
_CHUNK = 1 << 16


def centre_pairs(x, centres, radius, dense_max=DENSE_PAIRS_MAX):
    """Every (point, obstacle) pair with ``|x - centre| <= radius[obstacle]``.

    Parameters
    ----------
    x : ndarray, shape (n, d)
    centres : ndarray, shape (m, d)
    radius : ndarray, shape (m,)
    dense_max : int
        Largest ``n * m`` tested densely.

    Returns
    -------
    ip, io : ndarray of int, shape (k,)
        Point and obstacle indices, sorted by point then obstacle.
    """
    n, d = x.shape
    if n * len(centres) <= dense_max:
        cd2 = np.square(x[:, :1] - centres[None, :, 0])
        for j in range(1, d):
            cd2 += np.square(x[:, j : j + 1] - centres[None, :, j])
        return np.nonzero(cd2 <= np.square(radius)[None])
    tree = cKDTree(centres)
    rmax = float(radius.max())
    ips, ios = [np.zeros(0, np.intp)], [np.zeros(0, np.intp)]
    for s in range(0, n, _CHUNK):
        xs = x[s : s + _CHUNK]
        M = cKDTree(xs).sparse_distance_matrix(tree, rmax, output_type="ndarray")
        # The tree's own distances differ from the dense test's in the last bits: re-test.
        ip, io = M["i"].astype(np.intp), M["j"].astype(np.intp)
        cd2 = np.square(xs[ip, 0] - centres[io, 0])
        for j in range(1, d):
            cd2 += np.square(xs[ip, j] - centres[io, j])
        keep = cd2 <= np.square(radius[io])
        ips.append(ip[keep] + s)
        ios.append(io[keep])
    ip, io = np.concatenate(ips), np.concatenate(ios)
    order = np.lexsort((io, ip))
    return ip[order], io[order]


def _pad(bound, A, big, extra=0.0):
    """``bound`` plus a round-off margin (relative 1e-9 of the sizes, 1e-12 of coordinates)."""
    return bound + 1e-9 * (bound + extra + float(A.axes.max())) + 1e-12 * big


def body_samples_near(field, P, R, body, rho, bound):
    """Body samples that may have an obstacle boundary sample closer than ``bound``.

    The body samples are ``R @ body + P`` (poses ``P`` (n, d), ``R`` (n, d, d), samples
    ``body`` (k, d) within ``rho`` of the body's centre).

    Every boundary sample of an obstacle lies in the obstacle, so in its bounding sphere,
    its box ``|local| <= semi-axes`` and behind each of its supporting planes: a body
    sample farther than ``bound`` from one of these sets of every obstacle has no boundary
    sample within ``bound`` (the tree query would return none for it). Poses are paired
    with obstacles by their centres first (the body lies within ``rho`` of its centre and
    distances are 1-Lipschitz), then each sample is tested against the box and then the
    supporting plane of its pose's obstacles. Padded for round-off: only provably far
    samples are excluded.

    Returns
    -------
    ndarray, shape (n_poses, n_body) bool
    """
    A = field.arr
    (n, d), k = P.shape, len(body)
    tol = _pad(bound, A, float(np.abs(P).max() + rho + np.abs(A.center).max()), rho)
    # Pose level: the centre must be within ``rho + tol`` of the sphere, the box and the
    # supporting plane facing it.
    reach = rho + tol
    ip, io = centre_pairs(P, A.center, field.brad + reach)
    loc = np.einsum("pji,pj->pi", A.rotation[io], P[ip] - A.center[io])
    ex = np.maximum(np.abs(loc) - A.axes[io], 0.0)
    pair = np.einsum("pd,pd->p", ex, ex) <= reach * reach
    pair &= plane_bound(A, [loc[:, j] for j in range(d)], io) <= reach
    ip, io, loc = ip[pair], io[pair], loc[pair]
    out = np.zeros((n, k), bool)
    if ip.size:
        # Sample level in the obstacle's frame: l = (Ro^T Rp) b + Ro^T (P - c), the second
        # term from the pose level; one coordinate at a time over (pairs, samples).
        M = np.einsum("pji,pjk->pik", A.rotation[io], R[ip])
        t = loc
        acc, loc = 0.0, []
        for j in range(d):
            c = t[:, j, None] + M[:, j, 0, None] * body[None, :, 0]
            for i in range(1, d):
                c += M[:, j, i, None] * body[None, :, i]
            loc.append(c)
            e = np.maximum(np.abs(c) - A.axes[io, j, None], 0.0)
            acc = acc + e * e
        pi, ki = np.nonzero(acc <= tol * tol)
        if pi.size:
            # Then the supporting plane facing the sample: every point y of a convex
            # obstacle has u . (y - c) <= h(u), so |x - y| >= u . (x - c) - h(u) for unit u,
            # here along x - c (much tighter than the box off its axes). In local
            # coordinates l: |l| - N*(a l) / |l| (the support value is the dual norm).
            near = plane_bound(A, [c[pi, ki] for c in loc], io[pi]) <= tol
            pi, ki = pi[near], ki[near]
        out[ip[pi], ki] = True
    return out


def points_near(field, x, bound, flat=None):
    """Points that may have an obstacle boundary sample closer than ``bound``, shape (n,).

    Each point is paired with the obstacles whose bounding sphere comes within ``bound``,
    then tested against their boxes and supporting planes (as :func:`body_samples_near`).
    ``flat``: the points' voxels in the field's voxel index, whose lists of grown spheres
    then give the candidate pairs (a superset) instead of :func:`centre_pairs`. Points are
    taken a chunk at a time, so memory grows with the chunk's pairs, not all of them.
    """
    A = field.arr
    n = len(x)
    tol = _pad(bound, A, float(np.abs(x).max() + np.abs(A.center).max()))
    out = np.zeros(n, bool)
    for s in range(0, n, _CHUNK):
        sl = slice(s, s + _CHUNK)
        out[sl] = _points_near(field, x[sl], tol, None if flat is None else flat[sl])
    return out


def _points_near(field, x, tol, flat):
    """:func:`points_near` of one chunk, ``tol`` the padded bound."""
    A = field.arr
    n, d = x.shape
    c = A.center
    out = np.zeros(n, bool)
    pairs = None if flat is None else field._voxels.reach_pairs(flat, tol)
    if pairs is None:
        ip, io = centre_pairs(x, c, field.brad + tol)
    else:
        # Points outside the grid have no lists: kept.
        out[flat < 0] = True
        ip, io = pairs
        cd2 = np.square(x[ip, 0] - c[io, 0])
        for j in range(1, d):
            cd2 += np.square(x[ip, j] - c[io, j])
        keep = cd2 <= np.square(field.brad[io] + tol)
        ip, io = ip[keep], io[keep]
    if ip.size:
        w = [x[ip, i] - c[io, i] for i in range(d)]
        Rm = A.rotation[io]
        acc, loc = 0.0, []
        for j in range(d):
            lj = w[0] * Rm[:, 0, j]
            for i in range(1, d):
                lj += w[i] * Rm[:, i, j]
            loc.append(lj)
            e = np.maximum(np.abs(lj) - A.axes[io, j], 0.0)
            acc = acc + e * e
        keep = np.flatnonzero(acc <= tol * tol)
        if keep.size:
            near = plane_bound(A, [lj[keep] for lj in loc], io[keep]) <= tol
            out[ip[keep[near]]] = True
    return out


def plane_bound(A, lc, o):
    """Lower bound on the distance from points to obstacles ``o`` by the supporting plane
    along ``u = l / |l|`` (``l``: the point in the obstacle's frame, columns ``lc``):
    every point y of the convex obstacle has ``u . (y - c) <= h(u) = N*(a u)`` (its dual
    norm), so the distance is at least ``|l| - N*(a l) / |l|``. ``o`` broadcasts against
    the columns (obstacle indices)."""
    r = np.sqrt(sum(c * c for c in lc))
    ws = [A.axes[o, j] * c for j, c in enumerate(lc)]
    q = dual_exponent(A.eps[o])
    if len(lc) == 2:
        h = _lp_cols(ws, q[..., 0])
    else:
        h = _lp_cols([_lp_cols(ws[:2], q[..., 1]), ws[2]], q[..., 0])
    return r - h / np.where(r > 0, r, 1.0)
