"""The paper's Fig. 2 for one 2D plan, as a single matplotlib (Agg) figure of five panels.

(a) original obstacles, robot at start, goal; (b) grown obstacles coloured by cluster;
(c) bisecting hyperplanes with the closest-point pairs; (d) Voronoi cells and the graph;
(e) raw graph path, smoothed path and robot footprints along it (plus, for an episode, the
true footprints dashed: what perception missed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import robots
from retrieval.episode._runner import EPISODE_PLAN_OPTIONS
from retrieval.errors import ValidationError
from retrieval.geometry import sq_from_dict
from retrieval.planning import plan
from retrieval.scenario import Scenario, atomic_path, load_scenario
from retrieval.tolerances import TOL

__all__ = ["plot_plan", "plot_scenario", "plot_episode", "figure_info"]

_N_BOUNDARY = 160


def _outline(shape, grow=0.0):
    pts = shape.sample_boundary(_N_BOUNDARY)
    if grow > 0:
        pts = pts + grow * shape.normals(pts)
    return np.vstack([pts, pts[:1]])


def _node_xy(graph, node, data):
    for key in ("pos", "xy", "point", "position"):
        if key in data:
            return np.asarray(data[key], float)[:2]
    if isinstance(node, tuple) and len(node) >= 2:
        return np.asarray(node[:2], float)
    return None


def _bisector_segment(hp, cores, lo, hi):
    """A piece of the bisector around the closest points' midpoint (walls: the whole line)."""
    if int(hp.j) < 0 or int(hp.obstacle_j) < 0:
        return _clip_line(hp.normal, hp.offset, lo, hi)
    n = np.asarray(hp.normal, float)
    mid = 0.5 * (np.asarray(hp.point_i, float) + np.asarray(hp.point_j, float))
    t = np.array([-n[1], n[0]])
    ci, cj = cores[int(hp.obstacle_i)], cores[int(hp.obstacle_j)]
    half = 0.75 * max(ci.bounding_radius, cj.bounding_radius)
    return np.array([mid - half * t, mid + half * t])


def _clip_line(normal, offset, lo, hi):
    """End points of ``normal . x = offset`` inside the box ``[lo, hi]`` (None if it misses)."""
    n = np.asarray(normal, float)
    pts = []
    for k in (0, 1):
        o = 1 - k
        if abs(n[o]) < TOL.zero:
            continue
        for v in (lo[k], hi[k]):
            w = (offset - n[k] * v) / n[o]
            if lo[o] - TOL.zero <= w <= hi[o] + TOL.zero:
                p = np.empty(2)
                p[k], p[o] = v, w
                pts.append(p)
    if len(pts) < 2:
        return None
    pts = np.array(pts)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    return pts[[i, j]]


def _poses(plan):
    P = getattr(plan, "poses", None)
    return np.zeros((0, 3)) if P is None else np.asarray(P, float).reshape(-1, 3)


def figure_info(plan, diagram):
    """Counts of what the figure draws (for the CLI line and tests)."""
    g = getattr(diagram, "graph", None)
    return {
        "obstacles": len(getattr(diagram, "grown", ()) or ()),
        "clusters": len(getattr(diagram, "clusters", ()) or ()),
        "hyperplanes": len(getattr(diagram, "hyperplanes", ()) or ()),
        "cells": len(getattr(diagram, "cells", ()) or ()),
        "graph_nodes": 0 if g is None else g.number_of_nodes(),
        "graph_edges": 0 if g is None else g.number_of_edges(),
        "path_poses": int(len(_poses(plan))),
        "status": getattr(plan, "status", None),
    }


def plot_plan(scenario, plan, out, *, truth=None, title=None, footprints=12):
    """Draw the five Fig. 2 panels of ``plan`` for a 2D ``scenario`` into ``out`` (PNG).

    Parameters
    ----------
    scenario : retrieval.scenario.Scenario
    plan : retrieval.planning.Plan
        Needs ``.diagram`` (grown obstacles, clusters, hyperplanes, cells, graph, raw path).
    out : path
    truth : list of Superellipse, optional
        True footprints to overlay dashed (episodes: the objects perception approximated).
    footprints : int
        Robot footprints drawn along the smoothed path.

    Returns
    -------
    dict
        :func:`figure_info`.
    """
    import matplotlib  # heavy optional dependency (plot extra)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # heavy optional dependency (plot extra)
    from matplotlib.collections import LineCollection, PolyCollection  # (plot extra)

    def fill(ax, rings, colors, alpha):
        # One collection per kind of shape and panel: a patch per outline cost most of the
        # figure's time (issue 19).
        if rings:
            ax.add_collection(PolyCollection(rings, facecolors=colors, alpha=alpha, lw=0))

    def lines(ax, segs, colors, lw, alpha=None, ls="-"):
        if segs:
            ax.add_collection(
                LineCollection(segs, colors=colors, linewidths=lw, alpha=alpha, linestyles=ls)
            )

    if scenario.dim != 2:
        raise ValidationError("scenario.dim", scenario.dim, "the Fig. 2 plot is 2D only")
    dg = getattr(plan, "diagram", None)
    lo, hi = scenario.lower, scenario.upper
    obstacles = list(scenario.obstacles)
    cores, radius = _grown(dg, obstacles)
    clusters = list(getattr(dg, "clusters", None) or [[i] for i in range(len(obstacles))])
    cmap = plt.get_cmap("tab10")
    colour = {}
    for ci, members in enumerate(clusters):
        for m in members:
            colour[m] = cmap(ci % 10)

    span = np.maximum(hi - lo, TOL.rel)
    pw = 6.0
    ph = float(np.clip(pw * span[1] / span[0], 2.0, 8.0)) + 0.6
    # Fixed margins: the constrained layout solver measured every tick label twice and cost
    # a quarter of the figure's time.
    fig, grid = plt.subplots(2, 3, figsize=(3 * pw, 2 * ph))
    fig.subplots_adjust(left=0.03, right=0.99, bottom=0.04, top=0.9, wspace=0.12, hspace=0.18)
    axes = grid.ravel()
    names = [
        "(a) obstacles",
        "(b) grown obstacles, clusters",
        "(c) hyperplanes, closest points",
        "(d) Voronoi cells and graph",
        "(e) path: raw, smoothed, footprints",
        "(f) overview",
    ]
    start = scenario.robot_at(scenario.start)
    # Shelf scenes carry their shelf: mark the open front the target must pass.
    front = ((scenario.meta or {}).get("robots") or {}).get("shelf", {}).get("x_max")
    obstacle_rings = [_outline(o) for o in obstacles]
    start_ring = _outline(start)
    grown_rings = [_outline(c, radius) for c in cores]
    grown_colours = [colour.get(i, "tab:blue") for i in range(len(cores))]
    truth_rings = [_outline(t) for t in truth or ()]
    for ax, name in zip(axes, names, strict=True):
        # A fixed title position: placing it above the tick labels measured every axis.
        ax.set_title(name, fontsize=11, y=1.0, pad=4)
        ax.set_aspect("equal")
        ax.plot(
            [lo[0], hi[0], hi[0], lo[0], lo[0]],
            [lo[1], lo[1], hi[1], hi[1], lo[1]],
            color="0.4",
            lw=0.8,
        )
        ax.set_xlim(lo[0] - 0.01, hi[0] + 0.01)
        ax.set_ylim(lo[1] - 0.01, hi[1] + 0.01)
        fill(ax, obstacle_rings, "0.55", 0.9)
        fill(ax, [start_ring], "tab:green", 0.8)
        ax.plot(*scenario.goal_position, marker="*", color="tab:red", ms=12)
        ax.tick_params(labelsize=7)
        ax.locator_params(nbins=5)
        if front is not None:
            ax.axvline(front, color="0.3", lw=0.8, ls="--")

    ax = axes[0]
    lines(ax, truth_rings, "k", 0.7, ls="--")
    ax.annotate("start", scenario.start_position, fontsize=8, color="tab:green")
    ax.annotate("goal", scenario.goal_position, fontsize=8, color="tab:red")

    ax = axes[1]
    fill(ax, grown_rings, grown_colours, 0.35)
    lines(ax, grown_rings, grown_colours, 0.8)

    ax = axes[2]
    lines(ax, grown_rings, grown_colours, 0.6, alpha=0.7)
    walls, bisectors, pairs = [], [], []
    for hp in getattr(dg, "hyperplanes", None) or ():
        seg = _bisector_segment(hp, cores, lo, hi)
        wall = int(hp.j) < 0
        if seg is not None:
            (walls if wall else bisectors).append(seg)
        if not wall:
            pairs.append(np.array([hp.point_i, hp.point_j], float)[:, :2])
    lines(ax, walls, "0.6", 0.6, ls=":")
    lines(ax, bisectors, "tab:purple", 1.0)
    lines(ax, pairs, "k", 0.6)
    if pairs:
        pts = np.concatenate(pairs)
        ax.plot(pts[:, 0], pts[:, 1], "o", color="tab:orange", ms=3, ls="none")

    ax = axes[3]
    cells = list(getattr(dg, "cells", None) or ())
    rings, ring_cols, faces, face_cols = [], [], [], []
    for cell in cells:
        V = np.asarray(cell.vertices, float)
        col = colour.get(int(getattr(cell, "group", 0)), "tab:blue")
        if len(V) >= 3:
            # Cells are convex: order the vertices by angle around their centroid to fill.
            c = V.mean(axis=0)
            rings.append(V[np.argsort(np.arctan2(V[:, 1] - c[1], V[:, 0] - c[0]))])
            ring_cols.append(col)
        for f in cell.faces:
            f = list(f)
            if len(f) >= 2:
                faces.append(V[f[:2]])
                face_cols.append(col)
    fill(ax, rings, ring_cols, 0.15)
    lines(ax, faces, face_cols, 0.8)
    _draw_graph(ax, getattr(dg, "graph", None), (getattr(dg, "meta", None) or {}).get("nodes"))

    ax = axes[4]
    raw = getattr(dg, "raw_path", None)
    if raw is not None and len(raw):
        raw = np.asarray(raw, float)
        ax.plot(raw[:, 0], raw[:, 1], "--", color="tab:blue", lw=1.0, label="raw graph path")
    P = _poses(plan)
    if len(P):
        ax.plot(P[:, 0], P[:, 1], color="tab:red", lw=1.4, label="smoothed path")
        ks = np.unique(np.linspace(0, len(P) - 1, max(2, footprints)).round().astype(int))
        lines(ax, [_outline(scenario.robot_at(P[k])) for k in ks], "tab:green", 0.7, alpha=0.8)
    lines(ax, truth_rings, "k", 0.6, ls="--")
    status = getattr(plan, "status", "?")
    reason = getattr(plan, "reason", None)
    md = getattr(plan, "min_distance", None)
    txt = f"{status}" + (f" ({reason})" if status != "success" and reason else "")
    if status == "success" and md is not None:
        txt += f", min clearance {1e3 * md:.1f} mm"
    ax.text(
        0.01,
        0.01,
        txt,
        transform=ax.transAxes,
        fontsize=9,
        va="bottom",
        bbox={"facecolor": "white", "alpha": 0.8, "lw": 0},
    )
    if len(P) or raw is not None:
        ax.legend(fontsize=8, loc="upper right", framealpha=0.8)
    ax = axes[5]
    lines(ax, grown_rings, grown_colours, 0.6)
    lines(ax, faces, "0.7", 0.6)
    if raw is not None and len(raw):
        ax.plot(raw[:, 0], raw[:, 1], "--", color="tab:blue", lw=0.9)
    if len(P):
        ax.plot(P[:, 0], P[:, 1], color="tab:red", lw=1.4)
    fig.suptitle(title or scenario.name, fontsize=13)
    _save_atomic(fig, out)
    plt.close(fig)
    return figure_info(plan, dg)


def _save_atomic(fig, out):
    """``fig.savefig`` through a temporary file in the same folder (no half-written figure)."""
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110, format=(Path(out).suffix[1:] or "png"))


def _grown(dg, obstacles):
    grown = getattr(dg, "grown", None)
    if grown is None:
        return obstacles, 0.0
    # The planner keeps grown obstacles as (cores, radius): exact offset = cores + radius.
    if isinstance(grown, tuple) and len(grown) == 2 and np.isscalar(grown[1]):
        return list(grown[0]), float(grown[1])
    return list(grown), float(getattr(dg, "radius", 0.0) or 0.0)


def _draw_graph(ax, g, nodes=None):
    if g is None:
        return
    nodes = None if nodes is None else np.asarray(nodes, float)
    xy = {}
    for n, d in g.nodes(data=True):
        p = _node_xy(g, n, d)
        if p is None and nodes is not None and isinstance(n, int | np.integer):
            p = nodes[int(n), :2]
        xy[n] = p
    segs = [
        np.array([xy[u], xy[v]]) for u, v in g.edges() if xy[u] is not None and xy[v] is not None
    ]
    if segs:
        from matplotlib.collections import LineCollection  # heavy optional dependency (plot extra)

        ax.add_collection(LineCollection(segs, colors="tab:blue", linewidths=0.6, alpha=0.8))
    pts = np.array([p for p in xy.values() if p is not None])
    if len(pts):
        ax.plot(pts[:, 0], pts[:, 1], ".", color="tab:blue", ms=2.5)


def _load_source(source):
    """Scenario and true footprints for a scenario file, a built-in, or 'default'."""
    if source == "default":
        scene = robots.default_scene()
        return scene.to_scenario(), None
    return load_scenario(source), None


def plot_scenario(source, out, *, safety_margin=0.0):
    """Plan ``source`` (file, built-in name or 'default') and draw Fig. 2 into ``out``."""
    scn, truth = _load_source(source)
    p = plan(scn, safety_margin=safety_margin)
    return plot_plan(scn, p, out, truth=truth, title=f"{scn.name} (margin {safety_margin} m)")


def plot_episode(d, out, plan_result=None):
    """Fig. 2 for an episode report dict: the plan on the fitted superellipses, with the true
    footprints dashed.

    ``plan_result``: the episode's own plan (``run_episode(..., artifacts=...)``, diagram
    included); without it the plan is made again (deterministically) from the stored
    scenario and margin.
    """
    if not d.get("scenario"):
        raise ValidationError(
            "episode_json", d.get("reason"), "the episode stopped before planning: nothing to plot"
        )
    scn = Scenario.from_dict(d["scenario"])
    p = plan_result
    if p is None or getattr(p, "diagram", None) is None:
        margin = float(d.get("safety_margin") or 0.0)
        p = plan(scn, safety_margin=margin, **EPISODE_PLAN_OPTIONS)
    truth = [
        sq_from_dict(s, where=f"ground_truth[{k}]")
        for k, s in enumerate((d.get("ground_truth") or {}).get("objects", {}).values())
    ]
    res = "SUCCESS" if d.get("success") else f"FAILURE ({d.get('reason')})"
    title = (
        f"episode {d.get('scene')}: {res}; fitted superellipses (grey), true footprints"
        f" (dashed), margin {1e3 * float(d.get('safety_margin') or 0):.1f} mm"
    )
    return plot_plan(scn, p, out, truth=truth, title=title)
