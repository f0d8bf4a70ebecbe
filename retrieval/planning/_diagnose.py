"""Why a query failed: the cheapest route through too-narrow gaps names them.

Mixed into :class:`retrieval.planning.Roadmap`.
"""

from __future__ import annotations

import time

import networkx as nx
import numpy as np

from retrieval.geometry import distance, point_distances
from retrieval.planning._util import fmt_len


class _DiagnoseMixin:
    def _diagnose(self, scn, timing, t0, sp, gp, clear_min):
        """Why no path: the cheapest route allowed through too-narrow gaps names them."""
        tic = time.perf_counter()
        # Centre outside the original obstacles (the shortest axis need not fit).
        inner = -self.wall_radius + 1e-12 * self.diag
        D = nx.Graph()
        D.add_nodes_from(self.G.nodes)
        for a, b, data in self.G.edges(data=True):
            if data["clearance"] > inner:
                blocked = data["clearance"] <= 0
                D.add_edge(
                    a,
                    b,
                    w=data["weight"] + (1e3 * self.diag if blocked else 0.0),
                    blocked=blocked,
                    data=data,
                )
        links = []
        for p, tag in ((sp, "s"), (gp, "g")):
            cand, _ = self._links(
                D, p, sp if tag == "g" else gp, min(clear_min, inner), edges=False, direct=False
            )
            for _q, (_kind, n), c, w in cand:
                blocked = c <= 0
                D.add_edge(
                    tag,
                    n,
                    w=float(np.linalg.norm(self.nodes[n] - p))
                    + (1e3 * self.diag if blocked else 0.0),
                    blocked=blocked,
                    data={"clearance": c, "bottleneck": w},
                )
            links.append(len(cand))
        try:
            path = nx.shortest_path(D, "s", "g", weight="w") if all(links) else None
        except (nx.NetworkXNoPath, nx.NodeNotFound):
            path = None
        timing["diagnose"] = time.perf_counter() - tic
        width = 2.0 * self.wall_radius
        if path is None:
            return self._fail(
                scn,
                timing,
                t0,
                "no_path",
                "start and goal are not connected on the roadmap, not even "
                "through gaps narrower than the robot",
            )
        gaps = []
        for a, b in zip(path[:-1], path[1:], strict=True):
            e = D.edges[a, b]
            if not e["blocked"]:
                continue
            gaps.append(self._gap_at(e["data"]["bottleneck"]))
        gaps = [g for g in gaps if g is not None]
        if not gaps:
            return self._fail(
                scn,
                timing,
                t0,
                "no_path",
                "roadmap routes exist, but along none of them does the robot "
                "body pass the collision check (turns or approaches too tight)",
            )
        uniq = {}
        for g in gaps:
            uniq.setdefault(g["between"], g)
        gaps = list(uniq.values())
        descr = (
            "; ".join(
                f"between {g['label']} the gap is {fmt_len(g['width'], self.diag)}" for g in gaps
            )
            or "the roadmap's only route is too narrow"
        )
        msg = (
            f"passage too narrow: {descr}, but the robot's minor axis is "
            f"{fmt_len(width, self.diag)} wide (semi-axis "
            f"{fmt_len(self.robot.r_min, self.diag)}"
            + (
                f" + margin {fmt_len(self.options['safety_margin'], self.diag)})"
                if self.options["safety_margin"]
                else ")"
            )
        )
        return self._fail(
            scn, timing, t0, "passage_too_narrow", msg, details={"gaps": gaps, "robot_width": width}
        )

    def _gap_at(self, point):
        obs = self.scenario.obstacles
        if not obs:
            return None
        d = point_distances(obs, point[None])[0]
        wall = float(np.minimum(point - self.scenario.lower, self.scenario.upper - point).min())
        order = np.argsort(d)
        i = int(order[0])
        if len(obs) > 1 and d[order[1]] <= wall:
            j = int(order[1])
            w = distance(obs[i], obs[j])[0]
            a, b = sorted((i, j))
            return {"between": (a, b), "label": f"obstacles {a} and {b}", "width": float(w)}
        lo, hi = obs[i].bounds()
        free = np.minimum(lo - self.scenario.lower, self.scenario.upper - hi)
        return {
            "between": (i, -1),
            "label": f"obstacle {i} and the workspace wall",
            "width": float(free.min()),
        }
