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

from retrieval.errors import ValidationError
from retrieval.geometry._superquadric import support_local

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

    @property
    def dim(self):
        return self.center.shape[1]

    def __len__(self):
        return self.center.shape[0]

    def take(self, idx):
        return SQArray(self.axes[idx], self.eps[idx], self.rotation[idx], self.center[idx])

    def support(self, u):
        """Support points of every row in its own direction ``u`` (n, d) -> (n, d)."""
        w = np.einsum("nij,ni->nj", self.rotation, u) * self.axes
        _, y = support_local(w, self.eps)
        return np.einsum("nij,nj->ni", self.rotation, y * self.axes) + self.center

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


def _closest_on_simplex_2d(W, active):
    """:func:`_closest_on_simplex` for 2D simplices (3 slots), written out per face.

    The same faces, formulas, thresholds and tie order as the generic code (vertex 0, edges
    0-1 and 0-2, the triangle), with a fraction of its array operations: 2D GJK spends most of
    its time here.
    """
    w0 = W[:, 0]
    x0, y0 = w0[:, 0], w0[:, 1]
    best = x0 * x0 + y0 * y0
    v_best = w0.copy()
    mask_best = np.zeros(active.shape, dtype=bool)
    mask_best[:, 0] = True
    E = W[:, 1:] - w0[:, None]  # (m, 2, 2): edges from the newest point
    G = np.einsum("mid,mjd->mij", E, E)
    rhs = -np.einsum("mid,md->mi", E, w0)
    for j in (1, 2):
        det = G[:, j - 1, j - 1]
        x = rhs[:, j - 1] / np.where(det > 0, det, 1.0)
        l0 = 1.0 - x
        v = w0 + x[:, None] * E[:, j - 1]
        valid = active[:, j] & (det > 1e-14 * (det + 1e-300)) & (l0 >= -1e-12) & (x >= -1e-12)
        n2 = v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1]
        better = valid & (n2 < best)
        if better.any():
            best = np.where(better, n2, best)
            v_best[better] = v[better]
            mask_best[better] = False
            mask_best[better, 0] = l0[better] > 1e-14
            mask_best[better, j] = x[better] > 1e-14
    a, b, c = G[:, 0, 0], G[:, 0, 1], G[:, 1, 1]
    det = a * c - b * b
    sd = np.where(np.abs(det) > 0, det, 1.0)
    r0, r1 = rhs[:, 0], rhs[:, 1]
    x1 = (c * r0 - b * r1) / sd
    x2 = (a * r1 - b * r0) / sd
    l0 = 1.0 - (x1 + x2)
    scale = a + c + 1e-300
    valid = (
        active[:, 1]
        & active[:, 2]
        & (np.abs(det) > 1e-12 * scale**2)
        & (l0 >= -1e-12)
        & (x1 >= -1e-12)
        & (x2 >= -1e-12)
    )
    v = w0 + x1[:, None] * E[:, 0] + x2[:, None] * E[:, 1]
    n2 = v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1]
    better = valid & (n2 < best)
    if better.any():
        v_best[better] = v[better]
        mask_best[better, 0] = l0[better] > 1e-14
        mask_best[better, 1] = x1[better] > 1e-14
        mask_best[better, 2] = x2[better] > 1e-14
    return v_best, mask_best


def _closest_on_simplex_3d(W, active):
    """:func:`_closest_on_simplex` for 3D simplices (4 slots) with the Gram matrix shared.

    The generic code rebuilds the edge vectors and their Gram matrix for each of the 8 faces;
    every face's system is a sub-block of the one full Gram matrix, so it is formed once. Same
    faces, formulas, thresholds and tie order as :func:`_solve_face`.
    """
    w0 = W[:, 0]
    E = W[:, 1:] - w0[:, None]  # (m, 3, 3)
    G = np.einsum("mid,mjd->mij", E, E)
    rhs = -np.einsum("mid,md->mi", E, w0)
    best = np.einsum("md,md->m", w0, w0)
    v_best = w0.copy()
    mask_best = np.zeros(active.shape, dtype=bool)
    mask_best[:, 0] = True

    def take(v, valid, l0, slots, xs):
        nonlocal best
        n2 = np.einsum("md,md->m", v, v)
        better = valid & (n2 < best)
        if better.any():
            best = np.where(better, n2, best)
            v_best[better] = v[better]
            mask_best[better] = False
            mask_best[better, 0] = l0[better] > 1e-14
            for s_, x in zip(slots, xs, strict=True):
                mask_best[better, s_] = x[better] > 1e-14

    for j in (1, 2, 3):
        det = G[:, j - 1, j - 1]
        x = rhs[:, j - 1] / np.where(det > 0, det, 1.0)
        l0 = 1.0 - x
        valid = active[:, j] & (det > 1e-14 * (det + 1e-300)) & (l0 >= -1e-12) & (x >= -1e-12)
        take(w0 + x[:, None] * E[:, j - 1], valid, l0, (j,), (x,))
    for i, j in ((1, 2), (1, 3), (2, 3)):
        a, b, c = G[:, i - 1, i - 1], G[:, i - 1, j - 1], G[:, j - 1, j - 1]
        r0, r1 = rhs[:, i - 1], rhs[:, j - 1]
        det = a * c - b * b
        sd = np.where(np.abs(det) > 0, det, 1.0)
        x1 = (c * r0 - b * r1) / sd
        x2 = (a * r1 - b * r0) / sd
        l0 = 1.0 - (x1 + x2)
        scale = a + c + 1e-300
        valid = (
            active[:, i]
            & active[:, j]
            & (np.abs(det) > 1e-12 * scale**2)
            & (l0 >= -1e-12)
            & (x1 >= -1e-12)
            & (x2 >= -1e-12)
        )
        v = w0 + (x1[:, None] * E[:, i - 1] + x2[:, None] * E[:, j - 1])
        take(v, valid, l0, (i, j), (x1, x2))
    full = active[:, 1] & active[:, 2] & active[:, 3]
    if full.any():
        f = np.flatnonzero(full)
        Gs, rs, Es = G[f], rhs[f], E[f]
        det = np.linalg.det(Gs)
        sd = np.where(np.abs(det) > 0, det, 1.0)
        adj = np.stack(
            [
                np.cross(Gs[:, 1], Gs[:, 2]),
                np.cross(Gs[:, 2], Gs[:, 0]),
                np.cross(Gs[:, 0], Gs[:, 1]),
            ],
            1,
        )
        x = np.einsum("mij,mj->mi", adj, rs) / sd[:, None]
        scale = np.einsum("mii->m", Gs) + 1e-300
        l0 = 1.0 - x.sum(axis=1)
        valid = (np.abs(det) > 1e-10 * scale**3) & (l0 >= -1e-12) & np.all(x >= -1e-12, axis=1)
        v = w0[f] + np.einsum("mi,mid->md", x, Es)
        n2 = np.einsum("md,md->m", v, v)
        better = valid & (n2 < best[f])
        if better.any():
            fb = f[better]
            v_best[fb] = v[better]
            mask_best[fb, 0] = l0[better] > 1e-14
            mask_best[fb, 1:] = x[better] > 1e-14
    return v_best, mask_best


def _closest_on_simplex(W, active):
    """Closest point to the origin on each simplex (faces through slot 0); (v, new_active)."""
    m, k, d = W.shape
    if d == 2:
        return _closest_on_simplex_2d(W, active)
    if d == 3 and k == 4:
        return _closest_on_simplex_3d(W, active)
    best = np.full(m, np.inf)
    v_best = np.zeros((m, d))
    mask_best = np.zeros((m, k), dtype=bool)
    for face in _FACES[d]:
        v, mask, valid = _solve_face(W, face, active)
        n2 = np.einsum("md,md->m", v, v)
        better = valid & (n2 < best)
        best = np.where(better, n2, best)
        v_best = np.where(better[:, None], v, v_best)
        mask_best = np.where(better[:, None], mask, mask_best)
    return v_best, mask_best


def _gjk(sup_a, sup_b, v0, scale, tol=1e-8, max_iter=128):
    """Batched GJK. ``sup_a(idx, u)`` gives support points of rows ``idx`` of A (B likewise).

    The simplex is kept compacted with the newest support point in slot 0.

    Returns distance (m,), overlap (m,), unit normal A->B (m, d), gap (m,), iterations.
    """
    m, d = v0.shape
    k = d + 1
    W = np.zeros((m, k, d))
    active = np.zeros((m, k), dtype=bool)
    v = v0.copy()
    bad = np.einsum("md,md->m", v, v) < 1e-300
    v[bad] = np.eye(d)[0]
    dist = np.zeros(m)
    lower = np.zeros(m)
    overlap = np.zeros(m, dtype=bool)
    todo = np.arange(m)
    it = 0
    first = True
    for it in range(1, max_iter + 1):  # noqa: B007 - reported as the iteration count
        if todo.size == 0:
            break
        vt = v[todo]
        if not first:
            nv = np.sqrt(np.einsum("md,md->m", vt, vt))
            tiny = nv <= 1e-12 * scale[todo]
            overlap[todo[tiny]] = True
            dist[todo[tiny]] = 0.0
            todo, vt, nv = todo[~tiny], vt[~tiny], nv[~tiny]
            if todo.size == 0:
                break
        w = sup_a(todo, -vt) - sup_b(todo, vt)
        if not first:
            lo = np.einsum("md,md->m", vt, w) / nv
            lower[todo] = np.maximum(lower[todo], lo)
            dist[todo] = nv
            done = (nv - lower[todo]) <= tol * scale[todo]
            todo, w = todo[~done], w[~done]
            if todo.size == 0:
                break
        first = False
        Wt = np.empty((todo.size, k, d))
        Wt[:, 1:] = W[todo, :-1]
        Wt[:, 0] = w
        at = np.empty((todo.size, k), dtype=bool)
        at[:, 1:] = active[todo, :-1]
        at[:, 0] = True
        vn, an = _closest_on_simplex(Wt, at)
        # Compact: active slots first, newest stays first among them.
        order = np.argsort(~an, axis=1, kind="stable")
        W[todo] = np.take_along_axis(Wt, order[:, :, None], axis=1)
        active[todo] = np.take_along_axis(an, order, axis=1)
        v[todo] = vn
        full = an.sum(axis=1) == k
        overlap[todo[full]] = True
        dist[todo[full]] = 0.0
        todo = todo[~full]
    if todo.size:
        # Did not certify within max_iter: keep the best bracket, flagged by its gap.
        dist[todo] = np.sqrt(np.einsum("md,md->m", v[todo], v[todo]))
    nrm = -v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)
    gap = np.where(overlap, 0.0, dist - lower)
    return dist, overlap, nrm, gap, it


def _pair_result(A, B, ia, ib, tol):
    Ap, Bp = A.take(ia), B.take(ib)
    scale = np.maximum(Ap.size, Bp.size)

    def sup_a(idx, u):
        return Ap.take(idx).support(u)

    def sup_b(idx, u):
        return Bp.take(idx).support(u)

    v0 = Ap.center - Bp.center
    dist, overlap, nrm, gap, it = _gjk(sup_a, sup_b, v0, scale, tol=tol)
    pa = Ap.support(nrm)
    pb = Bp.support(-nrm)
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


def distances(shapes_a, shapes_b, tol=1e-8):
    """Element-wise distances between ``shapes_a[i]`` and ``shapes_b[i]``.

    Parameters
    ----------
    shapes_a, shapes_b : sequence of SQs or :class:`SQArray`, same length and dimension
    tol : float
        Certified accuracy relative to each pair's largest semi-axis.
    """
    A, B = _as_array(shapes_a, "shapes_a"), _as_array(shapes_b, "shapes_b")
    if len(A) != len(B) or A.dim != B.dim:
        raise ValidationError("shapes_b", f"{len(B)}x{B.dim}D", f"must match {len(A)}x{A.dim}D")
    idx = np.arange(len(A))
    return _pair_result(A, B, idx, idx, tol)


def pairwise_distances(shapes, pairs=None, tol=1e-8):
    """Distances of all pairs ``i < j`` of one scene (or the given pairs) in one batch.

    Parameters
    ----------
    shapes : sequence of SQs or :class:`SQArray`
    pairs : array-like, shape (m, 2), optional
        Default: every ``i < j``.

    Returns
    -------
    pairs : ndarray, shape (m, 2)
    result : DistanceResult
    """
    S = _as_array(shapes, "shapes")
    if pairs is None:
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

    def sup_a(idx, u):
        return S.take(idx).support(u)

    def sup_b(idx, u):
        return pts[idx]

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
