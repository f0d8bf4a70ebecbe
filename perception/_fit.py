"""Robust superellipse fitting to object outlines, batched over objects and starts, with quality.

The model is ``(cx, cy, theta, log a, log b, z)`` with ``eps = 0.05 + 1.9 sigmoid(z)``, so the
problem is unconstrained; the residual of an outline point is its first-order geometric
distance to the curve, ``(N - 1) / |grad N|``, where ``N`` is the radial gauge (``N = 1`` on the
curve, homogeneous of degree one). The Jacobian is the analytic Gauss-Newton one, ``h dN/dx``
(``h = 1 / |grad N|`` held fixed: the dropped term is proportional to ``N - 1``, zero on the
curve). The weighted residuals are minimized under a robust loss (``soft_l1`` by default) by a
Levenberg-Marquardt iteration over all objects and all their starts, compiled with the
starts and the start selection (:func:`perception._lm_jit.fit_batch`; its reference
:func:`_fit_superellipses_numpy` runs :func:`perception._lm_jit.superellipse_lm` on padded
arrays, whose own reference is the vectorized NumPy :func:`perception._lm.batched_lm`); the
SciPy ``least_squares`` (trf) solve of the same objective is kept as ``method="trf"``.

Initialization is from the outline's second moments (PCA axes; extents from the projections)
and, as a second start when it disagrees, from ``cv2.minAreaRect``; ``eps`` starts from the
area ratio ``area / (4 a b) = Gamma(1 + eps/2)^2 / Gamma(1 + eps)`` inverted numerically.
Near-isotropic outlines also try the square-or-diamond reading (theta + pi/4, eps -> 2 - eps).
Starts run in two batched rounds: first the cheapest start of each object (both readings for
near-isotropic ones), then the other start only for objects whose first fit is poor; the
lowest cost wins. Symmetries are folded into a canonical form: ``a >= b`` (else swap and
rotate by pi/2) and ``theta`` modulo pi in ``[-pi/2, pi/2)``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import gamma

from perception._lm import robust_cost
from retrieval.geometry import Superellipse

__all__ = [
    "fit_superellipse",
    "fit_superellipses",
    "canonical_params",
    "eps_from_area_ratio",
    "SEResult",
]

EPS_LO, EPS_HI = 0.05, 1.95

_EPS_GRID = np.linspace(0.0, 2.0, 401)
_RATIO_GRID = gamma(1 + _EPS_GRID / 2) ** 2 / gamma(1 + _EPS_GRID)  # decreasing 1 -> 0.5
_NEG_RATIO_GRID = -_RATIO_GRID
_TINY = 1e-300
# |z| <= 12 keeps eps within 1e-5 of its bounds: beyond, the sigmoid is flat and the
# iteration would only crawl.
# Converged also when 4 accepted steps together gain less than 0.1 % of the cost: on recorded
# frames such crawls (near-circles turning in angle) were the last 10-40 of up to 50
# iterations, for a shape change of a few hundredths of a millimetre.
_STALL = (4, 1e-3)
_BOUNDS = (np.array([-np.inf] * 5 + [-12.0]), np.array([np.inf] * 5 + [12.0]))
# Start angles closer than this are one start (see _starts).
_DIFF_TOL = math.radians(3.0)
# Outlines of fewer clean points than this (the pipeline fits at least 8), or whose
# minAreaRect is thinner than _MIN_ASPECT times its length (points on a line; the pipeline's
# objects are far from it), take the reference path. Such fits have no unique minimum (the
# shape may grow without bound at zero cost), so round-off decides where the iteration ends:
# the reference path is the previous code, bit for bit, and ends where it did.
_MIN_COMPILED = 8
_MIN_ASPECT = 1e-4
# perception._lm_jit.LOSS_CODES (not imported from there: that loads Numba).
_LOSS_CODES = {"linear": 0, "soft_l1": 1, "cauchy": 2, "huber": 3, "arctan": 4}


def eps_from_area_ratio(ratio):
    """Invert ``area / (4ab)`` of a superellipse to its exponent (clipped to the fit bounds)."""
    e = float(np.interp(-float(ratio), _NEG_RATIO_GRID, _EPS_GRID))
    return min(max(e, EPS_LO + 0.02), EPS_HI - 0.02)


def canonical_params(a, b, theta):
    """Fold the symmetries: ``(a, b, theta)`` with ``a >= b`` and ``theta in [-pi/2, pi/2)``."""
    if b > a:
        a, b, theta = b, a, theta + 0.5 * np.pi
    theta = (theta + 0.5 * np.pi) % np.pi - 0.5 * np.pi
    return float(a), float(b), float(theta)


def _sigmoid(z):
    return 1.0 / (1.0 + np.exp(-np.clip(z, -60.0, 60.0)))


def _eps_of(z):
    """The exponent from its unbounded parameter: a sigmoid onto ``(EPS_LO, EPS_HI)``."""
    return EPS_LO + (EPS_HI - EPS_LO) * _sigmoid(z)


def _z_of(eps):
    f = min(max((float(eps) - EPS_LO) / (EPS_HI - EPS_LO), 1e-6), 1 - 1e-6)
    return math.log(f / (1.0 - f))


def _terms(x, pts, sw, jac=True):
    """Weighted residuals ``sw (N - 1) h`` and their Jacobian, batched over problems.

    Parameters
    ----------
    x : ndarray, shape (P, 6)
    pts : ndarray, shape (P, m, 2)
    sw : ndarray, shape (P, m)
        Square-root weights (0 for padding).
    jac : bool
        Also return the Jacobian.

    Returns
    -------
    r : ndarray, shape (P, m)
    J : ndarray, shape (P, 6, m), or None
        Parameters first: the normal equations are then contiguous batched products.
    """
    th = x[:, 2:3]
    c, s = np.cos(th), np.sin(th)
    a, b = np.exp(x[:, 3:4]), np.exp(x[:, 4:5])
    sig = _sigmoid(x[:, 5:6])
    p = 2.0 / (EPS_LO + (EPS_HI - EPS_LO) * sig)
    dx = pts[..., 0] - x[:, 0:1]
    dy = pts[..., 1] - x[:, 1:2]
    u = (c * dx + s * dy) / a
    v = (c * dy - s * dx) / b
    au, av = np.abs(u), np.abs(v)
    # Max-scaled: N = m (1 + q^p)^(1/p) with m = max(|u|, |v|) and q = min / max <= 1, so the
    # power never overflows, and only the smaller coordinate needs one (one log and one exp
    # per point instead of two each).
    big = au >= av
    m = np.maximum(np.where(big, au, av), _TINY)
    # A point exactly at the centre has q = 0 / tiny; keep it finite (it is far from the curve).
    q = np.maximum(np.where(big, av, au) / m, _TINY)
    lq = np.log(q)
    tq = np.exp(p * lq)
    ssum = 1.0 + tq
    lss = np.log1p(tq)
    root = np.exp(lss / p)
    n = m * root
    k = root / ssum
    # dN/du = sign(u) (|u| / N)^(p - 1): k for the larger coordinate, q^(p-1) k = (tq / q) k
    # for the smaller one (0 at q = 0, as it should for p > 1).
    ks = (tq / q) * k
    nu = np.sign(u) * np.where(big, k, ks)
    nv = np.sign(v) * np.where(big, ks, k)
    gu, gv = nu / a, nv / b
    h = 1.0 / np.maximum(np.sqrt(gu * gu + gv * gv), 1e-12)
    swh = sw * h
    r = swh * (n - 1.0)
    if not jac:
        return r, None
    dn_dp = n * ((tq * lq) / (p * ssum) - lss / (p * p))
    J = np.empty((r.shape[0], 6, r.shape[1]))
    J[:, 0] = -(gu * c - gv * s)
    J[:, 1] = -(gu * s + gv * c)
    J[:, 2] = nu * v * (b / a) - nv * u * (a / b)
    J[:, 3] = -nu * u
    J[:, 4] = -nv * v
    J[:, 5] = dn_dp * ((-0.5 * (EPS_HI - EPS_LO)) * p * p * sig * (1.0 - sig))
    J *= swh[:, None, :]
    return r, J


def _residuals(x, pts, sw):
    """Weighted residuals of one problem: ``x`` shape (6,), ``pts`` (m, 2) -> (m,)."""
    return _terms(np.asarray(x, float)[None], pts[None], sw[None], jac=False)[0][0]


def _jac(x, pts, sw):
    """Jacobian of one problem, shape (m, 6)."""
    return _terms(np.asarray(x, float)[None], pts[None], sw[None])[1][0].T


def _starts(pts):
    """Initial parameter vectors from PCA and minAreaRect of the outline."""
    import cv2

    c = pts.mean(axis=0)
    d = pts - c
    # Second moments and their principal axis in closed form (a 2x2 eigh per object cost
    # more than the rest of the start).
    sxx, syy, sxy = (d * d).sum(axis=0).tolist() + [float(d[:, 0] @ d[:, 1])]
    half_tr, det_root = 0.5 * (sxx + syy), math.hypot(0.5 * (sxx - syy), sxy)
    w_small, w_big = half_tr - det_root, half_tr + det_root
    th_pca = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    p32 = pts.astype(np.float32)
    rect = cv2.minAreaRect(p32)
    th_rect = math.radians(rect[2])
    area = abs(cv2.contourArea(cv2.convexHull(p32)))
    ths = [th_pca, th_rect]
    diff = abs(((th_pca - th_rect) + np.pi / 4) % (np.pi / 2) - np.pi / 4)
    if diff < _DIFF_TOL:
        ths = ths[:1]
    cs = np.array([[math.cos(t), math.sin(t)] for t in ths])
    # Outline extents along each start's two axes, all projections in one product.
    axes = np.concatenate([cs, np.stack([-cs[:, 1], cs[:, 0]], axis=1)])  # (2 n_starts, 2)
    proj = d @ axes.T
    ns = len(ths)
    p_lo, p_hi = proj.min(axis=0), proj.max(axis=0)
    lo = np.stack([p_lo[:ns], p_lo[ns:]], axis=1)
    hi = np.stack([p_hi[:ns], p_hi[ns:]], axis=1)
    mid = 0.5 * (lo + hi)
    starts = []
    for j, th in enumerate(ths):
        (ct, st), (m0, m1) = cs[j], mid[j]
        a, b = (max(0.5 * float(e), 1e-4) for e in (hi[j] - lo[j]))
        e0 = eps_from_area_ratio(area / (4 * a * b))
        centre = (c[0] + ct * m0 - st * m1, c[1] + st * m0 + ct * m1)
        starts.append(np.array([centre[0], centre[1], th, math.log(a), math.log(b), _z_of(e0)]))
    # Near-isotropic outlines: a rotated square and a diamond look alike to the moments, so
    # both readings are tried (and all starts run to the end, see fit_superellipse).
    isotropic = bool(w_small > 0.7 * w_big)
    if isotropic:
        for base in list(starts):
            s = base.copy()
            s[2] += np.pi / 4
            s[5] = _z_of(2.0 - _eps_of(s[5]))
            starts.append(s)
    return starts, isotropic


class SEResult:
    """Raw fit output: the shape, residuals at the solution, success flag."""

    __slots__ = ("sq", "residuals", "success", "cost")

    def __init__(self, sq, residuals, success, cost):
        self.sq, self.residuals, self.success, self.cost = sq, residuals, success, cost


def _rms(fun, sw):
    ok = sw >= 1.0
    r = fun[ok] if ok.any() else fun
    return float(np.sqrt(np.mean(r**2)))


def _clean(points, weights):
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    w = np.ones(len(pts)) if weights is None else np.asarray(weights, dtype=float).ravel()
    finite = np.all(np.isfinite(pts), axis=1) & np.isfinite(w)
    return pts[finite], np.sqrt(np.clip(w[finite], 0.0, 1.0))


def _result(x, pts, success, cost, r=None):
    """``r``: the unweighted residuals at ``x`` when already known (batched)."""
    a, b, th = canonical_params(np.exp(x[3]), np.exp(x[4]), x[2])
    sq = Superellipse(a, b, float(_eps_of(x[5])), (float(x[0]), float(x[1])), th)
    if r is None:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            r = _residuals(x, pts, np.ones(len(pts)))
    if not success and not np.isfinite(cost):
        r = np.nan_to_num(r, nan=np.inf)
    return SEResult(sq, r, bool(success), float(cost))


def _fit_trf(pts, sw, loss, f_scale, max_nfev, accept_rms):
    """Reference: the starts run one by one through ``scipy.optimize.least_squares``."""
    from scipy.optimize import least_squares

    starts, isotropic = _starts(pts)
    cost0 = [float(robust_cost(_residuals(x0, pts, sw), f_scale, loss)) for x0 in starts]
    order = _start_order(cost0, isotropic)
    best = None
    for x0 in [starts[i] for i in order]:
        if best is not None and not isotropic and _rms(best.fun, sw) <= accept_rms:
            break
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                res = least_squares(
                    _residuals,
                    x0,
                    jac=_jac,
                    args=(pts, sw),
                    loss=loss,
                    f_scale=f_scale,
                    x_scale="jac",
                    max_nfev=max_nfev,
                    xtol=1e-5,
                    ftol=1e-5,
                    gtol=1e-5,
                    method="trf",
                )
        except (ValueError, np.linalg.LinAlgError):
            # Non-finite residuals at a degenerate start: skipped.
            continue
        if best is None or res.cost < best.cost:
            best = res
    if best is None:
        return _result(starts[0], pts, False, np.inf)
    return _result(best.x, pts, best.status > 0, best.cost)


def _start_order(cost0, isotropic):
    """Which starts run, in order: the best of each reading (isotropic) or all by cost."""
    if isotropic:
        half = len(cost0) // 2
        return [int(np.argmin(cost0[:half])), half + int(np.argmin(cost0[half:]))]
    return [int(i) for i in np.argsort(cost0)]


def _pad(sets, width, fill):
    out = np.full((len(sets), width) + sets[0].shape[1:], fill, dtype=float)
    for i, s in enumerate(sets):
        out[i, : len(s)] = s
    return out


def fit_superellipse(
    points,
    weights=None,
    *,
    loss="soft_l1",
    f_scale=0.0015,
    max_nfev=50,
    accept_rms=0.0012,
    method="lm",
):
    """Fit a superellipse to outline points.

    Parameters
    ----------
    points : array-like, shape (n, 2)
        Outline points (at least 8).
    weights : array-like, shape (n,), optional
        Per-point confidence in [0, 1].
    loss : str
        Robust loss (one of ``scipy.optimize.least_squares``'s).
    f_scale : float
        Inlier scale of the loss (m).
    max_nfev : int
        Iteration budget per start.
    accept_rms : float
        The second start is skipped once a fit has this RMS (m) on the full-weight points
        (near-isotropic outlines always try both the square and the diamond reading).
    method : {"lm", "trf"}
        ``"lm"``: the batched Levenberg-Marquardt of :func:`fit_superellipses` on this one
        outline; ``"trf"``: ``scipy.optimize.least_squares`` per start (reference, slower).

    Returns
    -------
    SEResult
        ``sq`` canonical, ``residuals`` unweighted geometric distances, shape (n,).
    """
    if method == "trf":
        pts, sw = _clean(points, weights)
        return _fit_trf(pts, sw, loss, f_scale, max_nfev, accept_rms)
    if method != "lm":
        raise ValueError(f"unknown method {method!r}")
    return fit_superellipses(
        [points],
        None if weights is None else [weights],
        loss=loss,
        f_scale=f_scale,
        max_nfev=max_nfev,
        accept_rms=accept_rms,
    )[0]


def fit_superellipses(
    point_sets, weight_sets=None, *, loss="soft_l1", f_scale=0.0015, max_nfev=50, accept_rms=0.0012
):
    """Fit a superellipse to each outline, all objects and starts in one batched solve.

    Same model, starts, loss and start selection as :func:`fit_superellipse` with
    ``method="trf"``. Solving the problems in one call replaces a ``least_squares`` call per
    object and start, whose fixed per-call overhead dominated: on 40 recorded frames of 9
    objects the fit took 41 ms of CPU per frame with ``least_squares`` and 12 ms batched in
    NumPy (same shared machine, same run); on 20 recorded frames this whole function took
    15.5 ms per frame with the NumPy iteration and 7 ms with the compiled one (same run). A
    winning fit that has not converged within the budget is re-solved with the ``"trf"``
    reference (a few in a thousand outlines).

    After the OpenCV calls of the starts, the whole fit runs in one compiled call
    (:func:`perception._lm_jit.fit_batch`; :func:`_fit_superellipses_numpy` is its
    reference): on 60 recorded frames of 9 objects, this function with the boundary samples
    and the quality of its fits took 11.7 ms per frame before and 4.4 ms after (medians, same
    run).

    Parameters
    ----------
    point_sets : list of array-like, each shape (n_i, 2)
    weight_sets : list of array-like, each shape (n_i,), optional

    Returns
    -------
    list of SEResult
    """
    n_obj = len(point_sets)
    weight_sets = _weight_sets(point_sets, weight_sets)
    if n_obj == 0:
        return []
    if loss not in _LOSS_CODES:
        raise ValueError(f"unknown loss {loss!r}")
    raw = [np.asarray(p, dtype=float).reshape(-1, 2) for p in point_sets]
    wts = [
        np.ones(len(p)) if w is None else np.asarray(w, dtype=float).ravel()
        for p, w in zip(raw, weight_sets, strict=True)
    ]
    kw = dict(loss=loss, f_scale=f_scale, max_nfev=max_nfev, accept_rms=accept_rms)
    if any(len(w) != len(p) for p, w in zip(raw, wts, strict=True)):
        # Let the reference raise its error.
        return _fit_superellipses_numpy(point_sets, weight_sets, **kw)
    import cv2

    from perception._lm_jit import clean_points, fit_batch

    raw_off = np.zeros(n_obj + 1, np.int64)
    np.cumsum([len(p) for p in raw], out=raw_off[1:])
    pts, sw, off = clean_points(np.concatenate(raw), np.concatenate(wts), raw_off)
    if np.diff(off).min() < _MIN_COMPILED:
        return _fit_superellipses_numpy(point_sets, weight_sets, **kw)
    p32 = pts.astype(np.float32)
    th_rect = np.empty(n_obj)
    area = np.empty(n_obj)
    bounds = off.tolist()
    for i in range(n_obj):
        # minAreaRect takes the hull of its points first (from the sorted points: the same
        # hull, whatever their order); given the hull, it skips most of that work.
        hull = cv2.convexHull(p32[bounds[i] : bounds[i + 1]])
        (_, _), (w, h), angle = cv2.minAreaRect(hull)
        if not min(w, h) > _MIN_ASPECT * max(w, h):
            # A (near) straight outline: see _MIN_ASPECT.
            return _fit_superellipses_numpy(point_sets, weight_sets, **kw)
        th_rect[i] = math.radians(angle)
        area[i] = abs(cv2.contourArea(hull))
    k_stall, s_tol = _STALL
    best_x, best_cost, best_ok, res, shape = fit_batch(
        pts,
        sw,
        off,
        th_rect,
        area,
        _EPS_GRID,
        _NEG_RATIO_GRID,
        _DIFF_TOL,
        _LOSS_CODES[loss],
        float(f_scale),
        int(max_nfev),
        1e-5,
        1e-5,
        1e-3,
        _BOUNDS[0],
        _BOUNDS[1],
        k_stall,
        s_tol,
        float(accept_rms),
    )
    out = []
    for i, (a, b, eps, cx, cy, th) in enumerate(shape.tolist()):
        o0, o1 = bounds[i], bounds[i + 1]
        ok = math.isfinite(best_cost[i])
        if not (best_ok[i] and ok):
            # See _fit_superellipses_numpy.
            ref = _fit_trf(pts[o0:o1], sw[o0:o1], loss, f_scale, max_nfev, accept_rms)
            if ref.success or not ok:
                out.append(ref)
                continue
        sq = Superellipse(a, b, eps, (cx, cy), th)
        out.append(SEResult(sq, res[o0:o1], bool(best_ok[i] and ok), float(best_cost[i])))
    return out


def _weight_sets(point_sets, weight_sets):
    """``weight_sets`` as a list as long as ``point_sets`` (None: no weights)."""
    if weight_sets is None:
        return [None] * len(point_sets)
    if len(weight_sets) != len(point_sets):
        raise ValueError("point_sets and weight_sets differ in length")
    return weight_sets


def _fit_superellipses_numpy(
    point_sets, weight_sets=None, *, loss="soft_l1", f_scale=0.0015, max_nfev=50, accept_rms=0.0012
):
    """:func:`fit_superellipses` with the starts, start costs, selection and residuals in
    NumPy and the LM through :func:`perception._lm_jit.superellipse_lm` on padded arrays
    (the reference of the compiled driver; also the path of outlines of fewer than
    ``_MIN_COMPILED`` clean points)."""
    n_obj = len(point_sets)
    weight_sets = _weight_sets(point_sets, weight_sets)
    if n_obj == 0:
        return []
    clean = [_clean(p, w) for p, w in zip(point_sets, weight_sets, strict=True)]
    width = max(1, max(len(p) for p, _ in clean))
    # Padding repeats a real point (finite terms) with weight 0.
    PTS = _pad([p if len(p) else np.zeros((1, 2)) for p, _ in clean], width, 0.0)
    for i, (p, _) in enumerate(clean):
        PTS[i, len(p) :] = p[0] if len(p) else 0.0
    SW = _pad([w if len(w) else np.zeros(1) for _, w in clean], width, 0.0)
    starts, iso, owner = [], [], []
    for i, (p, _) in enumerate(clean):
        s, is_iso = _starts(p)
        starts.append(s)
        iso.append(is_iso)
        owner.extend([i] * len(s))
    X0 = np.concatenate([np.array(s) for s in starts])
    owner = np.asarray(owner)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        r0, _ = _terms(X0, PTS[owner], SW[owner], jac=False)
        cost0 = robust_cost(r0, f_scale, loss)
    cost0 = np.where(np.isfinite(cost0), cost0, np.inf)
    first = np.cumsum([0] + [len(s) for s in starts])
    round1, later = [], []
    for i in range(n_obj):
        order = _start_order(list(cost0[first[i] : first[i + 1]]), iso[i])
        picks = [first[i] + j for j in order]
        if iso[i]:
            round1.extend(picks)
        else:
            round1.append(picks[0])
            later.extend(picks[1:])
    best_x = X0[[first[i] for i in range(n_obj)]].copy()
    best_cost = np.full(n_obj, np.inf)
    best_ok = np.zeros(n_obj, bool)
    best_rms = np.full(n_obj, np.inf)

    # Numba loads with the compiled kernel: only where a fit runs, not on ``import perception``.
    from perception._lm_jit import superellipse_lm

    def run(idx):
        idx = np.asarray(idx, int)
        if idx.size == 0:
            return
        own = owner[idx]
        x, cost, conv, _ = superellipse_lm(
            X0[idx],
            PTS[own],
            SW[own],
            loss=loss,
            f_scale=f_scale,
            max_iter=max_nfev,
            ftol=1e-5,
            xtol=1e-5,
            bounds=_BOUNDS,
            stall=_STALL,
        )
        with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
            r, _ = _terms(x, PTS[own], SW[own], jac=False)
        for j, o in enumerate(own):
            if cost[j] < best_cost[o]:
                best_cost[o], best_x[o], best_ok[o] = cost[j], x[j], conv[j]
                best_rms[o] = _rms(r[j, : len(clean[o][0])], clean[o][1])

    run(round1)
    run([j for j in later if not best_rms[owner[j]] <= accept_rms])
    # Unweighted residuals of every winner in one evaluation.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        r_best, _ = _terms(best_x, PTS, np.ones_like(SW), jac=False)
    out = []
    for i, (p, sw) in enumerate(clean):
        ok = np.isfinite(best_cost[i])
        if not (best_ok[i] and ok):
            # Rare (a few in a thousand): the iteration still creeps after the budget, e.g.
            # towards an ever larger shape through a partial arc. The reference solver's
            # trust region stops near the start there; its converged answer is kept.
            ref = _fit_trf(p, sw, loss, f_scale, max_nfev, accept_rms)
            if ref.success or not ok:
                out.append(ref)
                continue
        out.append(_result(best_x[i], p, best_ok[i] and ok, best_cost[i], r_best[i, : len(p)]))
    return out
