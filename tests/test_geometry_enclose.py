"""Smallest enclosing superellipses (retrieval.geometry._enclose and its kernels) against
brute-force references: containment of every input point, minimality over the candidate
family, hulls and growth against point clouds."""

import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from perception._obstacles import _POLY, object_obstacles
from retrieval.errors import ValidationError
from retrieval.geometry import Superellipse
from retrieval.geometry import _enclose_kernels as K
from retrieval.geometry._enclose import (
    _COARSE,
    _RATIOS,
    EPS_GRID,
    enclose,
    enclose_batch,
    hull_points,
)

# F = N^(2/eps) - 1 of every input point in its enclosing shape: the axes carry a relative
# 1e-9 of slack, so F <= 0 holds to round-off of the gauge (1e-12 is ample).
F_TOL = 1e-12


def _point_sets(seed, n_sets=40):
    """Random sets: clouds, boundaries of superellipses, and degenerate ones (one point,
    coincident points, collinear points, a grid with ties)."""
    rng = np.random.default_rng(seed)
    sets = [
        np.array([[0.1, -0.2]]),
        np.repeat([[0.05, 0.07]], 5, axis=0),
        np.c_[np.linspace(0, 0.1, 7), 0.5 * np.linspace(0, 0.1, 7)],
        np.round(rng.uniform(-0.05, 0.05, (60, 2)), 2),
    ]
    for _ in range(n_sets - len(sets)):
        n = int(rng.integers(3, 300))
        if rng.random() < 0.5:
            pts = rng.normal(0, 1, (n, 2)) * rng.uniform(0.002, 0.06, 2)
        else:
            sq = Superellipse(
                *rng.uniform(0.005, 0.06, 2),
                rng.uniform(0.1, 1.9),
                tuple(rng.uniform(-0.3, 0.3, 2)),
                rng.uniform(-4, 4),
            )
            pts = sq.sample_boundary(n) + rng.normal(0, 3e-4, (n, 2))
        c, s = np.cos(rng.uniform(-3, 3)), np.sin(rng.uniform(-3, 3))
        sets.append(pts @ np.array([[c, -s], [s, c]]) + rng.uniform(-0.5, 0.5, 2))
    return sets


def _lp_gauge(t_u, t_v, eps):
    """Gauge of normalized local coordinates, the textbook formula (no max-scaling needed
    for the coordinates of the reference below, all at most ~1.1)."""
    p = 2.0 / eps
    return (np.abs(t_u) ** p + np.abs(t_v) ** p) ** (1.0 / p)


def _area(a, b, eps):
    from scipy.special import gamma

    return 4 * a * b * gamma(1 + eps / 2) ** 2 / gamma(1 + eps)


def _min_rect_angle_bruteforce(pts):
    """Angle in [0, pi/2) of the smallest bounding rectangle along any pair of the points'
    Qhull vertices (a superset of the hull's edges), and its area."""
    if len(pts) >= 3:
        pts = pts[ConvexHull(pts).vertices]
    best, best_th = np.inf, 0.0
    for i in range(len(pts)):
        d = pts - pts[i]
        keep = np.hypot(d[:, 0], d[:, 1]) > 0
        for th in np.mod(np.arctan2(d[keep, 1], d[keep, 0]), 0.5 * np.pi):
            c, s = np.cos(th), np.sin(th)
            u, v = pts @ [c, s], pts @ [-s, c]
            area = np.ptp(u) * np.ptp(v)
            if area < best - 1e-15:
                best, best_th = area, th
    return best, best_th


def _reference_area(pts, starts=(), n_angles=6, coarse=False):
    """The smallest area over the candidate family, by a full grid search scored on every
    input point: angles (the grid, the smallest rectangle's, the starts'), aspect factors,
    exponents; then the starts scaled."""
    eps_grid, ratios = _COARSE if coarse else (EPS_GRID, _RATIOS)
    angles = list(np.linspace(0, 0.5 * np.pi, n_angles, endpoint=False))
    angles.append(_min_rect_angle_bruteforce(pts)[1] if len(hull_points(pts)) >= 3 else 0.0)
    angles += [s.theta for s in starts]
    best = np.inf
    for th in angles:
        c, s = np.cos(th), np.sin(th)
        u, v = pts @ [c, s], pts @ [-s, c]
        hu, hv = max(np.ptp(u) / 2, K.MIN_AXIS), max(np.ptp(v) / 2, K.MIN_AXIS)
        du, dv = u - (u.min() + u.max()) / 2, v - (v.min() + v.max()) / 2
        for r in ratios:
            au, bv = hu / np.sqrt(r), hv * np.sqrt(r)
            for e in eps_grid:
                sc = _lp_gauge(du / au, dv / bv, e).max()
                if sc > 0:
                    best = min(best, _area(sc * au, sc * bv, e))
    for sq in starts:
        g = sq.gauge(pts).max()
        best = min(best, _area(sq.a * g, sq.b * g, sq.eps))
    return best


def test_every_point_is_inside_its_enclosing_superellipse():
    sets = _point_sets(0)
    # One point: the smallest candidate rectangle's superellipse, as it is.
    one = enclose(sets[0])
    assert max(one.a, one.b) < 2 * K.MIN_AXIS and one.center == tuple(sets[0][0])
    for coarse in (False, True):
        for s, e in zip(sets, enclose_batch(sets, coarse=coarse), strict=True):
            assert np.all(e.inside_outside(s) <= F_TOL)
            assert e.a > 0 and e.b > 0 and 0 < e.eps <= 2


def test_starts_are_candidates_and_the_result_contains_the_set():
    rng = np.random.default_rng(1)
    for _ in range(20):
        sq = Superellipse(
            *rng.uniform(0.01, 0.05, 2),
            rng.uniform(0.1, 1.9),
            tuple(rng.uniform(-0.1, 0.1, 2)),
            rng.uniform(-3, 3),
        )
        pts = sq.sample_boundary(150) + rng.normal(0, 3e-4, (150, 2))
        e = enclose(pts, [sq])
        assert np.all(e.inside_outside(pts) <= F_TOL)
        assert e.area() <= _reference_area(pts, [sq]) * (1 + 1e-7)
        assert e.area() < 1.25 * sq.area()
    # A diamond's own shape beats every rectangle candidate (eps <= 1): the start wins.
    dia = Superellipse(0.04, 0.02, 2.0, (0.3, -0.1), 0.4)
    e = enclose(dia.sample_boundary(400), [dia])
    assert e.eps == 2.0 and e.center == dia.center and e.theta == dia.theta
    assert abs(e.a / dia.a - 1) < 1e-6 and abs(e.b / dia.b - 1) < 1e-6


@pytest.mark.parametrize("coarse", [False, True])
def test_the_result_is_the_smallest_candidate_of_a_full_grid_search(coarse):
    """Pruned search on the hull against every candidate scored on every point."""
    # Not one point, nor coincident points: their smallest shape is a point.
    for pts in _point_sets(2, 24)[2:]:
        got = enclose_batch([pts], coarse=coarse)[0].area()
        want = _reference_area(pts, coarse=coarse)
        # Equal to round-off (the result's axes carry 1e-9 of slack).
        assert abs(got / want - 1) < 1e-7, (got, want)


def test_smallest_rectangle_angle_against_all_pairs_of_points():
    rng = np.random.default_rng(3)
    for _ in range(30):
        pts = rng.normal(0, 1, (int(rng.integers(3, 60)), 2)) * rng.uniform(0.01, 0.05, 2)
        h = hull_points(pts)
        th = K.rect_angle(h)
        assert 0 <= th < 0.5 * np.pi
        c, s = np.cos(th), np.sin(th)
        area = np.ptp(pts @ [c, s]) * np.ptp(pts @ [-s, c])
        assert area <= _min_rect_angle_bruteforce(pts)[0] * (1 + 1e-12)


def test_hull_against_qhull():
    for pts in _point_sets(4):
        h = hull_points(pts)
        # Its vertices are input points, counter-clockwise, without repeats.
        assert all(np.any(np.all(pts == v, axis=1)) for v in h)
        assert len(np.unique(h, axis=0)) == len(h)
        if len(h) >= 3:
            e = np.roll(h, -1, axis=0) - h
            assert np.all(e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1) > 0)
            # Every point on the inner side of every edge, to the stated collinearity
            # tolerance (HULL_TOL of the set's size) and round-off.
            cross = e[None, :, 0] * (pts[:, None, 1] - h[None, :, 1]) - e[None, :, 1] * (
                pts[:, None, 0] - h[None, :, 0]
            )
            dist = cross / np.linalg.norm(e, axis=1)[None]
            size = np.ptp(pts, axis=0).max()
            assert dist.min() >= -(K.HULL_TOL * size + 1e-15)
            x, y = h[:, 0], h[:, 1]
            area = 0.5 * (x @ np.roll(y, -1) - y @ np.roll(x, -1))
            assert abs(area - ConvexHull(pts).volume) <= 1e-12 * max(area, 1e-12)
    assert hull_points(np.repeat([[1.0, 2.0]], 4, axis=0)).tolist() == [[1.0, 2.0]]
    assert len(hull_points(np.c_[np.arange(5.0), 2 * np.arange(5.0)])) == 2
    # Collinear vertices rotated (round-off off the line): the vertex count does not change.
    sq = np.array([[0, 0], [0.5, 0], [1, 0], [1, 1], [0.5, 1], [0, 1]]) * 0.07
    for th in np.linspace(0, 3, 31):
        c, s = np.cos(th), np.sin(th)
        assert len(hull_points(sq @ np.array([[c, -s], [s, c]]) + 0.3)) == 4
    assert hull_points(np.zeros((0, 2))).shape == (0, 2)


def test_growth_is_the_hull_of_the_grown_point_cloud():
    """The Minkowski merge against the hull of every vertex plus every polygon vertex."""
    rng = np.random.default_rng(5)
    for pts in _point_sets(6):
        h = hull_points(pts)
        d = rng.normal(size=2)
        d /= np.linalg.norm(d)
        ext = float(rng.choice([0.0, rng.uniform(0, 0.03)]))
        delta = float(rng.uniform(0, 0.004))
        g = K._grow(h, d[0], d[1], ext, delta, _POLY)
        far = h[(h - h.mean(axis=0)) @ d > 0]
        base = np.concatenate([h, far + ext * d]) if ext > 0 else h
        cloud = (base[:, None, :] + delta * _POLY[None]).reshape(-1, 2)
        ref = hull_points(cloud)
        if len(ref) < 3:
            continue
        e = np.roll(g, -1, axis=0) - g
        n = np.c_[e[:, 1], -e[:, 0]] / np.linalg.norm(e, axis=1)[:, None]
        out = np.einsum("pek,ek->pe", cloud[:, None] - g[None], n).max(1)
        assert out.max() <= 1e-14  # every cloud point inside the merged polygon (m)

        def area(p):
            return 0.5 * abs(p[:, 0] @ np.roll(p[:, 1], -1) - p[:, 1] @ np.roll(p[:, 0], -1))

        assert abs(area(g) - area(ref)) <= 1e-9 * area(ref)


def test_results_depend_on_the_point_set_only():
    """Same set in another order, or twice: the same numbers (deterministic, canonical hull)."""
    rng = np.random.default_rng(7)
    sets = _point_sets(8, 12)
    a = enclose_batch(sets)
    b = enclose_batch([s[rng.permutation(len(s))] for s in sets])
    c = enclose_batch(sets)
    assert a == b == c


def test_obstacle_parts_contain_every_point_grown_and_extended():
    """object_obstacles: every point, moved by up to delta in any direction, is inside the
    union of its parts; and for an object kept whole, its far-side hull vertices moved by ext
    along the far direction too (a split part is extended on its own far side only)."""
    rng = np.random.default_rng(9)
    objs, areas = [], []
    for pts in _point_sets(10, 16)[4:]:
        d = rng.normal(size=2)
        d /= np.linalg.norm(d)
        ext = float(rng.choice([0.0, 0.01]))
        objs.append({"uv": pts, "dir": d, "ext": ext, "delta": 0.002, "start": None})
        areas.append(0.5 * ConvexHull(pts).volume)  # small: invites splits
    parts = object_obstacles(objs, areas)
    circle = np.c_[np.cos(np.linspace(0, 2 * np.pi, 16)), np.sin(np.linspace(0, 2 * np.pi, 16))]
    n_split = 0
    for o, ps in zip(objs, parts, strict=True):
        assert 1 <= len(ps) <= 4
        n_split += len(ps) > 1
        moved = [o["uv"]]
        h = hull_points(o["uv"])
        if o["ext"] > 0 and len(ps) == 1:
            moved.append(h[(h - h.mean(axis=0)) @ o["dir"] > 0] + o["ext"] * o["dir"])
        grown = (np.concatenate(moved)[:, None] + o["delta"] * circle[None]).reshape(-1, 2)
        inside = np.zeros(len(grown), bool)
        for s in ps:
            inside |= s.inside_outside(grown) <= F_TOL
        assert inside.all()
    assert n_split > 0  # the split path ran


def test_bad_input_is_refused():
    with pytest.raises(ValidationError, match=r"point_sets\[0\]"):
        enclose_batch([np.zeros((0, 2))])
    with pytest.raises(ValidationError, match=r"point_sets\[1\]"):
        enclose_batch([np.zeros((3, 2)), np.array([[0.0, np.nan]])])
    with pytest.raises(ValidationError):
        enclose_batch([np.zeros((3, 3))])
    with pytest.raises(ValidationError, match="starts"):
        enclose_batch([np.zeros((3, 2))], starts=[[], []])
    with pytest.raises(ValidationError, match=r"starts\[0\]"):
        enclose_batch([np.zeros((3, 2))], starts=[[(0.1, 0.1, 1.0)]])
    with pytest.raises(ValidationError, match="n_angles"):
        enclose(np.zeros((3, 2)), n_angles=0)
    with pytest.raises(ValidationError):
        hull_points([[0.0, np.inf]])
    assert enclose_batch([]) == []


def test_warm_up_readies_the_enclose_kernels():
    """The first frame of a process must not compile them: after warm_up (a fresh process:
    here other tests have loaded them), each entry point has its one signature, and a frame
    and the episode's calls add none."""
    check = """
from retrieval.geometry import _enclose_kernels as k
from perception._warmup import warm_up

entry = [k.enclose_sets, k.convex_hull]
assert not any(f.signatures for f in entry)
warm_up()
assert [len(f.signatures) for f in entry] == [1, 1], [f.signatures for f in entry]
import numpy as np
from retrieval.geometry._enclose import enclose, enclose_batch, hull_points
from retrieval.geometry import Superellipse
sq = Superellipse(0.02, 0.01, 0.5, (0.0, 0.0), 0.3)
enclose(sq.sample_boundary(64), [sq], n_angles=12)
enclose_batch([np.zeros((1, 2)), hull_points(sq.sample_boundary(9))], coarse=True)
assert [len(f.signatures) for f in entry] == [1, 1], [f.signatures for f in entry]
"""
    out = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]


def test_obstacles_refuse_bad_points():
    obj = {"uv": np.array([[0.0, np.nan]]), "dir": np.array([1.0, 0.0]), "ext": 0.0}
    with pytest.raises(ValidationError, match="uv"):
        object_obstacles([dict(obj, delta=0.002, start=None)], [1e-4])
    obj["uv"] = np.zeros((3, 2))
    with pytest.raises(ValidationError, match="delta"):
        object_obstacles([dict(obj, delta=-1.0, start=None)], [1e-4])
