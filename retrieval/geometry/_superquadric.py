"""Superellipses (2D) and superquadrics (3D) in general pose, as immutable values.

Conventions (paper, section II):

* 2D: ``F(x, y) = |x/a|^(2/eps) + |y/b|^(2/eps) - 1`` in the local frame.
* 3D: ``F = (|x/a1|^(2/e2) + |y/a2|^(2/e2))^(e2/e1) + |z/a3|^(2/e1) - 1``.

Everything here is computed through the *gauge* ``N`` (a nested lp-norm of ``x / a``, positively
homogeneous of degree one, ``N = 1`` on the boundary, ``F = N^(2/e1) - 1``). The gauge never
overflows, its dual norm is the closed-form support function used by the distance code, and its
gradient gives the normals. Supported exponents: ``0 < eps <= 2`` (the convex superquadrics;
``eps = 2`` is the diamond ``|x/a| + |y/b| <= 1``, in 3D the octahedron-like body, whose dual
exponent ``q = 2 / (2 - eps)`` is infinite: its support function is a max-norm, see
:func:`dual_exponent`); accuracy is tested on ``[0.05, 2]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np

from retrieval.errors import ValidationError
from retrieval.geometry._transform import quat_to_matrix, rot2

__all__ = [
    "Superellipse",
    "Superquadric",
    "sq_from_dict",
    "gauge_local",
    "support_local",
    "dual_exponent",
    "EPS_MIN",
    "EPS_MAX",
]

# Exponents in (EPS_MIN, EPS_MAX]: 0 is the (non-strictly convex) box limit, which the gauge
# cannot represent (p = 2 / eps infinite); 2 is the diamond, still convex and handled exactly.
EPS_MIN = 0.0
EPS_MAX = 2.0
# F saturates here instead of overflowing: exp(700) ~ 1e304 is still a finite float64.
_LOG_F_MAX = 700.0


def _lp_cols(cols, p):
    """Stable lp norm of the vectors whose coordinates are ``cols`` (``p`` broadcasting
    against them), max-scaled so that large ``p`` neither over- nor underflows.

    Written column by column: no reductions and keepdims broadcasts along an axis of length
    2 or 3, which dominated the cost of small-array calls.
    """
    if all(np.ndim(c) == 0 for c in cols):
        # numpy's 0-d arithmetic takes other code paths (last-bit differences): keep arrays.
        return _lp_cols([np.reshape(c, 1) for c in cols], np.reshape(p, 1))[0]
    a = [np.abs(c) for c in cols]
    m = a[0]
    for c in a[1:]:
        m = np.maximum(m, c)
    safe = np.where(m > 0, m, 1.0)
    s = (a[0] / safe) ** p
    for c in a[1:]:
        s = s + (c / safe) ** p
    return m * s ** (1.0 / p)


def gauge_local(t, eps):
    """Gauge of points in normalized local coordinates ``t = x / a``.

    Parameters
    ----------
    t : ndarray, shape (..., d)
        ``d = 2`` or ``3``.
    eps : ndarray, shape (..., 2)
        ``(eps1, eps2)``; in 2D only ``eps1`` is used.

    Returns
    -------
    N : ndarray, shape (...)
    """
    eps = np.asarray(eps, dtype=float)
    t = np.asarray(t)
    p1 = 2.0 / eps[..., 0]
    if t.shape[-1] == 2:
        return _lp_cols([t[..., 0], t[..., 1]], p1)
    p2 = 2.0 / eps[..., 1]
    r = _lp_cols([t[..., 0], t[..., 1]], p2)
    return _lp_cols([r, t[..., 2]], p1)


def dual_exponent(eps):
    """Dual exponent ``q = 2 / (2 - eps)`` of the support function, ``inf`` at ``eps = 2``.

    Parameters
    ----------
    eps : array-like, shape (...)

    Returns
    -------
    q : ndarray, shape (...)
        In ``(1, inf]``; ``inf`` (the max-norm) exactly where ``eps == 2``, without a
        division warning.
    """
    e = np.asarray(eps, dtype=float)
    with np.errstate(divide="ignore"):
        return 2.0 / (2.0 - e)


def _dual_cols(w, q, qm1, qinv, norm=False):
    """Maximizer over the unit lp ball (``p = q / (q - 1)``) of ``y . w`` for 2-row columns
    ``w`` (2, ...), with the dual norm (...) when ``norm``; ``qm1 = q - 1`` and ``qinv = 1 / q``
    are passed in (Python floats when shared by all columns: NumPy's scalar power has fast
    paths for squares and square roots that an exponent array does not).

    With ``t = |w| / max|w|`` and ``S = t0^q + t1^q`` (in ``[1, 2]``) the maximizer is
    ``sign(w) t^(q-1) S^(1/q - 1)``. This form, not the textbook ``(t / ||t||_q)^(q-1)``, is
    used because the latter raises a number within round-off of 1 to the power ``q - 1``: for
    ``eps`` near 2 (``q`` ~ 1e12) that amplifies one ulp into a visible error, and at
    ``q = inf`` (``eps = 2``: ``qm1 = inf``, ``qinv = 0``) it puts the maximizer of a tie
    outside the body (``(1, 1)`` instead of the edge midpoint). Here every power is of a number
    in ``[0, 1]`` or ``[1, 2]`` with a bounded exponent, so the result is accurate for every
    ``q`` and at ``q = inf`` is a vertex, or the midpoint of the maximal face on ties (both are
    maximizers).
    """
    a = np.abs(w)
    mx = np.maximum(a[0], a[1])
    t = a / np.where(mx > 0, mx, 1.0)
    tq = t**q
    S = tq[0] + tq[1]
    s = S**qinv
    # S^(1/q - 1) as s / S: one division instead of a second power (S = 0 only for w = 0).
    y = np.copysign(t**qm1 * (s / np.where(S > 0, S, 1.0)), w)
    if norm:
        return y, mx * s
    return y


def _dual(w, q):
    """:func:`_dual_cols` for columns ``w`` (2, ...) and exponents ``q`` (...): (y, norm)."""
    return _dual_cols(w, q, q - 1.0, 1.0 / q, norm=True)


def support_local(w, eps):
    """Support of the unit-gauge body in direction ``w`` (already scaled by the semi-axes).

    For a body ``{x : N(x / a) <= 1}`` the support function is ``h(u) = N*(a * u)`` with ``N*`` the
    dual nested norm (exponents ``q = 2 / (2 - eps)``, see :func:`dual_exponent`; ``q = inf``, the
    max-norm, at ``eps = 2``); call this with ``w = a * u``.

    Parameters
    ----------
    w : ndarray, shape (..., d)
    eps : ndarray, shape (..., 2)

    Returns
    -------
    h : ndarray, shape (...)
        Support value ``N*(w)``.
    y : ndarray, shape (..., d)
        Maximizer in normalized coordinates (multiply by ``a`` for the local support point).
    """
    eps = np.asarray(eps, dtype=float)
    w = np.asarray(w, dtype=float)
    q1 = dual_exponent(eps[..., 0])
    if w.shape[-1] == 2:
        y, h = _dual(np.stack(np.broadcast_arrays(w[..., 0], w[..., 1])), q1)
        return h, np.stack(np.broadcast_arrays(*y), -1)
    q2 = dual_exponent(eps[..., 1])
    (yx, yy), r = _dual(np.stack(np.broadcast_arrays(w[..., 0], w[..., 1])), q2)
    (yr, yz), h = _dual(np.stack(np.broadcast_arrays(r, w[..., 2])), q1)
    y = np.stack(np.broadcast_arrays(yx * yr, yy * yr, yz), -1)
    return h, y


def _gauge_gradient_local(t, eps):
    """Gradient of the gauge with respect to ``t``; shape (..., d).

    At ``eps = 2`` (p = 1) the exponent ``p - 1`` is 0 and the formula gives ``sign(t)``
    (``0 ** 0 == 1`` times ``sign(0) == 0``): the constant normal of a diamond's edge, and at a
    vertex one valid subgradient (the axis direction). No special case is needed.
    """
    eps = np.asarray(eps, dtype=float)
    t = np.asarray(t)
    if t.ndim == 1 and eps.ndim == 1:
        return _gauge_gradient_local(t[None], eps[None])[0]
    p1 = 2.0 / eps[..., 0]
    if t.shape[-1] == 2:
        cols = [t[..., 0], t[..., 1]]
        n = _lp_cols(cols, p1)
        safe = np.where(n > 0, n, 1.0)
        e = p1 - 1.0
        g = [np.sign(c) * (np.abs(c) / safe) ** e for c in cols]
        return np.stack(np.broadcast_arrays(*g), -1)
    p2 = 2.0 / eps[..., 1]
    tx, ty, tz = t[..., 0], t[..., 1], t[..., 2]
    r = _lp_cols([tx, ty], p2)
    n = _lp_cols([r, tz], p1)
    sn = np.where(n > 0, n, 1.0)
    sr = np.where(r > 0, r, 1.0)
    e1 = p1 - 1.0
    e2 = p2 - 1.0
    d_r = (r / sn) ** e1
    d_z = np.sign(tz) * (np.abs(tz) / sn) ** e1
    d_x = d_r * np.sign(tx) * (np.abs(tx) / sr) ** e2
    d_y = d_r * np.sign(ty) * (np.abs(ty) / sr) ** e2
    return np.stack(np.broadcast_arrays(d_x, d_y, d_z), -1)


def _check_points(points, dim, name="points"):
    pts = np.asarray(points, dtype=float)
    single = pts.ndim == 1
    pts = np.atleast_2d(pts)
    if pts.ndim != 2 or pts.shape[1] != dim:
        raise ValidationError(name, f"shape {np.shape(points)}", f"expected shape (n, {dim})")
    return pts, single


_REAL = (float, int, np.floating, np.integer)


def _is_real(v):
    """A real scalar that is not a boolean (``True`` is an ``int`` to Python, not a length)."""
    return isinstance(v, _REAL) and not isinstance(v, bool)


def _reals(values):
    """A flat tuple or list of real scalars as Python floats, else None.

    The common case of the checks below, done without NumPy: perception builds two shapes per
    fitted object, and the array checks cost about 30 us per shape.
    """
    if isinstance(values, (tuple, list)) and all(_is_real(v) for v in values):
        return tuple(float(v) for v in values)
    return None


def _flat_items(values):
    """The scalars of nested lists/tuples (arrays are left whole)."""
    for v in values:
        if isinstance(v, (list, tuple)):
            yield from _flat_items(v)
        else:
            yield v


def _numbers(name, values, what):
    """``values`` as a float array; booleans, strings and other non-numbers are refused
    (``np.asarray(..., float)`` would silently turn ``True`` into 1.0 and ``"0.1"`` into 0.1,
    and ``np.asarray([True, 1.0])`` is already a float array)."""
    if isinstance(values, (list, tuple)) and not all(
        _is_real(v) or (isinstance(v, np.ndarray) and v.dtype.kind in "iuf")
        for v in _flat_items(values)
    ):
        raise ValidationError(name, values, f"{what} must be numbers")
    raw = np.asarray(values)
    if raw.dtype.kind not in "iuf":
        raise ValidationError(name, values, f"{what} must be numbers")
    return raw.astype(float)


def _check_positive(name, values):
    arr = _numbers(name, values, "semi-axes")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValidationError(name, values, "semi-axes must be finite and > 0")
    return arr


def _positive_floats(name, values):
    """:func:`_check_positive` as a tuple of floats."""
    vals = _reals(values)
    if vals is not None and all(math.isfinite(v) and v > 0 for v in vals):
        return vals
    return tuple(float(v) for v in _check_positive(name, values))


def _check_eps(name, value):
    if not _is_real(value) and not (
        isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf"
    ):
        raise ValidationError(name, value, "shape exponent must be a number in (0, 2]")
    v = float(value)
    if not math.isfinite(v) or not (EPS_MIN < v <= EPS_MAX):
        raise ValidationError(
            name,
            value,
            "shape exponent must satisfy 0 < eps <= 2 (convex superquadrics, 2: the diamond; "
            "tested on [0.05, 2])",
        )
    return v


def _finite(name, values, size):
    vals = _reals(values)
    if vals is not None and len(vals) == size and all(math.isfinite(v) for v in vals):
        return vals
    arr = _numbers(name, values, "coordinates").reshape(-1)
    if arr.size != size or not np.all(np.isfinite(arr)):
        raise ValidationError(name, values, f"expected {size} finite numbers")
    return tuple(float(v) for v in arr)


class _SQMixin:
    """Operations shared by 2D and 3D: everything is written once over dimension ``d``."""

    dim: int

    # -- frames -----------------------------------------------------------------------------
    def to_local(self, points):
        """World points, shape (n, d), to the local frame."""
        pts, _ = _check_points(points, self.dim)
        return (pts - self.position) @ self.rotation

    def to_world(self, points):
        """Local points, shape (n, d), to the world frame."""
        return np.asarray(points, float) @ self.rotation.T + self.position

    # -- implicit function ------------------------------------------------------------------
    def gauge(self, points):
        """Radial gauge ``N``: 1 on the boundary, < 1 inside, homogeneous about the center.

        Parameters
        ----------
        points : array-like, shape (n, d)

        Returns
        -------
        ndarray, shape (n,)
        """
        pts, single = _check_points(points, self.dim)
        n = gauge_local(self.to_local(pts) / self.axes, self.eps_array)
        return n[0] if single else n

    def inside_outside(self, points):
        """The paper's inside-outside function ``F`` (< 0 inside, 0 on, > 0 outside).

        Computed as ``exp((2/eps1) log N) - 1``: no overflow for tiny eps far outside (values
        saturate at about 1e304, keeping the sign and the order).
        """
        n = np.asarray(self.gauge(points), dtype=float)
        with np.errstate(divide="ignore"):
            logf = (2.0 / self.eps_array[0]) * np.log(n)
        return np.expm1(np.minimum(logf, _LOG_F_MAX))

    def contains(self, points, tol=0.0):
        """Boolean mask of points with gauge <= 1 + tol, shape (n,)."""
        return np.asarray(self.gauge(points)) <= 1.0 + tol

    def normals(self, points):
        """Outward unit normals at (or radially projected from) the given points, shape (n, d)."""
        pts, single = _check_points(points, self.dim)
        t = self.to_local(pts) / self.axes
        g = _gauge_gradient_local(t, self.eps_array) / self.axes
        g = g @ self.rotation.T
        g /= _row_norms(g)[..., None]
        return g[0] if single else g

    # -- support ----------------------------------------------------------------------------
    def support(self, directions):
        """Support function and support points in world directions.

        Parameters
        ----------
        directions : array-like, shape (n, d)
            Need not be unit.

        Returns
        -------
        h : ndarray, shape (n,)
            ``max_{x in SQ} x . u``.
        points : ndarray, shape (n, d)
            The maximizers (on the boundary).
        """
        u, _ = _check_points(directions, self.dim, "directions")
        w = (u @ self.rotation) * self.axes
        h_local, y = support_local(w, self.eps_array)
        pts = self.to_world(y * self.axes)
        return h_local + u @ self.position, pts

    def bounds(self):
        """Exact axis-aligned bounds ``(lower, upper)``, each shape (d,)."""
        eye = np.eye(self.dim)
        hi, _ = self.support(eye)
        lo, _ = self.support(-eye)
        return -lo, hi

    @property
    def bounding_radius(self):
        """Radius of a ball about the center containing the shape."""
        # Every convex SQ lies in its box [-a, a]^d; with all exponents >= 1 it lies in the ball.
        if min(self.eps_array) < 1.0:
            return float(np.linalg.norm(self.axes))
        return float(np.max(self.axes))

    # -- sampling ---------------------------------------------------------------------------
    def _radial_local(self, t_dirs):
        """Project normalized-space directions radially onto the unit gauge surface."""
        n = gauge_local(t_dirs, np.broadcast_to(self.eps_array, t_dirs.shape[:-1] + (2,)))
        return t_dirs / n[..., None]


def _row_norms(x):
    """``np.linalg.norm(x, axis=-1)`` for a short last axis, column by column (same bits)."""
    s = x[..., 0] * x[..., 0]
    for k in range(1, x.shape[-1]):
        s = s + x[..., k] * x[..., k]
    return np.sqrt(s)


@lru_cache(maxsize=16)
def _circle_table(m):
    """Ray angles ``phi`` (m + 1, over a full turn) and their unit directions (read-only)."""
    phi = np.linspace(-np.pi, np.pi, m + 1)
    dirs = np.stack([np.cos(phi), np.sin(phi)], -1)
    phi.flags.writeable = dirs.flags.writeable = False
    return phi, dirs


def _arc_uniform_2d(sq, n, oversample=32):
    """``n`` boundary points of a superellipse, near-uniform in arc length.

    Dense rays in normalized coordinates are projected onto the curve; the ray angle is
    re-parametrized by cumulative arc length and the final points are projected exactly again,
    so every returned point lies on the boundary (gauge == 1 to round-off).
    """
    m = max(2048, oversample * n)
    phi, dirs = _circle_table(m)
    pts = sq._radial_local(dirs) * sq.axes
    seg = _row_norms(np.diff(pts, axis=0))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    target = np.arange(n) * (s[-1] / n)
    phi_t = np.interp(target, s, phi)
    d = np.stack([np.cos(phi_t), np.sin(phi_t)], -1)
    return sq._radial_local(d) * sq.axes


@lru_cache(maxsize=16)
def _fibonacci_sphere(n):
    """``n`` near-uniform unit directions (read-only; cached: a pure function of ``n``)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (1.0 + 5**0.5) * i
    out = np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)
    out.flags.writeable = False
    return out


def _area_uniform_3d(sq, n, oversample=8, tables=None):
    """``n`` surface points of a superquadric with near-uniform area density.

    Candidates are Fibonacci directions projected onto the surface; each carries the area its
    projection covers (radial Jacobian times the axis scaling), and ``n`` of them are taken by
    systematic resampling of those areas, which is deterministic. The projected candidates
    depend only on the exponents (and their number): ``tables``, a dict, shares them between
    shapes of equal exponents.
    """
    m = max(4096, oversample * n)
    key = (m, float(sq.eps_array[0]), float(sq.eps_array[1]))
    if tables is not None and key in tables:
        t, nt, radial = tables[key]
    else:
        d = _fibonacci_sphere(m)
        t = sq._radial_local(d)
        nt = _gauge_gradient_local(t, np.broadcast_to(sq.eps_array, t.shape[:-1] + (2,)))
        nt /= _row_norms(nt)[:, None]
        r = _row_norms(t)
        radial = r**2 / np.maximum(np.einsum("ij,ij->i", nt, d), 1e-12)
        if tables is not None:
            tables[key] = (t, nt, radial)
    stretch = _row_norms(nt / sq.axes) * np.prod(sq.axes)
    w = radial * stretch
    c = np.cumsum(w)
    picks = np.searchsorted(c, (np.arange(n) + 0.5) * (c[-1] / n))
    return t[np.minimum(picks, m - 1)] * sq.axes


def sample_boundaries(shapes, counts):
    """``[s.sample_boundary(n) for s, n in zip(shapes, counts)]`` (default methods), with the
    exponent-only part of the 3D sampling computed once per distinct exponent pair."""
    tables = {}
    out = []
    for s, n in zip(shapes, counts, strict=True):
        if s.dim == 3:
            out.append(s.to_world(_area_uniform_3d(s, int(n), tables=tables)))
        else:
            out.append(s.sample_boundary(n))
    return out


@dataclass(frozen=True)
class Superellipse(_SQMixin):
    """A superellipse in general planar pose.

    Parameters
    ----------
    a, b : float
        Semi-axes along the local x and y axes (> 0).
    eps : float
        Shape exponent, ``0 < eps <= 2`` (1: ellipse, -> 0: rectangle, 2: diamond).
    center : tuple of 2 floats
    theta : float
        Rotation of the local frame (radians, counter-clockwise).
    """

    a: float
    b: float
    eps: float
    center: tuple = (0.0, 0.0)
    theta: float = 0.0
    dim: int = field(default=2, init=False, repr=False)

    def __post_init__(self):
        a, b = _positive_floats("axes", (self.a, self.b))
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "eps", _check_eps("eps", self.eps))
        object.__setattr__(self, "center", _finite("center", self.center, 2))
        object.__setattr__(self, "theta", _finite("theta", [self.theta], 1)[0])

    @cached_property
    def axes(self):
        return np.array([self.a, self.b])

    @cached_property
    def eps_array(self):
        return np.array([self.eps, self.eps])

    @property
    def eps_pair(self):
        return (self.eps, self.eps)

    @cached_property
    def position(self):
        return np.array(self.center)

    @cached_property
    def rotation(self):
        return rot2(self.theta)

    def with_pose(self, center, theta):
        return Superellipse(self.a, self.b, self.eps, tuple(center), float(theta))

    def grown(self, r):
        """The paper's growth rule (``eq:expand``): every semi-axis plus ``r``.

        Not a superset of the exact offset for elongated shapes; see
        :func:`retrieval.geometry.Offset` for the exact Minkowski sum with a disk.
        """
        return Superellipse(self.a + r, self.b + r, self.eps, self.center, self.theta)

    def sample_boundary(self, n, method="arc"):
        """Boundary points, shape (n, 2).

        ``method="arc"``: near-uniform in arc length (default). ``method="param"``: the paper's
        signed-power parametrization at uniform ``omega`` (bunches at the corners of box-like
        shapes, kept for reference).
        """
        if method == "param":
            w = np.linspace(-np.pi, np.pi, n, endpoint=False)
            c, s = np.cos(w), np.sin(w)
            loc = np.stack(
                [
                    self.a * np.sign(c) * np.abs(c) ** self.eps,
                    self.b * np.sign(s) * np.abs(s) ** self.eps,
                ],
                -1,
            )
        elif method == "arc":
            loc = _arc_uniform_2d(self, int(n))
        else:
            raise ValidationError("method", method, "expected 'arc' or 'param'")
        return self.to_world(loc)

    def area(self):
        """Exact area ``4ab * Gamma(1+eps/2)^2 / Gamma(1+eps)``."""
        from scipy.special import gamma

        e = self.eps / 2.0
        return float(4 * self.a * self.b * gamma(1 + e) ** 2 / gamma(1 + 2 * e))

    def to_dict(self):
        return {
            "shape": "superellipse",
            "a": self.a,
            "b": self.b,
            "eps": self.eps,
            "center": list(self.center),
            "theta": self.theta,
        }


@dataclass(frozen=True)
class Superquadric(_SQMixin):
    """A superquadric in general spatial pose.

    Parameters
    ----------
    axes : tuple of 3 floats
        Semi-axes ``(a1, a2, a3)`` along local x, y, z (> 0).
    eps1, eps2 : float
        Shape exponents in ``(0, 2]``: ``eps1`` shapes the z profile, ``eps2`` the xy section
        (2: a diamond profile or section; both 2: the octahedron ``|x/a1|+|y/a2|+|z/a3| <= 1``).
    center : tuple of 3 floats
    quaternion : tuple of 4 floats
        Scalar-last ``(qx, qy, qz, qw)``; normalized on construction.
    """

    semi_axes: tuple
    eps1: float
    eps2: float
    center: tuple = (0.0, 0.0, 0.0)
    quaternion: tuple = (0.0, 0.0, 0.0, 1.0)
    dim: int = field(default=3, init=False, repr=False)

    def __post_init__(self):
        ax = _check_positive("axes", self.semi_axes).reshape(-1)
        if ax.size != 3:
            raise ValidationError("axes", self.semi_axes, "a superquadric needs 3 semi-axes")
        object.__setattr__(self, "semi_axes", tuple(float(v) for v in ax))
        object.__setattr__(self, "eps1", _check_eps("eps1", self.eps1))
        object.__setattr__(self, "eps2", _check_eps("eps2", self.eps2))
        object.__setattr__(self, "center", _finite("center", self.center, 3))
        q = np.asarray(_finite("quaternion", self.quaternion, 4))
        nq = np.linalg.norm(q)
        if nq < 1e-9:
            raise ValidationError("quaternion", self.quaternion, "must be non-zero")
        # Idempotent: a quaternion already unit to round-off is kept bit for bit, so that
        # to_dict -> from_dict round trips are exact (dividing again by a norm of 1 - 1e-16
        # would move the last bits on every load).
        if abs(nq - 1.0) > 4.0 * np.finfo(float).eps:
            q = q / nq
        object.__setattr__(self, "quaternion", tuple(float(v) for v in q))

    @classmethod
    def from_matrix(cls, axes, eps1, eps2, center, R):
        from retrieval.geometry._transform import matrix_to_quat

        return cls(tuple(axes), eps1, eps2, tuple(center), tuple(matrix_to_quat(R)))

    @cached_property
    def axes(self):
        return np.array(self.semi_axes)

    @cached_property
    def eps_array(self):
        return np.array([self.eps1, self.eps2])

    @property
    def eps(self):
        return (self.eps1, self.eps2)

    @cached_property
    def position(self):
        return np.array(self.center)

    @cached_property
    def rotation(self):
        return quat_to_matrix(self.quaternion)

    def with_pose(self, center, quaternion):
        return Superquadric(self.semi_axes, self.eps1, self.eps2, tuple(center), tuple(quaternion))

    def grown(self, r):
        """The paper's growth rule (``eq:expand``): every semi-axis plus ``r``."""
        return Superquadric(
            tuple(self.axes + r), self.eps1, self.eps2, self.center, self.quaternion
        )

    def sample_boundary(self, n, method="area"):
        """Surface points, shape (n, 3).

        ``method="area"``: near-uniform in surface area (default). ``method="param"``: the
        signed-power parametrization on a ``(eta, omega)`` grid of about ``n`` points.
        """
        if method == "param":
            k = max(2, int(round(np.sqrt(n / 2))))
            eta = np.linspace(-np.pi / 2, np.pi / 2, k)
            om = np.linspace(-np.pi, np.pi, 2 * k, endpoint=False)
            E, W = np.meshgrid(eta, om, indexing="ij")

            def sp(x, e):
                return np.sign(x) * np.abs(x) ** e

            ce, se = sp(np.cos(E), self.eps1), sp(np.sin(E), self.eps1)
            cw, sw = sp(np.cos(W), self.eps2), sp(np.sin(W), self.eps2)
            loc = np.stack([ce * cw, ce * sw, se], -1).reshape(-1, 3) * self.axes
        elif method == "area":
            loc = _area_uniform_3d(self, int(n))
        else:
            raise ValidationError("method", method, "expected 'area' or 'param'")
        return self.to_world(loc)

    def to_dict(self):
        return {
            "shape": "superquadric",
            "axes": list(self.semi_axes),
            "eps": [self.eps1, self.eps2],
            "center": list(self.center),
            "quaternion": list(self.quaternion),
        }


def sq_from_dict(d, where="sq"):
    """Build a :class:`Superellipse` or :class:`Superquadric` from its ``to_dict`` form.

    Errors name the field with ``where`` as prefix, e.g. ``obstacles[2].eps``.
    """
    if not isinstance(d, dict):
        raise ValidationError(where, d, "expected a mapping")
    shape = d.get("shape", "superellipse" if "a" in d else "superquadric")

    def get(key):
        if key not in d:
            raise ValidationError(f"{where}.{key}", None, "missing")
        return d[key]

    try:
        if shape == "superellipse":
            return Superellipse(
                get("a"), get("b"), get("eps"), tuple(d.get("center", (0, 0))), d.get("theta", 0)
            )
        if shape == "superquadric":
            eps = get("eps")
            if np.ndim(eps) == 0 or len(eps) != 2:
                raise ValidationError(f"{where}.eps", eps, "expected [eps1, eps2]")
            return Superquadric(
                tuple(get("axes")),
                eps[0],
                eps[1],
                tuple(d.get("center", (0, 0, 0))),
                tuple(d.get("quaternion", (0, 0, 0, 1))),
            )
    except ValidationError as e:
        if e.field.startswith(where):
            raise
        raise ValidationError(f"{where}.{e.field}", e.value, e.reason) from None
    except (TypeError, ValueError) as e:
        raise ValidationError(where, d, f"malformed: {e}") from None
    raise ValidationError(f"{where}.shape", shape, "expected 'superellipse' or 'superquadric'")
