"""The figure of one flight (matplotlib Agg), the paper's 3D figure in spirit.

(a) 3D: obstacles (translucent), grown obstacles as wireframes, the Voronoi facets near the
path (the cells' faces on bisectors of obstacle pairs with a free gap), the path with the body
drawn at intervals and at the narrowest point; (b) the section across the path at the
narrowest replayed pose: obstacles, grown obstacles (dashed), bisectors, the body, and the
closest-point pair with its clearance; (c) the clearance along the flight (simulated and exact
at the replayed poses) against the plan's minimum, contacts shaded. Without a path, (b) and
(c) give way to the planner's reason, message and details.
"""

from __future__ import annotations

import json
import textwrap

import numpy as np

from retrieval.episode._plot import _save_atomic
from retrieval.geometry import SQArray, distances, point_pair_distances
from retrieval.tolerances import TOL
from retrieval.validation import densify
from robots._drone import visual_mesh

__all__ = ["plot_flight", "facets_near"]

_N_BODY = 7  # bodies drawn along the path (plus the narrowest)
_SECTION_N = 241  # section grid points per side
_GROWN_N = 81  # coarser grid for the grown (distance) contours: GJK per point


def _world_mesh(sq, n):
    """Triangles (k, 3, 3) of ``sq``'s render mesh in the world frame."""
    v, _, idx = visual_mesh(sq, n)
    return sq.to_world(v)[idx]


def _grown_wireframe(core, radius, n_lat=7, n_lon=12, n_pts=40):
    """Latitude rings and meridians of the grown set ``core + ball(radius)``: segments (k, 2, 3).

    A point of the offset surface with outward normal ``u`` is the core's support point in
    direction ``u`` plus ``radius * u`` (exact for the Minkowski sum with a ball).
    """
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 2)[1:-1]
    lon = np.linspace(-np.pi, np.pi, n_lon, endpoint=False)
    ring = np.linspace(-np.pi, np.pi, n_pts)
    meridian = np.linspace(-np.pi / 2, np.pi / 2, n_pts)
    # Lines of (latitude, longitude) pairs, shape (lines, n_pts): rings, then meridians.
    L = np.concatenate(
        [np.broadcast_to(lat[:, None], (n_lat, n_pts)), np.broadcast_to(meridian, (n_lon, n_pts))]
    )
    G = np.concatenate(
        [np.broadcast_to(ring, (n_lat, n_pts)), np.broadcast_to(lon[:, None], (n_lon, n_pts))]
    )
    # Directions in the core's local frame, turned to the world (support of world directions).
    d = np.stack([np.cos(L) * np.cos(G), np.cos(L) * np.sin(G), np.sin(L)], -1).reshape(-1, 3)
    d = d @ core.rotation.T
    _, x = core.support(d)
    x = (x + radius * d).reshape(L.shape + (3,))
    return np.stack([x[:, :-1], x[:, 1:]], axis=2).reshape(-1, 2, 3)


def facets_near(diagram, points, near):
    """Voronoi facets within ``near`` of any of ``points`` (m, 3).

    A facet is a cell face on the bisector of two obstacles whose grown sets leave a gap
    (``Hyperplane.gap > 0``), taken once per bisector. Near: some point lies within ``near``
    of the facet's plane and projects inside its polygon, or lies within ``near`` of one of
    its vertices.

    Returns
    -------
    list of (int, ndarray)
        Hyperplane index and facet polygon (k, 3) of each.
    """
    if diagram is None or not getattr(diagram, "cells", None):
        return []
    hps = diagram.hyperplanes
    X = np.asarray(points, float)
    seen, out = set(), []
    for cell in diagram.cells:
        if cell is None:
            continue
        for ring, tag in zip(cell.faces, cell.face_planes, strict=True):
            if tag < 0 or tag in seen or tag >= len(hps):
                continue
            hp = hps[tag]
            if hp.j < 0 or hp.obstacle_j < 0 or hp.gap <= 0:
                continue
            seen.add(tag)
            V = np.asarray(cell.vertices)[np.asarray(ring)]
            n = np.asarray(hp.normal, float)
            s = X @ n - hp.offset
            Q = X - s[:, None] * n  # projections onto the plane, (m, 3)
            E = np.roll(V, -1, axis=0) - V  # edges, (k, 3)
            # Inside a convex ring: the same side of every edge (either orientation).
            side = np.einsum("kd,mkd->mk", np.cross(E, n), Q[:, None] - V[None])
            inside = np.all(side >= -TOL.rel, axis=1) | np.all(side <= TOL.rel, axis=1)
            close = (np.abs(s) <= near) & inside
            vclose = np.linalg.norm(X[:, None] - V[None], axis=-1).min(axis=1) <= near
            if close.any() or vclose.any():
                out.append((tag, V))
    return out


def _section_axes(tangent):
    """In-plane axes (right, up) of the section across a path with ``tangent`` (3,)."""
    t = np.asarray(tangent, float)
    t = t / max(np.linalg.norm(t), TOL.zero)
    e1 = np.cross(t, [0.0, 0.0, 1.0])
    if np.linalg.norm(e1) < TOL.parallel:  # vertical travel: any horizontal right axis
        e1 = np.cross(t, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(e1, t)


def _clip_line_2d(a, b, c, w):
    """Segment of ``a u + b v = c`` inside ``[-w, w]^2`` (None if it misses)."""
    pts = []
    for u in (-w, w):
        if abs(b) > TOL.zero:
            v = (c - a * u) / b
            if -w <= v <= w:
                pts.append((u, v))
    for v in (-w, w):
        if abs(a) > TOL.zero:
            u = (c - b * v) / a
            if -w <= u <= w:
                pts.append((u, v))
    return np.array(pts[:2]) if len(pts) >= 2 else None


def _offset_distance(cores, X, radius):
    """Distance from each point ``X`` (m, 3) to the nearest core, exact where it can be
    within ``radius`` (contouring at ``radius`` needs no more), shape (m,).

    Pairs whose bounding-sphere lower bound exceeds the radius, and points inside a core
    (distance 0), skip the GJK query: in a window a few body sizes wide most pairs do.
    """
    S = SQArray.from_shapes(cores)
    rad = np.array([q.bounding_radius for q in cores])
    lb = np.linalg.norm(X[:, None] - S.center[None], axis=-1) - rad[None]
    inside = np.stack([q.gauge(X) <= 1.0 for q in cores], axis=1)
    out = np.where(inside, 0.0, np.maximum(lb, 0.0) + 2 * radius + 1.0)
    ip, io = np.nonzero((lb <= radius) & ~inside & ~inside.any(axis=1, keepdims=True))
    if ip.size:
        out[ip, io] = point_pair_distances(S.take(io), X[ip])
    return out.min(axis=1)


def _section_plane(c, tangent, pa, pb, n, w):
    """Origin, in-plane axes and labels of the zoom's section at the narrowest pose.

    Across the path (through the body centre ``c``, normal the tangent) when that plane cuts
    the obstacle at the closest point, as in a narrow gap: it shows the body's tilt between
    the walls. Otherwise (the obstacle is ahead, or passes by a corner) the plane through the
    closest points spanned by the path direction and the common normal ``n``, which holds
    the clearance segment itself.
    """
    e1, e2 = _section_axes(tangent)
    t = np.asarray(tangent, float) / max(np.linalg.norm(tangent), TOL.zero)
    if pa is None or (abs((pb - c) @ t) <= 0.1 * w and abs(n @ t) <= 0.5):
        return c, e1, e2, ("across the path (m)", "up (m)"), "section across the path"
    along = t - (t @ n) * n
    if np.linalg.norm(along) < TOL.parallel:  # the obstacle is dead ahead: any axis across n
        along = np.cross(n, e1)
    along /= np.linalg.norm(along)
    return (
        pa,
        along,
        n,
        ("along the path (m)", "towards the obstacle (m)"),
        "section through the closest points",
    )


def _draw_section(ax, scenario, plan, flight, report):
    rep = flight.report
    D = rep.poses
    k = flight.narrowest
    c = D[k, :3]
    tangent = D[min(k + 1, len(D) - 1), :3] - D[max(k - 1, 0), :3]
    robot = scenario.robot
    body = robot.with_pose(tuple(c), tuple(D[k, 3:]))
    R = robot.bounding_radius
    obs = list(scenario.obstacles)
    pa = pb = n = None
    if obs:
        res = distances([body] * len(obs), obs)
        j = int(np.argmin(res.distance))
        # The body's witness point is unique (a strictly convex body); the obstacle's is not
        # on a flat face, so the segment is drawn along the common normal from the body.
        pa, n = res.points_a[j], res.normal[j]
        pb = pa + res.distance[j] * n
    w = 2.5 * R
    if pa is not None:
        w = max(w, 1.3 * float(np.linalg.norm(pb - c)))
    o, e1, e2, labels, what = _section_plane(c, tangent, pa, pb, n, w)
    # Window centred between the body centre and the obstacle's witness point.
    mid = 0.5 * (c + (pb if pb is not None else c)) - o
    u0, v0 = mid @ e1, mid @ e2
    g = np.linspace(-w, w, _SECTION_N)
    U, V = np.meshgrid(g + u0, g + v0)
    X = o + U.reshape(-1, 1) * e1 + V.reshape(-1, 1) * e2
    near = [q for q in obs if np.linalg.norm(q.position - c) <= q.bounding_radius + 2 * w]
    for q in near:
        ax.contourf(U, V, q.gauge(X).reshape(U.shape), [0, 1], colors=["#8da2c0"], alpha=0.9)
    dg = getattr(plan, "diagram", None)
    radius = float(getattr(dg, "radius", 0.0) or 0.0)
    if near and dg is not None:
        gc = np.linspace(-w, w, _GROWN_N)
        Ug, Vg = np.meshgrid(gc + u0, gc + v0)
        Xg = o + Ug.reshape(-1, 1) * e1 + Vg.reshape(-1, 1) * e2
        cores = [list(dg.grown)[obs.index(q)] for q in near]
        dist = _offset_distance(cores, Xg, radius).reshape(Ug.shape)
        ax.contour(
            Ug, Vg, dist, [radius + TOL.rel], colors="#4a6fa5", linestyles="--", linewidths=1
        )
        # Traces in the section of the Voronoi facets near the narrowest point.
        for tag, _ in facets_near(dg, c[None], w):
            hp = dg.hyperplanes[tag]
            nn = np.asarray(hp.normal, float)
            seg = _clip_line_2d(nn @ e1, nn @ e2, hp.offset - nn @ (o + u0 * e1 + v0 * e2), w)
            if seg is not None:
                ax.plot(seg[:, 0] + u0, seg[:, 1] + v0, color="tab:green", lw=1, alpha=0.8)
    ax.contourf(U, V, body.gauge(X).reshape(U.shape), [0, 1], colors=["tab:orange"], alpha=0.9)
    # The path's centre line, projected onto the section (it crosses an across-section).
    P = D[:, :3] - o
    pu, pv = P @ e1, P @ e2
    box = (np.abs(pu - u0) <= w) & (np.abs(pv - v0) <= w)
    ax.plot(np.where(box, pu, np.nan), np.where(box, pv, np.nan), "r-", lw=0.8, alpha=0.7)
    ax.plot([(c - o) @ e1], [(c - o) @ e2], "k+", ms=8)
    cl = report.get("clearance", {})
    if pa is not None:
        a = [(pa - o) @ e1, (pa - o) @ e2]
        b = [(pb - o) @ e1, (pb - o) @ e2]
        ax.plot([a[0], b[0]], [a[1], b[1]], "r.-", lw=1.5, ms=6)
        txt = (
            f"clearance {_f(cl.get('exact'))} (exact)\n"
            f"planned {_f(cl.get('planned'))}, simulated {_f(cl.get('simulated'))}"
        )
        ax.annotate(
            txt,
            xy=((a[0] + b[0]) / 2, (a[1] + b[1]) / 2),
            xytext=(0.03, 0.04),
            textcoords="axes fraction",
            fontsize=8,
            arrowprops={"arrowstyle": "->", "color": "r", "lw": 0.8},
            bbox={"boxstyle": "round", "fc": "white", "alpha": 0.85},
        )
    ax.set_xlim(u0 - w, u0 + w)
    ax.set_ylim(v0 - w, v0 + w)
    ax.set_aspect("equal")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_title(f"(b) {what} at the narrowest point, t = {rep.times[k]:.2f} s", fontsize=9)


def _f(x):
    return "n/a" if x is None else f"{x:.3f} m"


def _draw_clearance(ax, flight, report, radius):
    rep = flight.report
    t = rep.times
    ax.plot(t, rep.clearances, color="tab:blue", lw=1.2, label="simulated (PyBullet hulls)")
    ax.plot(t, flight.exact, color="k", lw=0.8, ls="--", label="exact (replayed poses)")
    planned = report.get("clearance", {}).get("planned")
    if planned is not None:
        ax.axhline(planned, color="tab:green", lw=1, label=f"planned min {planned:.3f} m")
    for cnt in rep.contacts:
        ax.axvspan(cnt["time"], max(cnt["time_end"], cnt["time"] + 1e-3), color="r", alpha=0.3)
    k = flight.narrowest
    ax.plot([t[k]], [flight.exact[k]], "ro", ms=4)
    # Up to a few times the planned clearance: the metres far from any obstacle say nothing.
    top = max(4 * max(planned or 0.0, 0.05), 2 * radius)
    lo = min(0.0, float(np.min(flight.exact)), float(np.min(rep.clearances)))
    ax.set_ylim(lo - 0.05 * top, min(top, float(np.max(rep.clearances)) * 1.05 + 1e-3))
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("clearance (m)")
    ax.set_title("(c) clearance along the flight", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)


def _draw_failure(ax, report):
    ax.axis("off")
    plan = report.get("plan", {})
    details = json.dumps(plan.get("details") or {}, default=str)
    if len(details) > 1200:
        details = details[:1200] + " ..."
    body = [f"no path: {report.get('reason')}", "", *textwrap.wrap(str(report.get("message")), 70)]
    body += ["", "details:", *textwrap.wrap(details, 70)]
    ax.text(
        0.0,
        1.0,
        "\n".join(body),
        va="top",
        ha="left",
        fontsize=8,
        family="monospace",
        transform=ax.transAxes,
    )


def _draw_blocking_gaps(ax, scenario, details):
    """The gaps a failed plan names (``details["gaps"][k]["between"] == [i, j]``): a segment
    between the two obstacles' closest points, labelled with its width."""
    obs = list(scenario.obstacles)
    for g in (details or {}).get("gaps", []) if isinstance(details, dict) else []:
        pair = g.get("between") if isinstance(g, dict) else None
        if not (isinstance(pair, list | tuple) and len(pair) == 2):
            continue
        i, j = (int(v) for v in pair)
        if not (0 <= i < len(obs) and 0 <= j < len(obs)):
            continue
        r = distances([obs[i]], [obs[j]])
        a, b = r.points_a[0], r.points_a[0] + r.distance[0] * r.normal[0]
        ax.plot(*np.stack([a, b]).T, color="r", lw=2.5)
        ax.text(*(0.5 * (a + b)), f"  gap {r.distance[0]:.3f} m", color="r", fontsize=8)


def _draw_3d(ax, scenario, plan, flight):
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection  # plot extra

    obs = list(scenario.obstacles)
    n_mesh = 6 if len(obs) <= 12 else 4
    if obs:
        tris = np.concatenate([_world_mesh(o, n_mesh) for o in obs])
        ax.add_collection3d(
            Poly3DCollection(tris, facecolor="#8da2c0", edgecolor="none", alpha=0.28)
        )
    dg = getattr(plan, "diagram", None)
    if dg is not None and obs:
        grown = dg.grown if getattr(dg, "grown", None) is not None else obs
        cores = list(grown)
        radius = float(getattr(dg, "radius", 0.0) or 0.0)
        segs = np.concatenate([_grown_wireframe(g, radius) for g in cores])
        ax.add_collection3d(Line3DCollection(segs, colors="#4a6fa5", linewidths=0.3, alpha=0.5))
    if plan.ok:
        path = densify(plan.poses, 3, max_step=0.1, max_angle=np.pi)
        ax.plot(*path[:, :3].T, color="r", lw=1.5, label="path")
        near_pts = path[:, :3]
    else:
        near_pts = np.linspace(scenario.start_position, scenario.goal_position, 50)
    facets = [V for _, V in facets_near(dg, near_pts, 2 * scenario.robot.bounding_radius)]
    if facets:
        ax.add_collection3d(
            Poly3DCollection(facets, facecolor="tab:green", edgecolor="g", alpha=0.18, lw=0.5)
        )
    s, g = scenario.start_position, scenario.goal_position
    ax.scatter(*s, color="g", s=25, label="start")
    ax.scatter(*g, color="k", marker="*", s=60, label="goal")
    if flight is not None:
        D = flight.report.poses
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(D[:, :3], axis=0), axis=1))]
        picks = np.searchsorted(arc, np.linspace(0, arc[-1], _N_BODY))
        bodies = [
            _world_mesh(scenario.robot.with_pose(tuple(D[i, :3]), tuple(D[i, 3:])), 6)
            for i in np.minimum(picks, len(D) - 1)
        ]
        ax.add_collection3d(
            Poly3DCollection(np.concatenate(bodies), facecolor="tab:orange", alpha=0.45, lw=0)
        )
        k = flight.narrowest
        nb = _world_mesh(scenario.robot.with_pose(tuple(D[k, :3]), tuple(D[k, 3:])), 6)
        ax.add_collection3d(Poly3DCollection(nb, facecolor="r", alpha=0.7, lw=0))
    lo, hi = scenario.lower, scenario.upper
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo))
    d = g - s
    ax.view_init(elev=28, azim=float(np.degrees(np.arctan2(d[1], d[0]))) - 60)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(fontsize=7, loc="upper left")


def plot_flight(scenario, plan, flight, out, report):
    """Draw the flight figure into ``out`` (PNG, written atomically).

    Parameters
    ----------
    scenario : Scenario
    plan : retrieval.planning.Plan
    flight : retrieval.episode._fly.Flight or None
        None when there was no path.
    out : path
    report : dict
        The flight's report (titles and annotations).

    Returns
    -------
    str
        ``out``.
    """
    import matplotlib  # heavy optional dependency (plot extra)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # heavy optional dependency (plot extra)

    fig = plt.figure(figsize=(14, 7.2))
    gs = fig.add_gridspec(2, 2, width_ratios=(1.55, 1.0), height_ratios=(1.25, 1.0))
    ax3 = fig.add_subplot(gs[:, 0], projection="3d")
    _draw_3d(ax3, scenario, plan, flight)
    verdict = "SUCCESS" if report.get("success") else f"FAILURE ({report.get('reason')})"
    if flight is None:
        _draw_blocking_gaps(ax3, scenario, (report.get("plan") or {}).get("details"))
    ax3.set_title(
        f"(a) {report.get('scene')}: {verdict}\ngrown obstacles (wireframe), Voronoi facets"
        " near the path (green), body along the path (orange; red: narrowest)",
        fontsize=9,
    )
    if flight is not None:
        _draw_section(fig.add_subplot(gs[0, 1]), scenario, plan, flight, report)
        _draw_clearance(fig.add_subplot(gs[1, 1]), flight, report, scenario.robot.bounding_radius)
    else:
        _draw_failure(fig.add_subplot(gs[:, 1]), report)
    fig.tight_layout()
    try:
        _save_atomic(fig, out)
    finally:
        plt.close(fig)
    return str(out)
