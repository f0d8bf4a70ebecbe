"""Compiled kernels of :mod:`retrieval.geometry._enclose`: hulls, growth, enclosing superellipses.

Every kernel calls only functions of this module: Numba's on-disk cache (``cache=True``) keys
a kernel on its own module's source, and would not notice a change in another module.

Only two kernels are entry points from Python (:func:`convex_hull`, :func:`enclose_sets`):
each entry point costs a cache load (tens of milliseconds) in the first frame of a process,
its callees are compiled into it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Smallest semi-axis of a bounding-rectangle candidate (m): a degenerate (collinear) set
# still gets a superellipse with positive axes.
MIN_AXIS = 1e-4
# Relative slack on the final semi-axes: every point's gauge is <= 1 to round-off.
SLACK = 1e-9
# Sine of the angle below which three hull vertices count as collinear (see _not_left).
HULL_TOL = 1e-12


@njit(cache=True)
def _cross(pts, o, a, b):
    """z of ``(a - o) x (b - o)`` for point indices: > 0 for a left turn."""
    return (pts[a, 0] - pts[o, 0]) * (pts[b, 1] - pts[o, 1]) - (pts[a, 1] - pts[o, 1]) * (
        pts[b, 0] - pts[o, 0]
    )


@njit(cache=True)
def _not_left(pts, o, a, b):
    """Whether ``a`` is not a left turn from ``o`` to ``b`` (the monotone chain drops it):
    a right turn, or collinear to ``HULL_TOL`` of the angle. A vertex that far from straight
    is round-off (e.g. of rotating collinear mesh vertices), and keeping it would make the
    vertex count depend on the pose; the hull then misses the input by at most
    ``HULL_TOL * |a - o|``, far inside the enclosure's relative :data:`SLACK`."""
    ax = pts[a, 0] - pts[o, 0]
    ay = pts[a, 1] - pts[o, 1]
    bx = pts[b, 0] - pts[o, 0]
    by = pts[b, 1] - pts[o, 1]
    return ax * by - ay * bx <= HULL_TOL * math.hypot(ax, ay) * math.hypot(bx, by)


@njit(cache=True)
def _outside_octagon(pts):
    """Indices of the points not strictly inside the polygon of the extreme points along
    x, y, x + y and x - y (Akl-Toussaint): no point strictly inside a polygon of input points
    is a hull vertex, and a segment's points fill its footprint, so most are dropped in O(n)
    before the O(n log n) sort."""
    n = pts.shape[0]
    # Extreme points in angular order: min y, max x - y, max x, max x + y, max y,
    # min x - y, min x, min x + y (counter-clockwise around the set).
    ext = np.zeros(8, np.int64)
    for i in range(1, n):
        x = pts[i, 0]
        y = pts[i, 1]
        if y < pts[ext[0], 1]:
            ext[0] = i
        if x - y > pts[ext[1], 0] - pts[ext[1], 1]:
            ext[1] = i
        if x > pts[ext[2], 0]:
            ext[2] = i
        if x + y > pts[ext[3], 0] + pts[ext[3], 1]:
            ext[3] = i
        if y > pts[ext[4], 1]:
            ext[4] = i
        if x - y < pts[ext[5], 0] - pts[ext[5], 1]:
            ext[5] = i
        if x < pts[ext[6], 0]:
            ext[6] = i
        if x + y < pts[ext[7], 0] + pts[ext[7], 1]:
            ext[7] = i
    out = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        inside = False
        for e in range(8):
            a = ext[e]
            b = ext[(e + 1) % 8]
            if a == b:
                continue  # coincident extremes: this side is a point, the next ones decide
            # Strictly left of every (counter-clockwise) side: strictly inside.
            if _cross(pts, a, b, i) <= 0.0:
                inside = False
                break
            inside = True
        if not inside:
            out[m] = i
            m += 1
    return out[:m]


@njit(cache=True)
def convex_hull(pts):
    """Vertices of the convex hull of a planar point set (Andrew's monotone chain).

    Parameters
    ----------
    pts : ndarray, shape (n, 2), float64

    Returns
    -------
    ndarray, shape (k, 2)
        Counter-clockwise, starting at the lexicographically smallest point, without repeated
        or collinear (to :data:`HULL_TOL`) vertices: ``k = 1`` for coincident points,
        ``k = 2`` for collinear ones, ``k = 0`` for no points.
    """
    n_all = pts.shape[0]
    if n_all == 0:
        return np.empty((0, 2))
    keep = _outside_octagon(pts)
    n = keep.shape[0]
    # Lexicographic order (x, then y) by two stable sorts: deterministic for ties.
    ys = np.empty(n)
    for i in range(n):
        ys[i] = pts[keep[i], 1]
    o1 = np.argsort(ys, kind="mergesort")
    xs = np.empty(n)
    for i in range(n):
        xs[i] = pts[keep[o1[i]], 0]
    o2 = np.argsort(xs, kind="mergesort")
    # Sorted unique points (repeated points would make zero-length edges).
    order = np.empty(n, np.int64)
    m = 0
    for j in range(n):
        i = keep[o1[o2[j]]]
        if m > 0:
            p = order[m - 1]
            if pts[i, 0] == pts[p, 0] and pts[i, 1] == pts[p, 1]:
                continue
        order[m] = i
        m += 1
    if m <= 2:
        out = np.empty((m, 2))
        for j in range(m):
            out[j, 0] = pts[order[j], 0]
            out[j, 1] = pts[order[j], 1]
        return out
    h = np.empty(2 * m, np.int64)
    k = 0
    for j in range(m):  # lower chain
        i = order[j]
        while k >= 2 and _not_left(pts, h[k - 2], h[k - 1], i):
            k -= 1
        h[k] = i
        k += 1
    lower = k + 1
    for j in range(m - 2, -1, -1):  # upper chain
        i = order[j]
        while k >= lower and _not_left(pts, h[k - 2], h[k - 1], i):
            k -= 1
        h[k] = i
        k += 1
    k -= 1  # the last vertex is the first again
    out = np.empty((k, 2))
    for j in range(k):
        out[j, 0] = pts[h[j], 0]
        out[j, 1] = pts[h[j], 1]
    return out


@njit(cache=True)
def _lowest(h):
    """Index of the vertex with the smallest ``(y, x)``: where a Minkowski merge starts."""
    j = 0
    for i in range(1, h.shape[0]):
        if h[i, 1] < h[j, 1] or (h[i, 1] == h[j, 1] and h[i, 0] < h[j, 0]):
            j = i
    return j


@njit(cache=True)
def _minkowski(A, B, scale):
    """Minkowski sum of two convex polygons, ``A ⊕ scale B``, shape (<= n + m, 2).

    Both counter-clockwise (a point or a segment is a polygon of 1 or 2 vertices). Their
    edges are merged by direction from the lowest vertices, ``O(n + m)``: the vertices of the
    sum are sums of vertices, and parallel edges are merged into one.
    """
    n = A.shape[0]
    m = B.shape[0]
    ia = _lowest(A)
    ib = _lowest(B)
    out = np.empty((n + m, 2))
    i = 0
    j = 0
    k = 0
    while i < n or j < m:
        a0 = (ia + i) % n
        b0 = (ib + j) % m
        out[k, 0] = A[a0, 0] + scale * B[b0, 0]
        out[k, 1] = A[a0, 1] + scale * B[b0, 1]
        k += 1
        a1 = (ia + i + 1) % n
        b1 = (ib + j + 1) % m
        cr = (A[a1, 0] - A[a0, 0]) * (B[b1, 1] - B[b0, 1]) - (A[a1, 1] - A[a0, 1]) * (
            B[b1, 0] - B[b0, 0]
        )
        # The edge turning less comes first; an exhausted polygon's edges are done.
        if j >= m or (i < n and cr > 0.0):
            i += 1
        elif i >= n or cr < 0.0:
            j += 1
        else:
            i += 1
            j += 1
    return out[:k]


@njit(cache=True)
def _grow(hull, dx, dy, ext, delta, poly):
    """The hull extended on its far side by ``ext`` along ``(dx, dy)`` (its vertices beyond the
    vertex mean, moved), then grown by ``delta`` (Minkowski sum with ``delta * poly``, a
    counter-clockwise polygon circumscribing the unit disk), as a convex polygon (k, 2)."""
    k = hull.shape[0]
    if ext > 0.0:
        cx = 0.0
        cy = 0.0
        for i in range(k):
            cx += hull[i, 0]
            cy += hull[i, 1]
        cx /= k
        cy /= k
        n_far = 0
        for i in range(k):
            if (hull[i, 0] - cx) * dx + (hull[i, 1] - cy) * dy > 0.0:
                n_far += 1
        base = np.empty((k + n_far, 2))
        j = 0
        for i in range(k):
            base[i, 0] = hull[i, 0]
            base[i, 1] = hull[i, 1]
            if (hull[i, 0] - cx) * dx + (hull[i, 1] - cy) * dy > 0.0:
                base[k + j, 0] = hull[i, 0] + ext * dx
                base[k + j, 1] = hull[i, 1] + ext * dy
                j += 1
        hull = convex_hull(base)
    if delta <= 0.0:
        return hull
    return _minkowski(hull, poly, delta)


@njit(cache=True)
def _perimeter(h):
    """Perimeter of the closed polygon ``h`` (twice the length of a segment)."""
    k = h.shape[0]
    per = 0.0
    for i in range(k):
        j = (i + 1) % k
        per += math.hypot(h[j, 0] - h[i, 0], h[j, 1] - h[i, 1])
    return per


@njit(cache=True)
def rect_angle(h):
    """Angle in ``[0, pi/2)`` of the minimum-area bounding rectangle of a convex polygon.

    One of its sides lies along a hull edge, so every edge's direction is tried (``O(k^2)``
    for ``k`` vertices: a few dozen here); the first smallest area wins. 0 for ``k < 3``.
    """
    k = h.shape[0]
    if k < 3:
        return 0.0
    q = 0.5 * math.pi
    best = np.inf
    best_i = -1
    for i in range(k):
        j = (i + 1) % k
        ex = h[j, 0] - h[i, 0]
        ey = h[j, 1] - h[i, 1]
        el = math.hypot(ex, ey)
        if el == 0.0:
            continue
        # The rectangle along the edge: its unit direction, no angle needed until the end.
        c = ex / el
        s = ey / el
        lo_u = np.inf
        hi_u = -np.inf
        lo_v = np.inf
        hi_v = -np.inf
        for p in range(k):
            u = c * h[p, 0] + s * h[p, 1]
            v = -s * h[p, 0] + c * h[p, 1]
            lo_u = min(lo_u, u)
            hi_u = max(hi_u, u)
            lo_v = min(lo_v, v)
            hi_v = max(hi_v, v)
        area = (hi_u - lo_u) * (hi_v - lo_v)
        if area < best:
            best = area
            best_i = i
    if best_i < 0:
        return 0.0
    j = (best_i + 1) % k
    th = math.atan2(h[j, 1] - h[best_i, 1], h[j, 0] - h[best_i, 0])
    th = th - math.floor(th / q) * q
    if th >= q:
        th = 0.0
    best_th = th
    return best_th


@njit(cache=True)
def area_factor(eps):
    """``Gamma(1 + eps/2)^2 / Gamma(1 + eps)``: a superellipse's area over ``4 a b``."""
    return math.gamma(1.0 + 0.5 * eps) ** 2 / math.gamma(1.0 + eps)


@njit(cache=True)
def max_gauge(h, a, b, eps, cx, cy, th):
    """Largest gauge ``N`` over the points ``h`` (k, 2) of the superellipse ``(a, b, eps)``
    centred at ``(cx, cy)`` and rotated by ``th``: the same local frame and max-scaled
    lp-norm as :meth:`retrieval.geometry.Superellipse.gauge`."""
    c = math.cos(th)
    s = math.sin(th)
    p = 2.0 / eps
    out = 0.0
    for i in range(h.shape[0]):
        x = h[i, 0] - cx
        y = h[i, 1] - cy
        tx = abs((x * c + y * s) / a)
        ty = abs((-x * s + y * c) / b)
        m = max(tx, ty)
        if m > 0.0:
            g = m * ((tx / m) ** p + (ty / m) ** p) ** (1.0 / p)
            out = max(out, g)
    return out


@njit(cache=True)
def _enclose_hull(h, base, eps_grid, ratios, st, out):
    """The smallest candidate superellipse containing the convex polygon ``h`` (k, 2).

    Candidates: bounding rectangles of ``h`` at the angles ``base``, at its minimum-area
    rectangle's angle and at the starts' angles, centred on the rectangle, with the aspect
    factors ``ratios`` and the exponents ``eps_grid``, each scaled by ``s = max N(h)`` (the
    gauge is homogeneous of degree one); and the starts ``st`` (m, 6) as they are, scaled.
    Writes ``(a, b, eps, cx, cy, theta, area)`` into ``out`` (7,).

    The candidates are scored in the order angle, ratio, eps and the first smallest area wins.
    A candidate is abandoned as soon as one point shows that it cannot beat the best so far
    (its ``N^p`` above the bound the best area implies), and each candidate starts at the
    point that set the previous one's scale: the result is the one of the full search.
    """
    k = h.shape[0]
    n_st = st.shape[0]
    nb = base.shape[0]
    n_ang = nb + 1 + n_st
    angles = np.empty(n_ang)
    angles[:nb] = base
    angles[nb] = rect_angle(h)
    for j in range(n_st):
        angles[nb + 1 + j] = st[j, 5]
    n_e = eps_grid.shape[0]
    fac = np.empty(n_e)
    for ie in range(n_e):
        fac[ie] = area_factor(eps_grid[ie])
    lu = np.empty(k)
    lv = np.empty(k)
    best = np.inf
    b_au = b_bv = b_mu = b_mv = b_th = b_eps = 0.0
    arg = 0
    for ia in range(n_ang):
        th = angles[ia]
        c = math.cos(th)
        s = math.sin(th)
        lo_u = np.inf
        hi_u = -np.inf
        lo_v = np.inf
        hi_v = -np.inf
        for i in range(k):
            u = c * h[i, 0] + s * h[i, 1]
            v = -s * h[i, 0] + c * h[i, 1]
            lo_u = min(lo_u, u)
            hi_u = max(hi_u, u)
            lo_v = min(lo_v, v)
            hi_v = max(hi_v, v)
        half_u = max(0.5 * (hi_u - lo_u), MIN_AXIS)
        half_v = max(0.5 * (hi_v - lo_v), MIN_AXIS)
        mu = 0.5 * (lo_u + hi_u)
        mv = 0.5 * (lo_v + hi_v)
        # |t|^p = exp(p (log|d| - log a)): the logs once per angle, one exp per term. The
        # normalized coordinates are at most sqrt(1.15) ~ 1.07, so no power overflows.
        for i in range(k):
            du = abs(c * h[i, 0] + s * h[i, 1] - mu)
            dv = abs(-s * h[i, 0] + c * h[i, 1] - mv)
            lu[i] = math.log(du) if du > 0.0 else -np.inf
            lv[i] = math.log(dv) if dv > 0.0 else -np.inf
        for ir in range(ratios.shape[0]):
            r = math.sqrt(ratios[ir])
            au = half_u / r
            bv = half_v * r
            lau = math.log(au)
            lbv = math.log(bv)
            for ie in range(n_e):
                p = 2.0 / eps_grid[ie]
                a0 = 4.0 * au * bv * fac[ie]
                # area = a0 s^2 = a0 (max N^p)^(2/p): a win needs max N^p below lim.
                lim = np.inf
                if best < np.inf:
                    lim = (best / a0) ** (0.5 * p) * (1.0 + 1e-12)
                smax = math.exp(p * (lu[arg] - lau)) + math.exp(p * (lv[arg] - lbv))
                amax = arg
                if smax <= lim:
                    for i in range(k):
                        w = math.exp(p * (lu[i] - lau)) + math.exp(p * (lv[i] - lbv))
                        if w > smax:
                            smax = w
                            amax = i
                            if smax > lim:
                                break
                arg = amax
                if smax > lim:
                    continue
                sc = smax ** (1.0 / p)
                area = a0 * sc * sc
                if area < best:
                    best = area
                    b_au = au
                    b_bv = bv
                    b_mu = mu
                    b_mv = mv
                    b_th = th
                    b_eps = eps_grid[ie]
    # The winner, scaled by its gauge on every vertex computed as the Superellipse computes
    # it (the search's exp/log powers differ from that by round-off).
    c = math.cos(b_th)
    s = math.sin(b_th)
    cx = b_mu * c - b_mv * s
    cy = b_mu * s + b_mv * c
    g = max_gauge(h, b_au, b_bv, b_eps, cx, cy, b_th)
    if g <= 0.0:
        g = 1.0  # one point (all coincident): the smallest rectangle candidate as it is
    g *= 1.0 + SLACK
    out[0] = b_au * g
    out[1] = b_bv * g
    out[2] = b_eps
    out[3] = cx
    out[4] = cy
    out[5] = b_th
    out[6] = 4.0 * out[0] * out[1] * area_factor(b_eps)
    # The starts as they are, scaled to contain the polygon.
    for j in range(n_st):
        a, b, e = st[j, 0], st[j, 1], st[j, 2]
        g = max_gauge(h, a, b, e, st[j, 3], st[j, 4], st[j, 5]) * (1.0 + SLACK)
        if g <= 0.0:
            continue  # one point at its centre: scaled to nothing
        area = 4.0 * a * g * b * g * area_factor(e)
        if area < out[6]:
            out[0] = a * g
            out[1] = b * g
            out[2] = e
            out[3] = st[j, 3]
            out[4] = st[j, 4]
            out[5] = st[j, 5]
            out[6] = area


@njit(cache=True)
def enclose_sets(P, off, grow, dirs, exts, deltas, poly, base, eps_grid, ratios, st, st_off):
    """Smallest candidate superellipses of many point sets, optionally grown first.

    Parameters
    ----------
    P : ndarray, shape (N, 2)
        The points of all sets; set ``i`` is ``P[off[i]:off[i + 1]]`` (at least one point).
    off : ndarray of int64, shape (S + 1,)
    grow : bool
        Whether each set's hull is first extended and grown (:func:`_grow`) by ``dirs`` (S, 2)
        unit far directions, ``exts`` (S,) far-side extensions and ``deltas`` (S,) growths,
        with the unit polygon ``poly`` (m, 2); else these are ignored.
    base : ndarray, shape (nb,)
        Bounding-rectangle angles tried for every set.
    eps_grid, ratios : ndarray
        Exponents and aspect factors of the rectangle candidates.
    st : ndarray, shape (M, 6)
        Start superellipses ``(a, b, eps, cx, cy, theta)``; set ``i`` has
        ``st[st_off[i]:st_off[i + 1]]``.
    st_off : ndarray of int64, shape (S + 1,)

    Returns
    -------
    out : ndarray, shape (S, 7)
        ``(a, b, eps, cx, cy, theta, area)`` per set: every point of the (grown) set has gauge
        <= 1 to round-off (the axes carry a relative :data:`SLACK`).
    perimeter : ndarray, shape (S,)
        Perimeter of each (grown) hull.
    """
    n_set = off.shape[0] - 1
    out = np.empty((n_set, 7))
    per = np.empty(n_set)
    for i in range(n_set):
        h = convex_hull(P[off[i] : off[i + 1]])
        if grow:
            h = _grow(h, dirs[i, 0], dirs[i, 1], exts[i], deltas[i], poly)
        per[i] = _perimeter(h)
        _enclose_hull(h, base, eps_grid, ratios, st[st_off[i] : st_off[i + 1]], out[i])
    return out, per
