"""Certified infeasibility (``retrieval.planning._certificate``) against independent oracles.

Nothing here reuses the module's decision code. The 2D oracle is shapely: each obstacle is a
polygon through its own boundary samples (inscribed in the convex obstacle), buffered by
``r (1 - 1e-9)`` (still inside the true grown obstacle), united and cut out of the shrunk box;
that region contains the true free set, so start and goal in different pieces of it proves the
certificate's claim. The 3D oracle is a voxel flood (26-connectivity) over a cKDTree of dense
surface samples: a voxel is blocked only when a sample (a point of the obstacle) lies within
``r - hd`` of its centre or the centre is inside (the test's own implicit function); a voxel is
certainly free when the distance to the samples minus the sampling bound exceeds ``r + hd``.
The inscribed radius is checked against a brute-force minimum of the radial function. One
white-box test checks the leaf adjacency (the soundness argument's base) by brute force.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

shapely = pytest.importorskip("shapely")
from shapely.geometry import Point, Polygon, box  # noqa: E402
from shapely.ops import unary_union  # noqa: E402

from retrieval.errors import ValidationError  # noqa: E402
from retrieval.geometry import Superellipse, Superquadric  # noqa: E402
from retrieval.planning import builtin_scenario  # noqa: E402
from retrieval.planning._certificate import (  # noqa: E402
    InfeasibilityCertificate,
    infeasibility_certificate,
    inscribed_radius,
)
from retrieval.scenario import Scenario  # noqa: E402

ROBOT = Superellipse(0.035, 0.010, 1.0)  # inscribed radius 10 mm
LO, HI = (0.0, 0.0), (0.5, 0.4)


# -- the test's own geometry (no library distance, gauge or support code) ------------------------
def _rot2(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s], [s, c]])


def _quat_matrix(q):
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _gauge2(s, eps):
    """|s1|^(2/eps) + |s2|^(2/eps) to the power eps/2, max-scaled (normalized local coords)."""
    m = np.max(np.abs(s), axis=1, keepdims=True)
    p = 2.0 / eps
    return m[:, 0] * np.sum((np.abs(s) / m) ** p, axis=1) ** (1 / p)


def _gauge3(s, e1, e2):
    """The superquadric's nested gauge ((|x|^p2 + |y|^p2)^(p1/p2) + |z|^p1)^(1/p1)."""
    p1, p2 = 2.0 / e1, 2.0 / e2
    mxy = np.max(np.abs(s[:, :2]), axis=1)
    r = mxy * np.sum((np.abs(s[:, :2]) / mxy[:, None]) ** p2, axis=1) ** (1 / p2)
    m = np.maximum(r, np.abs(s[:, 2]))
    return m * ((r / m) ** p1 + (np.abs(s[:, 2]) / m) ** p1) ** (1 / p1)


def _boundary2(shape, n=1500):
    """Boundary points of a superellipse: a square's outline projected radially (any boundary
    points make an inscribed polygon; these are near-uniform for box-like and round shapes)."""
    t = np.linspace(-1, 1, n // 4, endpoint=False)
    one = np.ones_like(t)
    sq = np.concatenate(
        [np.c_[one, t], np.c_[-t, one], np.c_[-one, -t], np.c_[t, -one]]
    )  # counter-clockwise
    s = sq / _gauge2(sq, shape.eps)[:, None]
    return (s * [shape.a, shape.b]) @ _rot2(shape.theta).T + np.array(shape.center)


def _surface3(shape, spacing=0.02):
    """Surface points of a superquadric (a cube's surface grid projected radially, about
    ``spacing`` apart) and the sampling bound: the largest distance between grid neighbours
    (x 1.5)."""
    k = int(np.clip(np.ceil(2 * max(shape.semi_axes) / spacing), 40, 250))
    t = np.linspace(-1, 1, k)
    U, V = np.meshgrid(t, t, indexing="ij")
    faces, spans = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            g = np.zeros((k, k, 3))
            rest = [i for i in range(3) if i != axis]
            g[..., axis] = sign
            g[..., rest[0]] = U
            g[..., rest[1]] = V
            s = g / _gauge3(g.reshape(-1, 3), shape.eps1, shape.eps2).reshape(k, k, 1)
            x = (s * shape.semi_axes) @ _quat_matrix(shape.quaternion).T + shape.center
            faces.append(x.reshape(-1, 3))
            spans.append(np.linalg.norm(np.diff(x, axis=0), axis=-1).max())
            spans.append(np.linalg.norm(np.diff(x, axis=1), axis=-1).max())
    return np.vstack(faces), 1.5 * max(spans)


def _inside3(shape, pts):
    R = _quat_matrix(shape.quaternion)
    s = ((pts - shape.center) @ R) / shape.semi_axes
    return _gauge3(s, shape.eps1, shape.eps2) <= 1.0


def _brute_inscribed(shape, n=400_000):
    """min over dense directions of the radial function 1 / gauge(u / a) (>= the true value)."""
    if shape.dim == 2:
        phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
        u = np.c_[np.cos(phi), np.sin(phi)]
        return float(np.min(1.0 / _gauge2(u / [shape.a, shape.b], shape.eps)))
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    rr = np.sqrt(1 - z * z)
    ph = np.pi * (1 + 5**0.5) * i
    u = np.c_[rr * np.cos(ph), rr * np.sin(ph), z]
    return float(np.min(1.0 / _gauge3(u / shape.semi_axes, shape.eps1, shape.eps2)))


# -- oracles -----------------------------------------------------------------------------------
def _free_region_2d(scn, r):
    lo, hi = scn.lower + r, scn.upper - r
    grown = [Polygon(_boundary2(o)).buffer(r * (1 - 1e-9), quad_segs=64) for o in scn.obstacles]
    return box(lo[0], lo[1], hi[0], hi[1]).difference(unary_union(grown))


def _oracle_separated_2d(scn, r):
    """True when start and goal lie in different pieces of a superset of the free set."""
    free = _free_region_2d(scn, r)
    pieces = list(getattr(free, "geoms", [free]))
    s, g = Point(scn.start_position), Point(scn.goal_position)
    ps = [i for i, p in enumerate(pieces) if p.covers(s)]
    pg = [i for i, p in enumerate(pieces) if p.covers(g)]
    assert ps and pg, "start/goal must be clear for the oracle"
    return ps[0] != pg[0]


def _voxel_oracle_3d(scn, r, v):
    """(separated, connected): start/goal in different components of the not-certainly-
    blocked voxels, in one component of the certainly-free voxels (26-connectivity)."""
    lo, hi = scn.lower + r, scn.upper - r
    n = np.ceil((hi - lo) / v).astype(int)
    h = (hi - lo) / n
    hd = 0.5 * np.linalg.norm(h)
    assert hd <= r  # a voxel whose centre is inside an obstacle is then within r of it
    axes = [lo[k] + (np.arange(n[k]) + 0.5) * h[k] for k in range(3)]
    C = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    dmin = np.full(len(C), np.inf)
    inside = np.zeros(len(C), bool)
    bound = 0.0
    for o in scn.obstacles:
        pts, delta = _surface3(o)
        bound = max(bound, delta)
        reach = r + hd + delta + 1e-9
        near = np.all((C >= pts.min(0) - reach) & (C <= pts.max(0) + reach), axis=1)
        dd, _ = cKDTree(pts).query(C[near], distance_upper_bound=reach)
        dmin[near] = np.minimum(dmin[near], dd)
        inside[near] |= _inside3(o, C[near])
    blocked = inside | (dmin + hd <= r * (1 - 1e-9))
    free = ~inside & (dmin - bound - hd > r)
    full = np.ones((3, 3, 3), bool)
    sep_lab, _ = ndimage.label(~blocked.reshape(n), structure=full)
    con_lab, _ = ndimage.label(free.reshape(n), structure=full)

    def cell(p):
        return tuple(np.clip(np.floor((p - lo) / h).astype(int), 0, n - 1))

    s, g = cell(scn.start_position), cell(scn.goal_position)
    separated = sep_lab[s] != sep_lab[g] and sep_lab[s] > 0 and sep_lab[g] > 0
    connected = con_lab[s] > 0 and con_lab[s] == con_lab[g]
    return bool(separated), bool(connected)


# -- scene builders ------------------------------------------------------------------------------
def _bar(x0, x1, y0, y1, eps=0.1, theta=0.0):
    return Superellipse(
        0.5 * (x1 - x0), 0.5 * (y1 - y0), eps, (0.5 * (x0 + x1), 0.5 * (y0 + y1)), theta
    )


def _scene2(obstacles, start, goal, robot=ROBOT, lo=LO, hi=HI):
    return Scenario("t", 2, lo, hi, robot, tuple(start) + (0.0,), tuple(goal), tuple(obstacles))


def _two_bars(gap, x=0.2, y_gap=0.2):
    """A wall across the box at ``x``: two bars (past the walls) leaving one gap at ``y_gap``."""
    return (
        _bar(x - 0.015, x + 0.015, -0.05, y_gap - gap / 2),
        _bar(x - 0.015, x + 0.015, y_gap + gap / 2, 0.45),
    )


def _check_certificate(scn, cert):
    """Every claim of a certificate, confirmed independently."""
    assert isinstance(cert, InfeasibilityCertificate)
    assert cert.radius <= _brute_inscribed(scn.robot) * (1 + 1e-12)
    if scn.dim == 2:
        assert _oracle_separated_2d(scn, cert.radius)
    json.dumps(cert.to_dict())
    assert "\n" not in cert.message and cert.message


# -- inscribed radius ----------------------------------------------------------------------------
@pytest.mark.parametrize("eps", [0.1, 0.5, 1.0, 1.2, 1.5, 1.75, 1.9, 1.99])
@pytest.mark.parametrize("ab", [(0.035, 0.01), (1.0, 1.0), (0.3, 0.5), (2.0, 0.1)])
def test_inscribed_radius_2d_against_brute_force(eps, ab):
    shape = Superellipse(ab[0], ab[1], eps, (0.3, -0.2), 0.7)
    r = inscribed_radius(shape)
    brute = _brute_inscribed(shape)
    assert r <= brute * (1 + 1e-12)  # the brute force itself carries round-off
    assert r >= brute * (1 - 1e-3)
    if eps <= 1.0:
        assert r == min(ab)
    else:
        assert r < min(ab) or np.isclose(r, min(ab), rtol=1e-9)


@pytest.mark.parametrize(
    "axes,e1,e2",
    [
        ((0.6, 0.6, 0.2), 1.0, 1.0),
        ((0.3, 0.2, 0.25), 0.3, 0.8),
        ((0.5, 0.3, 0.4), 1.9, 1.9),
        ((0.5, 0.2, 0.4), 0.5, 1.8),
        ((0.2, 0.6, 0.5), 1.7, 0.4),
    ],
)
def test_inscribed_radius_3d_against_brute_force(axes, e1, e2):
    shape = Superquadric(axes, e1, e2, (1.0, 2.0, 3.0), (0.2, -0.1, 0.4, 0.9))
    r = inscribed_radius(shape)
    brute = _brute_inscribed(shape)
    assert r <= brute * (1 + 1e-12)  # the brute force itself carries round-off
    assert r >= brute * (1 - 1e-3)
    if e1 <= 1 and e2 <= 1:
        assert r == min(axes)


def test_inscribed_radius_of_the_diamond():
    try:
        diamond = Superellipse(0.03, 0.01, 2.0)
    except ValidationError:
        pytest.skip("the geometry does not accept eps = 2 yet")
    expect = 0.03 * 0.01 / np.hypot(0.03, 0.01)
    r = inscribed_radius(diamond)
    assert r <= expect
    assert r == pytest.approx(expect, rel=1e-12)


def test_inscribed_radius_rejects_non_shapes():
    with pytest.raises(ValidationError):
        inscribed_radius("robot")


# -- 2D scenes -----------------------------------------------------------------------------------
def test_two_bars_with_a_gap_narrower_than_the_disk_are_certified():
    scn = _scene2(_two_bars(0.015), (0.08, 0.15), (0.42, 0.2))
    cert = infeasibility_certificate(scn)
    _check_certificate(scn, cert)
    assert cert.obstacles == (0, 1)
    assert cert.side == "start"
    assert set(cert.walls) == {"x-", "y-", "y+"}
    assert cert.radius == 0.01
    assert cert.gaps[0][:2] == ("obstacle 0", "obstacle 1")
    assert cert.gaps[0][2] == pytest.approx(0.015, abs=1e-6)
    assert "15.0 mm" in cert.message and "20.0 mm" in cert.message
    d = cert.to_dict()
    assert d["obstacles"] == [0, 1] and d["side"] == "start" and d["radius"] == 0.01


def test_a_gap_wider_than_the_minor_axis_is_not_certified():
    # 30 mm: wider than the robot's 20 mm minor axis, narrower than its 70 mm major axis; the
    # robot may pass by turning, so no proof may exist.
    scn = _scene2(_two_bars(0.030), (0.08, 0.15), (0.42, 0.2))
    assert infeasibility_certificate(scn) is None


def test_diamond_like_robot_uses_its_smaller_inscribed_radius():
    robot = Superellipse(0.035, 0.02, 1.9)
    r = inscribed_radius(robot)
    assert 2 * r < 0.0375 < 0.04  # the gap lies between 2 r_in and the minor axis
    free = _scene2(_two_bars(0.0375), (0.08, 0.15), (0.42, 0.2), robot=robot)
    assert infeasibility_certificate(free) is None
    narrow = _scene2(_two_bars(0.034), (0.08, 0.15), (0.42, 0.2), robot=robot)
    cert = infeasibility_certificate(narrow)
    _check_certificate(narrow, cert)
    assert cert.obstacles == (0, 1)
    assert cert.radius == pytest.approx(r)


def _ring(n=8, R=0.08, centre=(0.25, 0.2), half=0.035, open_one=False):
    out = []
    for k in range(n):
        a = 2 * np.pi * k / n
        c = (centre[0] + R * np.cos(a), centre[1] + R * np.sin(a))
        out.append(Superellipse(0.008, half, 0.3, c, a))
    if open_one:  # member 0 moved far away: a 60 mm opening (indices unchanged)
        out[0] = Superellipse(0.008, 0.01, 0.3, (0.1, 0.36), 0.0)
    return out


def test_a_closed_ring_around_the_start_is_certified_and_names_its_members():
    ring = _ring()
    outside = Superellipse(0.02, 0.01, 0.7, (0.42, 0.08), 0.4)  # index 8: elsewhere
    island = Superellipse(0.008, 0.008, 1.0, (0.22, 0.2))  # index 9: inside the ring
    scn = _scene2([*ring, outside, island], (0.27, 0.2), (0.45, 0.35))
    cert = infeasibility_certificate(scn)
    _check_certificate(scn, cert)
    assert cert.side == "start"
    assert cert.obstacles == tuple(range(8))
    assert cert.walls == ()


def test_the_ring_opened_wide_is_not_certified():
    scn = _scene2(_ring(open_one=True), (0.27, 0.2), (0.45, 0.35))
    assert infeasibility_certificate(scn) is None


def test_a_gap_to_the_wall_narrower_than_the_disk_names_the_wall():
    bar = _bar(0.185, 0.215, -0.05, 0.385)  # 15 mm below the top wall
    scn = _scene2([bar], (0.08, 0.2), (0.42, 0.2))
    cert = infeasibility_certificate(scn)
    _check_certificate(scn, cert)
    assert cert.obstacles == (0,)
    assert "y+" in cert.walls
    assert ("obstacle 0", "wall y+") == cert.gaps[0][:2]
    assert cert.gaps[0][2] == pytest.approx(0.015, abs=1e-6)
    wide = _scene2([_bar(0.185, 0.215, -0.05, 0.37)], (0.08, 0.2), (0.42, 0.2))
    assert infeasibility_certificate(wide) is None


@pytest.mark.parametrize("factor", [0.7, 1.15])
def test_a_diagonal_squeeze_between_corners(factor):
    # Two boxes meet corner to corner; the only passage runs diagonally between the corners,
    # the squeeze that face connectivity would wrongly call blocked.
    w = factor * 0.02  # corner to corner (the near-box corners round off < 2 mm more)
    s = w / np.sqrt(2)
    a = _bar(0.15, 0.25, -0.05, 0.2, eps=0.02)
    b = _bar(0.25 + s, 0.35 + s, 0.2 + s, 0.45, eps=0.02)
    scn = _scene2([a, b], (0.08, 0.3), (0.42, 0.1))
    cert = infeasibility_certificate(scn)
    if factor > 1:
        assert cert is None
    else:
        _check_certificate(scn, cert)


def test_start_or_goal_in_collision_is_not_a_narrow_passage():
    scn = _scene2(_two_bars(0.015), (0.19, 0.1), (0.42, 0.2))  # start on the bar
    assert infeasibility_certificate(scn) is None
    near = _scene2(_two_bars(0.015), (0.2 - 0.015 - 0.009, 0.1), (0.42, 0.2))  # disk touches
    assert infeasibility_certificate(near) is None


def test_no_obstacles_or_budgets_give_none_not_errors():
    assert infeasibility_certificate(_scene2([], (0.1, 0.1), (0.4, 0.3))) is None
    scn = _scene2(_two_bars(0.019), (0.08, 0.15), (0.42, 0.2))
    assert infeasibility_certificate(scn, max_cells=10) is None
    cert = infeasibility_certificate(scn, time_limit=1e-9)
    assert cert is None or isinstance(cert, InfeasibilityCertificate)


def test_builtin_scenes():
    scn = builtin_scenario("blocked-gap-2d")
    cert = infeasibility_certificate(scn)
    _check_certificate(scn, cert)
    assert cert.obstacles == (0, 1)
    for name in ("paper-narrow-2d", "t-block-2d", "maze-2d", "u-block-2d"):
        assert infeasibility_certificate(builtin_scenario(name)) is None, name


def test_bad_arguments():
    scn = _scene2(_two_bars(0.015), (0.08, 0.15), (0.42, 0.2))
    for kw in ({"max_cells": 0}, {"max_cells": 1.5}, {"max_cells": True}):
        with pytest.raises(ValidationError) as e:
            infeasibility_certificate(scn, **kw)
        assert e.value.field == "max_cells"
    for t in (0, -1.0, float("nan"), "soon"):
        with pytest.raises(ValidationError) as e:
            infeasibility_certificate(scn, time_limit=t)
        assert e.value.field == "time_limit"
    with pytest.raises(ValidationError):
        infeasibility_certificate({"dim": 2})


# -- random 2D scenes: every certificate confirmed by the oracle --------------------------------
def _random_scene(rng):
    a = rng.uniform(0.012, 0.04)
    robot = Superellipse(a, rng.uniform(0.006, a), rng.uniform(0.2, 1.95))
    r = inscribed_radius(robot)
    # A wall of random obstacles across the box with gaps about the disk's diameter ...
    x = rng.uniform(0.2, 0.3)
    cuts = np.sort(rng.uniform(0.05, 0.35, rng.integers(1, 4)))
    gaps = 2 * r * rng.uniform(0.6, 1.4, len(cuts))
    edges = [-0.05]
    for c, g in zip(cuts, gaps, strict=True):
        edges += [c - g / 2, c + g / 2]
    edges.append(0.45)
    obs = []
    for y0, y1 in zip(edges[::2], edges[1::2], strict=True):
        if y1 - y0 > 1e-3:
            eps = rng.uniform(0.05, 0.5)
            obs.append(
                _bar(x - rng.uniform(0.005, 0.02), x + rng.uniform(0.005, 0.02), y0, y1, eps)
            )
    # ... plus clutter.
    for _ in range(rng.integers(3, 10)):
        c = (rng.uniform(0.0, 0.5), rng.uniform(0.0, 0.4))
        obs.append(
            Superellipse(
                rng.uniform(0.005, 0.04),
                rng.uniform(0.005, 0.04),
                rng.uniform(0.1, 1.9),
                c,
                rng.uniform(0, np.pi),
            )
        )
    grown = unary_union([Polygon(_boundary2(o, 400)).buffer(1.2 * r) for o in obs])
    pts = []
    for xr in ((0.03, x - 0.05), (x + 0.05, 0.47)):
        for _ in range(200):
            p = (rng.uniform(*xr), rng.uniform(0.03, 0.37))
            if not grown.covers(Point(p)):
                pts.append(p)
                break
        else:
            return None
    return _scene2(obs, pts[0], pts[1], robot=robot)


def test_random_scenes_every_certificate_is_confirmed_by_the_oracle():
    rng = np.random.default_rng(20260)
    issued = tried = 0
    while tried < 30:
        scn = _random_scene(rng)
        if scn is None:
            continue
        tried += 1
        cert = infeasibility_certificate(scn, max_cells=200_000)
        if cert is not None:
            issued += 1
            _check_certificate(scn, cert)
    assert issued >= 5  # the test must exercise certificates, not only None


# -- 3D ------------------------------------------------------------------------------------------
DRONE = Superquadric((0.6, 0.6, 0.2), 1.0, 1.0)  # inscribed radius 0.2 m


def _plate(slits, x=2.0, size=4.0):
    """A plate of 3 x 3 box tiles across x = 2 m, separated by slits (y and z widths)."""
    tiles = []
    cuts = (1.3, 2.7)
    edges = []
    for gy in (slits[:2], slits[2:]):
        e = [-0.5]
        for c, g in zip(cuts, gy, strict=True):
            e += [c - g / 2, c + g / 2]
        e.append(size + 0.5)
        edges.append(list(zip(e[::2], e[1::2], strict=True)))
    for y0, y1 in edges[0]:
        for z0, z1 in edges[1]:
            tiles.append(
                Superquadric(
                    (0.2, 0.5 * (y1 - y0), 0.5 * (z1 - z0)),
                    0.1,
                    0.1,
                    (x, 0.5 * (y0 + y1), 0.5 * (z0 + z1)),
                )
            )
    return tiles


def _scene3(obstacles):
    return Scenario(
        "plate",
        3,
        (0.0, 0.0, 0.0),
        (4.0, 4.0, 4.0),
        DRONE,
        (0.8, 2.0, 2.0, 0.0, 0.0, 0.0, 1.0),
        (3.2, 2.0, 2.0),
        tuple(obstacles),
    )


def test_3d_plate_with_slits_narrower_than_the_ball_is_certified():
    scn = _scene3(_plate((0.16, 0.16, 0.16, 0.16)))
    cert = infeasibility_certificate(scn)
    assert cert is not None
    assert cert.radius == 0.2
    assert cert.obstacles == tuple(range(9))
    separated, connected = _voxel_oracle_3d(scn, cert.radius, 0.08)
    assert separated and not connected
    json.dumps(cert.to_dict())


def test_3d_plate_with_one_wide_slit_is_not_certified():
    scn = _scene3(_plate((0.8, 0.16, 0.16, 0.16)))
    _, connected = _voxel_oracle_3d(scn, 0.2, 0.08)
    assert connected  # the oracle sees the ball pass through the wide slit
    assert infeasibility_certificate(scn) is None


def test_3d_builtin_blocked_pillars_is_certified():
    scn = builtin_scenario("blocked-pillars-3d")
    cert = infeasibility_certificate(scn)
    assert cert is not None and cert.obstacles == (0, 1, 2, 3)
    assert infeasibility_certificate(builtin_scenario("trap-3d")) is None


def test_diamond_robot_and_diamond_obstacles():
    try:
        robot = Superellipse(0.03, 0.012, 2.0)
    except ValidationError:
        pytest.skip("the geometry does not accept eps = 2 yet")
    r = inscribed_radius(robot)
    for factor, certified in ((1.6, True), (2.4, False)):
        gap = factor * r  # between the tips of a column of diamonds across the box
        ys = np.arange(-0.02, 0.45, 0.08 + gap)
        obs = [Superellipse(0.03, 0.04, 2.0, (0.25, y + 0.04), 0.0) for y in ys]
        scn = _scene2(obs, (0.08, 0.2), (0.42, 0.2), robot=robot)
        cert = infeasibility_certificate(scn)
        assert (cert is not None) == certified
        if certified:
            _check_certificate(scn, cert)


# -- white box: the leaf adjacency the soundness argument rests on ------------------------------
def _box3(x0, x1, y0, y1, z0, z1):
    h = (0.5 * (x1 - x0), 0.5 * (y1 - y0), 0.5 * (z1 - z0))
    return Superquadric(h, 0.1, 0.1, (0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (z0 + z1)))


@pytest.mark.parametrize("dim", [2, 3])
def test_leaf_adjacency_is_exactly_closed_cell_intersection(dim):
    from retrieval.planning._certificate import _Search

    # A slot of exactly the ball's width: refinement goes deep and never settles.
    if dim == 2:
        scn = _scene2(_two_bars(0.02 + 1e-7), (0.08, 0.15), (0.42, 0.2))
        search = _Search(scn, 0.01, 20_000, None)
    else:
        slot = (_box3(0.4, 0.6, -0.2, 0.5, -0.2, 1.2), _box3(0.4, 0.6, 0.7 + 1e-6, 1.4, -0.2, 1.2))
        scn = Scenario(
            "slot",
            3,
            (0, 0, 0),
            (1, 1.2, 1),
            DRONE,
            (0.15, 0.6, 0.5, 0, 0, 0, 1),
            (0.85, 0.6, 0.5),
            slot,
        )
        search = _Search(scn, 0.1, 6_000, None)
    assert search.run(scn.start_position, scn.goal_position) is None
    lf = search.leaves()
    L, lv, idx = lf["L"], lf["lv"], lf["idx"]
    n = len(lv)
    assert L >= (3 if dim == 2 else 2)
    # The leaves tile the root grid exactly ...
    assert np.isclose(np.sum(0.5 ** (dim * lv)), np.prod(search.n0))
    # ... and the lookups find exactly the pairs of intersecting closed cells (corners too).
    a, b = search.adjacent(lf, np.arange(n))
    got = np.zeros((n, n), bool)
    got[a, b] = True
    got |= got.T
    lo = idx << (L - lv)[:, None]
    hi = (idx + 1) << (L - lv)[:, None]
    for s0 in range(0, n, 500):  # brute force, in row blocks
        sl = slice(s0, s0 + 500)
        ref = np.all((lo[sl, None] <= hi[None]) & (lo[None] <= hi[sl, None]), axis=2)
        ref[np.arange(ref.shape[0]), np.arange(s0, s0 + ref.shape[0])] = False
        assert np.array_equal(got[sl], ref)


def test_random_3d_walls_against_the_voxel_oracle():
    # Two tilted plates across a 3 m box leave a slit clearly narrower (certified, and the
    # oracle must confirm it) or clearly wider (never certified, the oracle sees the ball pass)
    # than the ball; random clutter elsewhere.
    rng = np.random.default_rng(7)
    robot = Superquadric((0.9, 0.9, 0.3), 1.0, 1.0)  # inscribed radius 0.3
    r = 0.3
    for k in range(4):
        closed = k % 2 == 0
        g = 2 * r * (rng.uniform(0.3, 0.75) if closed else rng.uniform(1.3, 2.0))
        zc = rng.uniform(1.2, 1.8)
        tilt = rng.uniform(-0.15, 0.15)
        q = (0.0, np.sin(tilt / 2), 0.0, np.cos(tilt / 2))  # about y
        eps = rng.uniform(0.1, 0.5)
        lo_h, hi_h = 0.5 * (zc - g / 2 + 0.6), 0.5 * (3.6 - zc - g / 2)
        # The wall turns rigidly (by ``tilt`` about y) about the middle of the slit.
        obs = []
        for h, dz in ((lo_h, -(g / 2 + lo_h)), (hi_h, g / 2 + hi_h)):
            c = (1.5 + dz * np.sin(tilt), 1.5, zc + dz * np.cos(tilt))
            obs.append(Superquadric((0.15, 2.0, h), eps, eps, c, q))
        while len(obs) < 5:  # clutter, clear of the start and goal
            c = np.array([rng.choice([rng.uniform(0.3, 0.9), rng.uniform(2.1, 2.7)]), 0, 0])
            c[1:] = rng.uniform(0.3, 2.7, 2)
            if min(np.linalg.norm(c - (0.6, 1.5, 1.5)), np.linalg.norm(c - (2.4, 1.5, 1.5))) > 1.0:
                obs.append(Superquadric(tuple(rng.uniform(0.05, 0.2, 3)), 0.8, 0.8, tuple(c)))
        scn = Scenario(
            "w", 3, (0, 0, 0), (3, 3, 3), robot, (0.6, 1.5, 1.5, 0, 0, 0, 1), (2.4, 1.5, 1.5), obs
        )
        cert = infeasibility_certificate(scn)
        separated, connected = _voxel_oracle_3d(scn, r, 0.06)
        if closed:
            assert cert is not None and {0, 1} <= set(cert.obstacles)
            assert separated
        else:
            assert cert is None and connected
