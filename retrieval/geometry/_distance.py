"""Exact distance and closest points between convex superquadrics, batched over pairs.

Method: GJK on the Minkowski difference ``D = A - B`` with the closed-form support mapping of
a convex superquadric (the dual nested lp-norm, see :func:`support_local`). The closest point of
a simplex to the origin is found by enumerating its faces (7 in 2D, 15 in 3D) in one vectorized
pass, which needs no case logic and survives degenerate simplices. GJK keeps an upper bound
(``|v|``) and a lower bound (the supporting hyperplane ``v . w / |v|``) on the distance and stops
when they agree to ``tol`` times the pair's size, so the answer is certified, not just converged.
All pairs of a scene run as one batch; converged pairs drop out of the working set.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np
from scipy.spatial import cKDTree

from retrieval.errors import ValidationError
from retrieval.geometry._superquadric import _dual_cols, dual_exponent

__all__ = [
    "SQArray",
    "DistanceResult",
    "distance",
    "distances",
    "pairwise_distances",
    "point_distances",
    "point_pair_distances",
]


@dataclass(frozen=True)
class SQArray:
    """Many superquadrics of one dimension as stacked arrays (the batched form).

    Attributes
    ----------
    axes : ndarray, shape (n, d)
    eps : ndarray, shape (n, 2)
    rotation : ndarray, shape (n, d, d)
    center : ndarray, shape (n, d)
    """

    axes: np.ndarray
    eps: np.ndarray
    rotation: np.ndarray
    center: np.ndarray

    @classmethod
    def from_shapes(cls, shapes):
        shapes = list(shapes)
        if not shapes:
            raise ValidationError("shapes", shapes, "need at least one superquadric")
        dims = {s.dim for s in shapes}
        if len(dims) != 1:
            raise ValidationError("shapes", sorted(dims), "all shapes must share one dimension")
        return cls(
            np.array([s.axes for s in shapes]),
            np.array([s.eps_array for s in shapes]),
            np.array([s.rotation for s in shapes]),
            np.array([s.position for s in shapes]),
        )

    @classmethod
    def at_poses(cls, shape, positions, rotations):
        """One shape at many poses: ``positions`` (n, d), ``rotations`` (n, d, d)."""
        positions = np.asarray(positions, float)
        n = len(positions)
        return cls(
            np.broadcast_to(shape.axes, (n, shape.dim)),
            np.broadcast_to(shape.eps_array, (n, 2)),
            np.asarray(rotations, float),
            positions,
        )

    @classmethod
    def points(cls, points):
        """Points as superquadrics with zero semi-axes (the support of a point is the point),
        so point distances batch with shape distances: ``points`` (n, d)."""
        points = np.asarray(points, float)
        n, d = points.shape
        return cls(
            np.zeros((n, d)),
            np.ones((n, 2)),
            np.broadcast_to(np.eye(d), (n, d, d)),
            points,
        )

    @classmethod
    def concat(cls, *arrays):
        """The rows of several SQArrays of one dimension, in order."""
        return cls(
            *(
                np.concatenate([getattr(a, f) for a in arrays])
                for f in ("axes", "eps", "rotation", "center")
            )
        )

    @property
    def dim(self):
        return self.center.shape[1]

    def __len__(self):
        return self.center.shape[0]

    def take(self, idx):
        return SQArray(self.axes[idx], self.eps[idx], self.rotation[idx], self.center[idx])

    def support(self, u):
        """Support points of every row in its own direction ``u`` (n, d) -> (n, d)."""
        return _Support.of(self)(np.asarray(u, float).T).T

    def support_values(self, u):
        """Support function ``h(u) = max_x u . x`` of every row in its direction ``u``
        (n, d) -> (n,): the extent of each shape along ``u``, without the support points."""
        return _Support.of(self).value(np.asarray(u, float).T)

    @property
    def size(self):
        """Largest semi-axis of each row, the scale of tolerances."""
        return np.max(self.axes, axis=1)


@dataclass(frozen=True)
class DistanceResult:
    """Distances between paired convex sets, shapes (m,) / (m, d).

    ``distance`` is 0 where the shapes overlap (``overlap`` True). ``points_a`` and ``points_b``
    are closest points on the two boundaries (support points along ``normal``), ``normal`` the
    unit vector from A towards B: the bisecting hyperplane is ``normal . x = normal . midpoint``.
    For overlapping pairs the points and normal are those of the last GJK iterate (not a
    penetration witness). ``gap`` is the certified width of the [lower, upper] distance bracket.
    """

    distance: np.ndarray
    overlap: np.ndarray
    points_a: np.ndarray
    points_b: np.ndarray
    normal: np.ndarray
    gap: np.ndarray
    iterations: int

    @property
    def midpoint(self):
        return 0.5 * (self.points_a + self.points_b)


def _faces_with_newest(k):
    """Faces of a k-slot simplex that contain slot 0 (the newest support point).

    GJK's minimal face after adding a support point always contains that point, so the other
    faces need not be tried.
    """
    out = []
    for s in range(0, k):
        out.extend((0,) + c for c in combinations(range(1, k), s))
    return out


_FACES = {2: _faces_with_newest(3), 3: _faces_with_newest(4)}


def _solve_face(W, face, active):
    """Affine projection of the origin on one face (slot tuple) of each simplex.

    Returns the point (m, d), the face's support mask over all slots (m, k), and validity (m,):
    all the face's slots active, the face non-degenerate, all barycentric weights >= 0.
    """
    m, k, d = W.shape
    w0 = W[:, face[0]]
    valid = np.all(active[:, list(face)], axis=1)
    mask = np.zeros((m, k), dtype=bool)
    if len(face) == 1:
        mask[:, face[0]] = True
        return w0, mask, valid
    E = W[:, list(face[1:])] - w0[:, None]  # (m, s-1, d)
    G = np.einsum("mid,mjd->mij", E, E)
    rhs = -np.einsum("mid,md->mi", E, w0)
    scale = np.einsum("mii->m", G) + 1e-300
    if len(face) == 2:
        det = G[:, 0, 0]
        x = rhs / np.where(det > 0, det, 1.0)[:, None]
        ok = det > 1e-14 * scale
    elif len(face) == 3:
        a, b, c = G[:, 0, 0], G[:, 0, 1], G[:, 1, 1]
        det = a * c - b * b
        sd = np.where(np.abs(det) > 0, det, 1.0)
        x = np.stack(
            [(c * rhs[:, 0] - b * rhs[:, 1]) / sd, (a * rhs[:, 1] - b * rhs[:, 0]) / sd], 1
        )
        ok = np.abs(det) > 1e-12 * scale**2
    else:
        det = np.linalg.det(G)
        sd = np.where(np.abs(det) > 0, det, 1.0)
        adj = np.stack(
            [np.cross(G[:, 1], G[:, 2]), np.cross(G[:, 2], G[:, 0]), np.cross(G[:, 0], G[:, 1])], 1
        )
        x = np.einsum("mij,mj->mi", adj, rhs) / sd[:, None]
        ok = np.abs(det) > 1e-10 * scale**3
    l0 = 1.0 - x.sum(axis=1)
    v = w0 + np.einsum("mi,mid->md", x, E)
    valid &= ok & (l0 >= -1e-12) & np.all(x >= -1e-12, axis=1)
    mask[:, face[0]] = l0 > 1e-14
    mask[:, list(face[1:])] = x > 1e-14
    return v, mask, valid


def _dot(a, b):
    """Row-wise dot product of column-layout vectors ``(d, m)`` -> ``(m,)``."""
    out = a[0] * b[0]
    for i in range(1, len(a)):
        out += a[i] * b[i]
    return out


def _simplex_cols(W, act):
    """Closest point to the origin on each simplex, in column layout (the GJK workhorse).

    ``W`` (k, d, m): slot 0 holds the newest support point (always active), ``act`` (k, m)
    the active slots. The faces through slot 0 are tried in :data:`_FACES` order with the
    formulas and thresholds of :func:`_solve_face` (the first strictly nearest valid face
    wins). Column layout: every operation works on whole ``(m,)`` or ``(d, m)`` rows, so a
    batch costs a few dozen NumPy calls instead of hundreds of small-axis reductions.

    Returns
    -------
    v : ndarray, shape (d, m)
    lam : ndarray, shape (k, m)
        Barycentric weights of the chosen face (0 off the face); ``lam > 1e-14`` is the new
        active set.
    """
    k, d, m = W.shape
    w0 = W[0]
    E = W[1:] - w0  # (k-1, d, m)
    G = (E[:, None] * E[None]).sum(axis=2)  # (k-1, k-1, m)
    rhs = -(E * w0).sum(axis=1)  # (k-1, m)
    best = _dot(w0, w0)
    v_best = w0.copy()
    lam = np.zeros((k, m))
    lam[0] = 1.0

    def take(v, valid, weights):
        nonlocal best, v_best, lam
        if not valid.any():
            return
        n2 = _dot(v, v)
        better = valid & (n2 < best)
        if not better.any():
            return
        best = np.where(better, n2, best)
        v_best = np.where(better, v, v_best)
        cand = np.zeros((k, m))
        for s_, x in weights:
            cand[s_] = x
        lam = np.where(better, cand, lam)

    # A face with an inactive slot in every row cannot win: skipped (same result, and the
    # small batches at the end of a GJK run are mostly such).
    for j in range(1, k):
        if not act[j].any():
            continue
        det = G[j - 1, j - 1]
        x = rhs[j - 1] / np.where(det > 0, det, 1.0)
        l0 = 1.0 - x
        valid = act[j] & (det > 1e-14 * (det + 1e-300)) & (l0 >= -1e-12) & (x >= -1e-12)
        take(w0 + x * E[j - 1], valid, ((0, l0), (j, x)))
    for i, j in combinations(range(1, k), 2):
        both = act[i] & act[j]
        if not both.any():
            continue
        a, b, c = G[i - 1, i - 1], G[i - 1, j - 1], G[j - 1, j - 1]
        r0, r1 = rhs[i - 1], rhs[j - 1]
        det = a * c - b * b
        sd = np.where(np.abs(det) > 0, det, 1.0)
        x1 = (c * r0 - b * r1) / sd
        x2 = (a * r1 - b * r0) / sd
        l0 = 1.0 - (x1 + x2)
        scale = a + c + 1e-300
        valid = (
            both
            & (np.abs(det) > 1e-12 * scale**2)
            & (l0 >= -1e-12)
            & (x1 >= -1e-12)
            & (x2 >= -1e-12)
        )
        take(w0 + (x1 * E[i - 1] + x2 * E[j - 1]), valid, ((0, l0), (i, x1), (j, x2)))
    if k == 4:
        full = act[1] & act[2] & act[3]
        if full.any():
            f = np.flatnonzero(full)
            g = G[:, :, f]
            r = rhs[:, f]
            # Adjugate of the symmetric 3x3 Gram matrix (rows: cross products of its rows).
            c00 = g[1, 1] * g[2, 2] - g[1, 2] * g[2, 1]
            c01 = g[1, 2] * g[2, 0] - g[1, 0] * g[2, 2]
            c02 = g[1, 0] * g[2, 1] - g[1, 1] * g[2, 0]
            c11 = g[2, 2] * g[0, 0] - g[2, 0] * g[0, 2]
            c12 = g[2, 0] * g[0, 1] - g[2, 1] * g[0, 0]
            c22 = g[0, 0] * g[1, 1] - g[0, 1] * g[1, 0]
            det = g[0, 0] * c00 + g[0, 1] * c01 + g[0, 2] * c02
            sd = np.where(np.abs(det) > 0, det, 1.0)
            x1 = (c00 * r[0] + c01 * r[1] + c02 * r[2]) / sd
            x2 = (c01 * r[0] + c11 * r[1] + c12 * r[2]) / sd
            x3 = (c02 * r[0] + c12 * r[1] + c22 * r[2]) / sd
            scale = g[0, 0] + g[1, 1] + g[2, 2] + 1e-300
            l0 = 1.0 - (x1 + x2 + x3)
            valid = (
                (np.abs(det) > 1e-10 * scale**3)
                & (l0 >= -1e-12)
                & (x1 >= -1e-12)
                & (x2 >= -1e-12)
                & (x3 >= -1e-12)
            )
            Ef = E[:, :, f]
            v = w0[:, f] + (x1 * Ef[0] + x2 * Ef[1] + x3 * Ef[2])
            n2 = _dot(v, v)
            better = valid & (n2 < best[f])
            if better.any():
                fb = f[better]
                v_best = v_best.copy()
                v_best[:, fb] = v[:, better]
                lam[:, fb] = np.stack([l0, x1, x2, x3])[:, better]
    return v_best, lam


def _closest_on_simplex(W, active):
    """Closest point to the origin on each simplex (faces through slot 0); (v, new_active).

    Row layout ``W`` (m, k, d), ``active`` (m, k); the column solver does the work.
    """
    v, lam = _simplex_cols(np.ascontiguousarray(W.transpose(1, 2, 0)), active.T)
    return np.ascontiguousarray(v.T), np.ascontiguousarray((lam > 1e-14).T)


class _Support:
    """Support mapping of a batch of convex SQs in column layout, constants precomputed.

    Rows are stacked in one ``(f, m)`` array (rotation entries, semi-axes, centre, the dual
    exponents) so that dropping converged rows is one indexing operation. Exponents shared
    by all rows are kept as Python floats: NumPy's scalar power has fast paths (squares,
    square roots) that an exponent array does not. A dual exponent is ``inf`` for ``eps = 2``
    (the diamond's max-norm support); :func:`_dual_cols` is exact there.
    """

    def __init__(self, data, d, q, point=False):
        self.data, self.d, self.q, self.point = data, d, q, point

    @classmethod
    def of(cls, S):
        n, d = S.center.shape
        rot = S.rotation.reshape(n, d * d)
        data = np.concatenate([rot, S.axes, S.center], axis=1).T.copy()
        q1 = dual_exponent(S.eps[:, 0])
        qs = [q1] if d == 2 else [q1, dual_exponent(S.eps[:, 1])]
        q = []
        for qk in qs:
            if n and np.all(qk == qk[0]):
                v = float(qk[0])
                q.append((v, v - 1.0, 1.0 / v))
            else:
                q.append(None)
                data = np.concatenate([data, qk[None], qk[None] - 1.0, 1.0 / qk[None]])
        return cls(data, d, tuple(q))

    @classmethod
    def points(cls, P):
        return cls(np.asarray(P, float).T.copy(), P.shape[1], (), point=True)

    def take(self, idx):
        return _Support(self.data[:, idx], self.d, self.q, self.point)

    def _exponents(self):
        d = self.d
        off = d * d + 2 * d
        out = []
        for qk in self.q:
            if qk is None:
                out.append((self.data[off], self.data[off + 1], self.data[off + 2]))
                off += 3
            else:
                out.append(qk)
        return out

    def value(self, u):
        """Support function ``h(u) = max u . x`` over each row's shape, shape (m,), for
        directions ``u`` (d, m) (the dual norm of the scaled local direction, plus ``u . c``)."""
        d = self.d
        D = self.data
        c = D[d * d + d : d * d + 2 * d]
        if self.point:
            return _dot(u, self.data)
        R = D[: d * d].reshape(d, d, -1)
        w = R[0] * u[0]
        for i in range(1, d):
            w += R[i] * u[i]
        w *= D[d * d : d * d + d]
        ex = self._exponents()
        if d == 2:
            _, h = _dual_cols(w, *ex[0], norm=True)
        else:
            _, r = _dual_cols(w[:2], *ex[1], norm=True)
            _, h = _dual_cols(np.stack([r, w[2]]), *ex[0], norm=True)
        return h + _dot(u, c)

    def __call__(self, u):
        """Support points, shape (d, m), in directions ``u`` (d, m)."""
        d = self.d
        if self.point:
            return self.data
        D = self.data
        R = D[: d * d].reshape(d, d, -1)
        ax = D[d * d : d * d + d]
        c = D[d * d + d : d * d + 2 * d]
        # Local direction R^T u scaled by the semi-axes (support_local's w).
        w = R[0] * u[0]
        for i in range(1, d):
            w += R[i] * u[i]
        w *= ax
        ex = self._exponents()
        if d == 2:
            y = _dual_cols(w, *ex[0])
        else:
            yi, r = _dual_cols(w[:2], *ex[1], norm=True)
            yo = _dual_cols(np.stack([r, w[2]]), *ex[0])
            y = np.concatenate([yi * yo[:1], yo[1:]])
        y *= ax
        out = R[:, 0] * y[0]
        for j in range(1, d):
            out += R[:, j] * y[j]
        out += c
        return out


def _gjk(sup_a, sup_b, v0, scale, tol=1e-8, max_iter=128, groups=None):
    """Batched GJK on :class:`_Support` mappings; ``v0`` (m, d) the first search direction.

    Converged rows leave the working set (one indexing operation per array). The newest
    support point sits in slot 0; the previous slot-0 point moves into a free slot (there is
    one: a simplex with every slot active contains the origin and stops).

    ``groups`` (m,) int, non-decreasing: only each group's smallest distance is wanted. A row
    whose certified lower bound exceeds the upper bound of another row of its group cannot be
    that minimum and stops there (its bracket stays wider than ``tol``).

    Returns distance (m,), overlap (m,), unit normal A->B (m, d), gap (m,), iterations.
    """
    m, d = v0.shape
    k = d + 1
    v = np.array(v0, float).T.copy()
    bad = _dot(v, v) < 1e-300
    if bad.any():
        v[:, bad] = np.eye(d)[:, :1]
    dist = np.zeros(m)
    lower_out = np.zeros(m)
    overlap = np.zeros(m, dtype=bool)
    v_out = np.zeros((d, m))
    rows = np.arange(m)
    sc = np.asarray(scale, float) * tol
    tiny_sc = np.asarray(scale, float) * 1e-12
    # First support point: the simplex is that point.
    w = sup_a(-v) - sup_b(v)
    W = np.zeros((k, d, m))
    W[0] = w
    act = np.zeros((k, m), dtype=bool)
    act[0] = True
    v = w.copy()
    lower = np.zeros(m)
    ovl = np.zeros(m, dtype=bool)  # full simplices of the last step: origin inside
    if groups is not None:
        groups = np.asarray(groups)
        g_start = np.flatnonzero(np.r_[True, groups[1:] != groups[:-1]])
        g_row = np.repeat(np.arange(len(g_start)), np.diff(np.r_[g_start, m]))
        upper = np.full(m, np.inf)  # every row's current (or final) upper bound
        # Above another row's upper bound by more than round-off (GJK's |v| only decreases).
        slack = tiny_sc.copy()
    it = 1
    for it in range(2, max_iter + 1):  # noqa: B007 - reported as the iteration count
        nv = np.sqrt(_dot(v, v))
        stop = ovl | (nv <= tiny_sc)
        w = sup_a(-v) - sup_b(v)
        lo = _dot(v, w) / np.where(stop, 1.0, nv)
        lower = np.where(stop, lower, np.maximum(lower, lo))
        done = stop | (nv - lower <= sc)
        if groups is not None:
            upper[rows] = np.where(stop, 0.0, nv)
            g_min = np.minimum.reduceat(upper, g_start)
            done |= lower > g_min[g_row[rows]] + slack
        if done.any():
            fin = rows[done]
            overlap[fin] = stop[done]
            dist[fin] = np.where(stop[done], 0.0, nv[done])
            lower_out[fin] = lower[done]
            v_out[:, fin] = v[:, done]
            keep = ~done
            if not keep.any():
                rows = rows[:0]
                break
            rows, w, W, act = rows[keep], w[:, keep], W[:, :, keep], act[:, keep]
            lower = lower[keep]
            sc, tiny_sc = sc[keep], tiny_sc[keep]
            if groups is not None:
                slack = slack[keep]
            sup_a, sup_b = sup_a.take(keep), sup_b.take(keep)
        # Insert w at slot 0; the old slot-0 point moves to the first free slot.
        a0 = act[0]
        free = ~act[1:]
        moved = a0.copy()
        for j in range(1, k):
            put = moved & free[j - 1]
            W[j] = np.where(put, W[0], W[j])
            act[j] |= put
            moved &= ~put
        W[0] = w
        act[0] = True
        v, lam = _simplex_cols(W, act)
        act = lam > 1e-14
        ovl = act.all(axis=0)
    if rows.size:
        # Did not certify within max_iter: keep the best bracket, flagged by its gap.
        nv = np.sqrt(_dot(v, v))
        dist[rows] = np.where(ovl, 0.0, nv)
        overlap[rows] = ovl
        lower_out[rows] = lower
        v_out[:, rows] = v
        it = max_iter
    nrm = -v_out / np.maximum(np.sqrt(_dot(v_out, v_out)), 1e-300)
    gap = np.where(overlap, 0.0, dist - lower_out)
    return dist, overlap, np.ascontiguousarray(nrm.T), gap, it


def _pair_result(A, B, ia, ib, tol, v0=None, groups=None):
    Ap, Bp = A.take(ia), B.take(ib)
    scale = np.maximum(Ap.size, Bp.size)
    sa, sb = _Support.of(Ap), _Support.of(Bp)
    if v0 is None:
        v0 = Ap.center - Bp.center
    dist, overlap, nrm, gap, it = _gjk(sa, sb, v0, scale, tol=tol, groups=groups)
    pa = sa(nrm.T).T
    pb = sb(-nrm.T).T
    return DistanceResult(dist, overlap, pa, pb, nrm, gap, it)


def _as_array(shapes, name):
    if isinstance(shapes, SQArray):
        return shapes
    if hasattr(shapes, "dim") and hasattr(shapes, "support"):
        shapes = [shapes]
    try:
        return SQArray.from_shapes(shapes)
    except ValidationError as e:
        raise ValidationError(name, e.value, e.reason) from None


def distance(a, b, tol=1e-8):
    """Distance between two superquadrics; a :class:`DistanceResult` of length 1 unpacked.

    Returns
    -------
    (distance, overlap, point_a, point_b) : (float, bool, ndarray, ndarray)
    """
    r = distances([a], [b], tol=tol)
    return float(r.distance[0]), bool(r.overlap[0]), r.points_a[0], r.points_b[0]


def distances(shapes_a, shapes_b, tol=1e-8, init=None, groups=None):
    """Element-wise distances between ``shapes_a[i]`` and ``shapes_b[i]``.

    Parameters
    ----------
    shapes_a, shapes_b : sequence of SQs or :class:`SQArray`, same length and dimension
    tol : float
        Certified accuracy relative to each pair's largest semi-axis.
    init : array-like, shape (m, d), optional
        First GJK search directions, e.g. ``-normal`` of a nearby solved pair (a warm start:
        fewer iterations; the result is certified either way). Default: centre differences.
    groups : array-like of int, shape (m,), optional
        Non-decreasing group ids when only each group's smallest distance is wanted (e.g. one
        body against several obstacles): a pair provably farther than another of its group
        stops early. Its ``distance - gap`` is still a certified lower bound, but its ``gap``
        may exceed ``tol``; each group's minimum is as without ``groups``.
    """
    A, B = _as_array(shapes_a, "shapes_a"), _as_array(shapes_b, "shapes_b")
    if len(A) != len(B) or A.dim != B.dim:
        raise ValidationError("shapes_b", f"{len(B)}x{B.dim}D", f"must match {len(A)}x{A.dim}D")
    if init is not None:
        init = np.asarray(init, float)
        if init.shape != (len(A), A.dim):
            raise ValidationError("init", f"shape {init.shape}", f"expected ({len(A)}, {A.dim})")
    if groups is not None:
        groups = np.asarray(groups)
        if groups.shape != (len(A),) or np.any(np.diff(groups) < 0):
            raise ValidationError("groups", f"shape {groups.shape}", "expected (m,) non-decreasing")
    idx = np.arange(len(A))
    return _pair_result(A, B, idx, idx, tol, init, groups)


def pairwise_distances(shapes, pairs=None, tol=1e-8, max_distance=None):
    """Distances of all pairs ``i < j`` of one scene (or the given pairs) in one batch.

    Parameters
    ----------
    shapes : sequence of SQs or :class:`SQArray`
    pairs : array-like, shape (m, 2), optional
        Default: every ``i < j`` (with ``max_distance``: those that can be that close).
    max_distance : float, optional
        Only the pairs ``i < j`` whose bounding spheres (radius ``|semi-axes|``, which holds
        every convex SQ) come within ``max_distance``, found with a KD-tree on the centres:
        every pair closer than ``max_distance`` is among them, in the default order, and the
        memory grows with the pairs found, not with ``n^2``. Ignored when ``pairs`` is given.

    Returns
    -------
    pairs : ndarray, shape (m, 2)
    result : DistanceResult
    """
    S = _as_array(shapes, "shapes")
    if pairs is None and max_distance is not None:
        md = float(max_distance)
        if not np.isfinite(md) or md < 0:
            raise ValidationError("max_distance", max_distance, "must be finite and >= 0")
        rad = np.linalg.norm(S.axes, axis=1)
        found = cKDTree(S.center).query_pairs(md + 2.0 * float(rad.max()), output_type="ndarray")
        i, j = np.sort(found.reshape(-1, 2), axis=1).T
        gap = np.linalg.norm(S.center[i] - S.center[j], axis=1) - rad[i] - rad[j]
        keep = gap <= md * (1.0 + 1e-9) + 1e-12
        i, j = i[keep], j[keep]
        order = np.lexsort((j, i))
        pairs = np.stack([i[order], j[order]], axis=1)
    elif pairs is None:
        pairs = np.array(list(combinations(range(len(S)), 2)), dtype=int).reshape(-1, 2)
    pairs = np.asarray(pairs, dtype=int).reshape(-1, 2)
    if pairs.size == 0:
        e = np.zeros((0, S.dim))
        return pairs, DistanceResult(np.zeros(0), np.zeros(0, bool), e, e, e, np.zeros(0), 0)
    return pairs, _pair_result(S, S, pairs[:, 0], pairs[:, 1], tol)


def point_pair_distances(shapes, points, tol=1e-8):
    """Element-wise distance from ``points[i]`` to ``shapes[i]`` (0 inside), shape (m,).

    Parameters
    ----------
    shapes : sequence of SQs or :class:`SQArray` (m shapes)
    points : array-like, shape (m, d)
    """
    S = _as_array(shapes, "shapes")
    pts = np.asarray(points, dtype=float)
    if pts.shape != (len(S), S.dim):
        raise ValidationError("points", f"shape {pts.shape}", f"expected ({len(S)}, {S.dim})")
    if len(S) == 0:
        return np.zeros(0)

    sup_a, sup_b = _Support.of(S), _Support.points(pts)
    dist, _, _, _, _ = _gjk(sup_a, sup_b, S.center - pts, S.size, tol=tol)
    return dist


def point_distances(shapes, points, tol=1e-8):
    """Euclidean distance from every point to every shape (0 for points inside).

    Parameters
    ----------
    shapes : SQ, sequence of SQs or :class:`SQArray` (m shapes)
    points : array-like, shape (n, d)

    Returns
    -------
    ndarray, shape (n, m)
    """
    S = _as_array(shapes, "shapes")
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != S.dim:
        raise ValidationError("points", f"shape {pts.shape}", f"expected (n, {S.dim})")
    n, m = len(pts), len(S)
    ia = np.tile(np.arange(m), n)
    ip = np.repeat(np.arange(n), m)
    return point_pair_distances(S.take(ia), pts[ip], tol=tol).reshape(n, m)
