"""Exponent eps = 2 (the diamond / octahedron) and its neighbourhood, against a brute-force oracle.

At ``eps = 2`` the dual exponent ``q = 2 / (2 - eps)`` is infinite: the support function is a
max-norm and its maximizers are vertices (or, on ties, face midpoints). The oracle shares no code
with ``retrieval.geometry``: it parametrizes each boundary by radial projection of the paper's
``F`` (its own formula), samples it densely on a grid whose lines contain every vertex and crease
of these shapes, and answers with a KD-tree. It brackets the exact distance: the samples lie on
the boundaries, so their nearest pair can only over-estimate it, and by no more than the sum of
the two sampling radii (the largest chord between neighbouring samples in 2D, the largest grid
cell diameter in 3D; the grid's cells never straddle an edge of these bodies, so the surface
over a cell stays within one diameter of its corners).
"""

from __future__ import annotations

import functools
import itertools

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from retrieval.errors import ValidationError
from retrieval.geometry import (
    SQArray,
    Superellipse,
    Superquadric,
    distance,
    distances,
    point_distances,
)

N_2D = 20000  # a multiple of 4: the axis directions (every vertex) are samples
K_3D = 81  # odd: each cube face's mid-lines are grid lines (the creases of these bodies)
# GJK's certified accuracy (its default tol, relative to the pair's largest semi-axis), plus
# round-off.
TIGHT = 1.5e-8


# -- the oracle ---------------------------------------------------------------------------------
def _F_local(axes, e1, e2, t):
    """The paper's inside-outside function (own implementation, no library code)."""
    if len(axes) == 2:
        p = 2.0 / e1
        return np.abs(t[..., 0] / axes[0]) ** p + np.abs(t[..., 1] / axes[1]) ** p - 1.0
    xy = np.abs(t[..., 0] / axes[0]) ** (2 / e2) + np.abs(t[..., 1] / axes[1]) ** (2 / e2)
    return xy ** (e2 / e1) + np.abs(t[..., 2] / axes[2]) ** (2 / e1) - 1.0


def _params(sq):
    if sq.dim == 2:
        return np.array([sq.a, sq.b]), sq.eps, sq.eps, np.array(sq.center), sq.theta
    return np.array(sq.semi_axes), sq.eps1, sq.eps2, np.array(sq.center), sq.quaternion


def _rotation(sq):
    if sq.dim == 2:
        c, s = np.cos(sq.theta), np.sin(sq.theta)
        return np.array([[c, -s], [s, c]])
    return Rotation.from_quat(sq.quaternion).as_matrix()


def oracle_F(sq, x):
    axes, e1, e2, c, _ = _params(sq)
    return _F_local(axes, e1, e2, (np.asarray(x) - c) @ _rotation(sq))


def _project(sq, dirs):
    """Boundary points on the rays ``axes * dirs`` (local), by the closed form of F on a ray."""
    axes, e1, e2, _, _ = _params(sq)
    loc = dirs * axes
    # F(s * loc) + 1 = s^(2/e1) (F(loc) + 1): the boundary is at s = (F(loc) + 1)^(-e1/2).
    s = (_F_local(axes, e1, e2, loc) + 1.0) ** (-e1 / 2.0)
    return loc * s[..., None]


@functools.lru_cache(maxsize=64)
def oracle_samples(sq):
    """Dense boundary samples (world) and a sampling radius: every boundary point lies within
    the radius of a sample."""
    R, c = _rotation(sq), np.asarray(sq.center)
    if sq.dim == 2:
        phi = np.arange(N_2D) * (2 * np.pi / N_2D)
        dirs = np.stack([np.cos(phi), np.sin(phi)], -1)
        dirs[np.abs(dirs) < 1e-12] = 0.0  # exact axis directions: the vertices themselves
        loc = _project(sq, dirs)
        chords = np.linalg.norm(np.diff(np.vstack([loc, loc[:1]]), axis=0), axis=1)
        # A convex arc whose tangent turns by < 120 deg is shorter than twice its chord, so
        # its points are within one chord of an end (the sharp vertices are samples).
        return loc @ R.T + c, float(chords.max())
    u = np.linspace(-1.0, 1.0, K_3D)
    U, V = np.meshgrid(u, u, indexing="ij")
    one = np.ones_like(U)
    faces = []
    for axis, sign in itertools.product(range(3), (-1.0, 1.0)):
        cols = [U, V]
        cols.insert(axis, sign * one)
        faces.append(np.stack(cols, -1))
    grid = np.stack(faces)  # (6, K, K, 3) cube-surface directions
    loc = _project(sq, grid / np.linalg.norm(grid, axis=-1, keepdims=True))
    corners = [loc[:, :-1, :-1], loc[:, 1:, :-1], loc[:, :-1, 1:], loc[:, 1:, 1:]]
    diam = max(
        float(np.linalg.norm(p - q, axis=-1).max()) for p, q in itertools.combinations(corners, 2)
    )
    return loc.reshape(-1, 3) @ R.T + c, diam


def oracle_distance(A, B):
    """``(lower, upper, overlap)``: the distance lies in ``[lower, upper]`` when disjoint;
    ``overlap`` is True when a sample of one boundary is strictly inside the other."""
    pa, ra = oracle_samples(A)
    pb, rb = oracle_samples(B)
    # A KD-tree query slows to a crawl when the two sets are far apart relative to their
    # spacing; a brute-force pass over every 16th sample bounds the answer first, so that the
    # full query prunes almost everything.
    ca, cb = pa[::16], pb[::16]
    d2 = np.sum(ca * ca, 1)[:, None] - 2.0 * ca @ cb.T + np.sum(cb * cb, 1)[None]
    coarse = np.sqrt(max(float(d2.min()), 0.0))
    d, _ = cKDTree(pb).query(pa, distance_upper_bound=1.001 * coarse + 1e-9)
    upper = float(d.min())
    overlap = bool(np.any(oracle_F(B, pa) < 0) or np.any(oracle_F(A, pb) < 0))
    overlap |= bool(oracle_F(B, A.center) < 0 or oracle_F(A, B.center) < 0)
    return upper - ra - rb, upper, overlap, ra + rb


# -- shapes -------------------------------------------------------------------------------------
EPS_2D = [2.0, 2.0, 2.0, 1.999, 2.0 - 1e-9, 1.0, 0.5, 0.1]
EPS_3D = [(2.0, 2.0), (2.0, 2.0), (2.0, 1.0), (1.0, 2.0), (2.0, 0.3), (0.3, 2.0), (1.999, 2.0)]


def _shape(rng, dim, eps, aspect, size=1.0):
    big = size * rng.uniform(0.4, 1.0)
    if dim == 2:
        ax = [big, big / aspect]
        rng.shuffle(ax)
        return Superellipse(ax[0], ax[1], eps, (0.0, 0.0), rng.uniform(-np.pi, np.pi))
    ax = big / np.exp(rng.uniform(0.0, np.log(aspect), 3))
    ax[rng.integers(3)] = big
    ax[rng.integers(3)] = big / aspect
    q = Rotation.random(random_state=int(rng.integers(2**31))).as_quat()
    return Superquadric(tuple(ax), eps[0], eps[1], (0.0, 0.0, 0.0), tuple(q))


def _place(s, c):
    return s.with_pose(tuple(c), s.theta if s.dim == 2 else s.quaternion)


def _pairs(dim, n, seed):
    """Pairs with at least one eps = 2 shape (or near it), aspect ratios up to 1:50, placed so
    that roughly a third overlap."""
    rng = np.random.default_rng(seed)
    pool = EPS_2D if dim == 2 else EPS_3D
    out = []
    for k in range(n):
        ea = pool[k % 3] if dim == 2 else pool[k % 2]
        eb = pool[rng.integers(len(pool))]
        aspect_a = [1.0, 5.0, 50.0][k % 3]
        A = _shape(rng, dim, ea, aspect_a)
        B = _shape(rng, dim, eb, float(rng.choice([1.0, 3.0, 20.0, 50.0])))
        u = rng.normal(size=dim)
        u /= np.linalg.norm(u)
        reach = np.max(A.axes) + np.max(B.axes)
        out.append((A, _place(B, u * reach * rng.uniform(0.3, 1.3))))
    return out


PAIRS = {2: _pairs(2, 36, 7), 3: _pairs(3, 14, 8)}


# -- distances against the oracle ---------------------------------------------------------------
@pytest.mark.parametrize("dim", [2, 3])
def test_distance_within_the_oracle_bracket(dim):
    pairs = PAIRS[dim]
    res = distances([p[0] for p in pairs], [p[1] for p in pairs])
    assert np.all(np.isfinite(res.distance)) and np.all(np.isfinite(res.points_a))
    n_dist = n_ovl = 0
    for k, (A, B) in enumerate(pairs):
        size = max(np.max(A.axes), np.max(B.axes))
        lower, upper, overlap, bound = oracle_distance(A, B)
        d = res.distance[k]
        if not overlap:
            assert d <= upper + TIGHT * size, (k, d, upper)
            assert d >= lower - TIGHT * size, (k, d, lower)
            if lower > 0:
                assert not res.overlap[k], k
            n_dist += 1
        elif bound < 0.5 * size:
            # Deep enough that the samples prove it: a sample well inside the other body.
            pa, _ = oracle_samples(A)
            pb, _ = oracle_samples(B)
            depth = -min(np.min(oracle_F(B, pa)), np.min(oracle_F(A, pb)))
            if depth > 1e-3:
                assert res.overlap[k] and d == 0.0, (k, d)
                n_ovl += 1
    assert n_dist >= len(pairs) // 3 and n_ovl >= len(pairs) // 5, (n_dist, n_ovl)


@pytest.mark.parametrize("dim", [2, 3])
def test_closest_points_and_separating_plane_certify_the_distance(dim):
    """Sharper than the bracket: the witness points are on both boundaries, the planes through
    them normal to ``normal`` are ``distance`` apart and separate every oracle sample of the two
    shapes (which proves the distance from below up to sampling).

    At eps = 2 two parallel edges or faces make the support point along the normal non-unique,
    so ``|pb - pa|`` may exceed the distance; the planes (what the Voronoi bisectors use) are
    exact."""
    pairs = PAIRS[dim]
    res = distances([p[0] for p in pairs], [p[1] for p in pairs])
    checked = 0
    for k, (A, B) in enumerate(pairs):
        if res.overlap[k]:
            continue
        size = max(np.max(A.axes), np.max(B.axes))
        pa, pb, n = res.points_a[k], res.points_b[k], res.normal[k]
        assert abs(n @ (pb - pa) - res.distance[k]) <= 1e-7 * size
        assert np.linalg.norm(pb - pa) >= res.distance[k] - 1e-7 * size
        assert abs(oracle_F(A, pa[None])[0]) < 1e-6 and abs(oracle_F(B, pb[None])[0]) < 1e-6
        sa, _ = oracle_samples(A)
        sb, _ = oracle_samples(B)
        assert np.max(sa @ n) <= n @ pa + 1e-7 * size, k
        assert np.min(sb @ n) >= n @ pb - 1e-7 * size, k
        checked += 1
    assert checked >= len(pairs) // 3


@pytest.mark.parametrize(
    "A, B, expected",
    [
        # Unit diamonds: vertex to vertex along x, parallel edges along the diagonal.
        (Superellipse(1, 1, 2.0), Superellipse(1, 1, 2.0, (3.0, 0.0)), 1.0),
        (Superellipse(1, 1, 2.0), Superellipse(1, 1, 2.0, (2.0, 2.0)), np.sqrt(2.0)),
        # Diamond vertex against a circle.
        (Superellipse(2, 1, 2.0), Superellipse(1, 1, 1.0, (4.0, 0.0)), 1.0),
        # A 1:50 needle vertex to vertex, and side by side (parallel long edges).
        (Superellipse(1, 0.02, 2.0), Superellipse(1, 0.02, 2.0, (2.5, 0.0)), 0.5),
        (
            Superellipse(1, 0.02, 2.0),
            Superellipse(1, 0.02, 2.0, (0.0, 0.1)),
            0.06,  # vertex to vertex: the edges diverge from there
        ),
        # Octahedra: vertex to vertex, parallel faces (x + y + z = 1 and = 5).
        (Superquadric((1, 1, 1), 2.0, 2.0), Superquadric((1, 1, 1), 2.0, 2.0, (3, 0, 0)), 1.0),
        (
            Superquadric((1, 1, 1), 2.0, 2.0),
            Superquadric((1, 1, 1), 2.0, 2.0, (2, 2, 2)),
            4.0 / np.sqrt(3.0),
        ),
        # Octahedron vertex against a sphere.
        (Superquadric((1, 1, 1), 2.0, 2.0), Superquadric((1, 1, 1), 1.0, 1.0, (0, 0, 3)), 1.0),
    ],
)
def test_exact_distances_in_closed_form(A, B, expected):
    """Axis-aligned diamonds and octahedra: ties in every support query (face midpoints)."""
    res = distances([A], [B])
    d, n, pa, pb = res.distance[0], res.normal[0], res.points_a[0], res.points_b[0]
    assert not res.overlap[0] and d == pytest.approx(expected, rel=1e-7)
    assert n @ (pb - pa) == pytest.approx(expected, rel=1e-7)
    assert abs(A.inside_outside(pa)) < 1e-12 and abs(B.inside_outside(pb)) < 1e-12


def test_overlap_flag_and_touching():
    A = Superellipse(1, 0.5, 2.0)
    for c, ovl in [((1.9, 0.0), True), ((0.0, 0.9), True), ((2.0 + 1e-6, 0.0), False)]:
        d, o, _, _ = distance(A, Superellipse(1, 0.5, 2.0, c))
        assert o is ovl and (d == 0.0) is ovl, (c, d, o)
    O = Superquadric((1, 2, 0.5), 2.0, 2.0)
    d, o, _, _ = distance(O, Superquadric((0.3, 0.3, 0.3), 2.0, 1.0, (0.0, 0.0, 0.7)))
    assert o and d == 0.0  # the small body's lower vertex (z = 0.4) is inside


@pytest.mark.parametrize("dim", [2, 3])
def test_continuous_as_eps_tends_to_two(dim):
    """Exponents just below 2 give the eps = 2 distance in the limit, with no NaN or inf."""
    rng = np.random.default_rng(11 + dim)
    for _ in range(5):
        e2 = (2.0, 2.0)
        A = _shape(rng, dim, 2.0 if dim == 2 else e2, 20.0)
        B = _place(_shape(rng, dim, 2.0 if dim == 2 else e2, 5.0), rng.normal(size=dim) * 1.5)

        def with_eps(s, e):
            if dim == 2:
                return Superellipse(s.a, s.b, e, s.center, s.theta)
            return Superquadric(s.semi_axes, e, e, s.center, s.quaternion)

        d2 = distance(A, B)[0]
        size = max(np.max(A.axes), np.max(B.axes))
        for delta, tol in [(1e-13, 1e-7), (1e-9, 1e-7), (1e-6, 1e-5), (1e-3, 2e-3)]:
            d = distance(with_eps(A, 2.0 - delta), with_eps(B, 2.0 - delta))[0]
            assert np.isfinite(d) and abs(d - d2) <= tol * size, (delta, d, d2)


# -- support, inside-outside, normals, sampling, bounds -----------------------------------------
SHAPES = [
    Superellipse(1.0, 0.5, 2.0, (0.3, -0.2), 0.4),
    Superellipse(1.0, 0.02, 2.0, (0.0, 0.0), -1.1),
    Superellipse(0.7, 0.3, 1.999, (1.0, 1.0), 2.0),
    Superquadric((1.0, 0.5, 0.25), 2.0, 2.0, (0.1, 0.2, 0.3), (0.1, 0.2, 0.3, 0.9)),
    Superquadric((1.0, 0.02, 0.3), 2.0, 1.0, (0.0, 0.0, 0.0), (0.5, -0.5, 0.1, 0.7)),
    Superquadric((0.4, 0.8, 1.0), 0.5, 2.0, (1.0, 0.0, -1.0), (0.0, 0.3, 0.0, 0.95)),
    Superquadric((0.5, 0.5, 0.5), 1.999, 1.999),
]
IDS = ["diamond", "needle-1:50", "eps1.999", "octahedron", "e1=2-1:50", "e2=2", "3d-1.999"]


def _directions(dim, n, seed):
    u = np.random.default_rng(seed).normal(size=(n, dim))
    # Axis and diagonal directions hit the ties (vertices, face midpoints) on purpose.
    extra = np.vstack([np.eye(dim), -np.eye(dim), np.ones((1, dim)), -np.ones((1, dim))])
    return np.vstack([u, extra])


@pytest.mark.parametrize("sq", SHAPES, ids=IDS)
def test_support_matches_the_maximum_over_dense_samples(sq):
    samples, radius = oracle_samples(sq)
    u = _directions(sq.dim, 200, 3)
    h, p = sq.support(u)
    best = np.max(samples @ u.T, axis=0)
    un = np.linalg.norm(u, axis=1)
    assert np.all(h >= best - 1e-12 * un) and np.all(h <= best + radius * un)
    # The support points lie on the boundary and attain the value.
    assert np.allclose(np.einsum("ij,ij->i", u, p), h, atol=1e-12)
    assert np.max(np.abs(oracle_F(sq, p))) < 1e-9
    # The batched form (column layout, shared exponents) gives the same.
    arr = SQArray.from_shapes([sq] * len(u))
    assert np.allclose(arr.support_values(u), h, atol=1e-12)
    assert np.allclose(arr.support(u), p, atol=1e-12)


def test_batched_support_with_mixed_exponents_per_row():
    """Rows with q = inf (eps = 2) and finite q in one batch take the per-row exponent path."""
    shapes2 = [SHAPES[0], Superellipse(0.5, 0.5, 1.0), SHAPES[2], Superellipse(1, 1, 0.1)]
    shapes3 = [SHAPES[3], SHAPES[4], SHAPES[5], Superquadric((1, 1, 1), 1.0, 1.0)]
    for shapes in (shapes2, shapes3):
        dim = shapes[0].dim
        u = _directions(dim, 50, 5)
        rows = [s for s in shapes for _ in range(len(u))]
        U = np.tile(u, (len(shapes), 1))
        arr = SQArray.from_shapes(rows)
        h_each = np.concatenate([s.support(u)[0] for s in shapes])
        p_each = np.concatenate([s.support(u)[1] for s in shapes])
        assert np.allclose(arr.support_values(U), h_each, atol=1e-12)
        assert np.allclose(arr.support(U), p_each, atol=1e-12)


@pytest.mark.parametrize("sq", SHAPES, ids=IDS)
def test_boundary_samples_have_F_zero_and_points_are_classified(sq):
    methods = ["arc", "param"] if sq.dim == 2 else ["area", "param"]
    for m in methods:
        pts = sq.sample_boundary(400, method=m)
        assert np.all(np.isfinite(pts))
        assert np.max(np.abs(sq.inside_outside(pts))) < 1e-9
        assert np.max(np.abs(oracle_F(sq, pts))) < 1e-7
    samples, _ = oracle_samples(sq)
    samples = samples[:: max(1, len(samples) // 3000)]
    assert np.max(np.abs(sq.inside_outside(samples))) < 1e-9
    c = np.asarray(sq.center)
    inner, outer = c + 0.99 * (samples - c), c + 1.01 * (samples - c)
    assert np.all(sq.contains(inner)) and not np.any(sq.contains(outer))
    assert np.all(sq.inside_outside(inner) < 0) and np.all(sq.inside_outside(outer) > 0)
    # Inside: 0, or below GJK's certified accuracy where the origin lies on a simplex face.
    assert np.all(point_distances(sq, inner[:200]) <= 1e-8 * np.max(sq.axes))
    assert np.all(point_distances(sq, outer[:200]) > 0.0)


@pytest.mark.parametrize("sq", SHAPES, ids=IDS)
def test_normals_are_valid_subgradients(sq):
    """Every normal supports the shape at its point (``h(n) = n . p``), vertices included."""
    samples, _ = oracle_samples(sq)
    pts = np.vstack(
        [samples[:: max(1, len(samples) // 500)], sq.support(_directions(sq.dim, 0, 0))[1]]
    )
    n = sq.normals(pts)
    assert np.all(np.isfinite(n)) and np.allclose(np.linalg.norm(n, axis=1), 1.0)
    h, _ = sq.support(n)
    assert np.allclose(h, np.einsum("ij,ij->i", n, pts), atol=1e-9 * np.max(sq.axes))


def test_diamond_edge_normals_are_constant():
    d = Superellipse(2.0, 1.0, 2.0, (0.5, 0.5), 0.3)
    t = np.linspace(0.05, 0.95, 20)
    loc = np.stack([2.0 * t, 1.0 * (1 - t)], -1)  # the first-quadrant edge, local frame
    n = d.normals(d.to_world(loc))
    want = d.rotation @ (np.array([1 / 2.0, 1.0]) / np.hypot(0.5, 1.0))
    assert np.allclose(n, want, atol=1e-12)


@pytest.mark.parametrize("sq", SHAPES, ids=IDS)
def test_bounds_and_bounding_radius(sq):
    samples, radius = oracle_samples(sq)
    lo, hi = sq.bounds()
    assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
    assert np.all(samples >= lo - 1e-12) and np.all(samples <= hi + 1e-12)
    assert np.allclose(samples.min(0), lo, atol=radius) and np.allclose(
        samples.max(0), hi, atol=radius
    )
    r = np.linalg.norm(samples - np.asarray(sq.center), axis=1).max()
    assert sq.bounding_radius >= r - 1e-12


def test_octahedron_and_diamond_are_exact():
    d = Superellipse(2.0, 1.0, 2.0)
    assert d.area() == pytest.approx(4.0)  # 2ab
    assert d.gauge(np.array([[1.0, 0.5]])) == pytest.approx(1.0)  # |x/a| + |y/b|
    o = Superquadric((1.0, 2.0, 3.0), 2.0, 2.0)
    assert o.gauge(np.array([[0.5, 0.5, 0.75]])) == pytest.approx(1.0)
    h, p = o.support(np.array([[1.0, 1.0, 1.0], [1.0, 0.0, 0.0]]))
    assert np.allclose(h, [3.0, 1.0]) and np.allclose(p, [[0, 0, 3], [1, 0, 0]])


def test_no_warnings_at_eps_two():
    shapes = [Superellipse(1, 0.5, 2.0), Superquadric((1, 2, 3), 2.0, 2.0)]
    with np.errstate(all="raise"):
        for s in shapes:
            u = _directions(s.dim, 20, 1)
            s.support(u)
            s.normals(s.sample_boundary(100))
            s.inside_outside(s.sample_boundary(100))
            SQArray.from_shapes([s] * len(u)).support(u)


@pytest.mark.parametrize("bad", [2.0 + 1e-12, 2.5, 0.0, -1.0, float("nan"), float("inf")])
def test_eps_outside_the_range_is_a_named_error(bad):
    with pytest.raises(ValidationError) as e:
        Superellipse(1, 1, bad)
    assert e.value.field == "eps" and "0 < eps <= 2" in e.value.reason
    with pytest.raises(ValidationError) as e:
        Superquadric((1, 1, 1), 1.0, bad)
    assert e.value.field == "eps2"


@pytest.mark.parametrize("bad", [True, "1.0", None])
def test_eps_must_be_a_number(bad):
    with pytest.raises(ValidationError) as e:
        Superellipse(1, 1, bad)
    assert e.value.field == "eps"


@pytest.mark.parametrize("bad", [(True, 1.0), ("0.5", 1.0)])
def test_semi_axes_must_be_numbers(bad):
    with pytest.raises(ValidationError) as e:
        Superellipse(*bad, 1.0)
    assert e.value.field == "axes"
    with pytest.raises(ValidationError) as e:
        Superquadric((*bad, 1.0), 1.0, 1.0)
    assert e.value.field == "axes"
