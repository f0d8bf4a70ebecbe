"""Start and goal against the roadmap: exact endpoint checks and collision-checked links.

Mixed into :class:`retrieval.planning.Roadmap`; the methods use its scenario, clearance field
and graph.
"""

from __future__ import annotations

import networkx as nx
import numpy as np

from retrieval.geometry import SQArray, distances
from retrieval.planning._certificate import inscribed_radius
from retrieval.planning._diagram import _support_bracket
from retrieval.planning._graph import segment_clearance

_N_CONNECT = 24  # nearest roadmap nodes tried for each of start and goal
_KEEP_CONNECT = 4  # accepted links kept per endpoint


def _separated(A, B, above, iters=4):
    """True if every pair ``(A[i], B[i])`` is certified farther apart than ``above[i]``.

    A few support iterations (``_support_bracket``: the slab between the two support
    points along a direction is a certified lower bound on the distance), padded by
    ``1e-9`` of the pair's size for round-off; a cheap sufficient test before the exact
    distance, which decides whenever this does not.
    """
    S = SQArray.concat(A, B)
    n = len(A)
    pairs = np.stack([np.arange(n), n + np.arange(n)], 1)
    lb = _support_bracket(S, pairs, iters=iters)[0]
    size = np.maximum(A.size, B.size) + np.linalg.norm(A.center - B.center, axis=1)
    return bool(np.all(lb > np.asarray(above) + 1e-9 * size))


class _ConnectMixin:
    def _near(self, p, radius):
        """Obstacles whose bounding sphere comes within ``radius`` of ``p``."""
        obs = self.scenario.obstacles
        if not obs:
            return []
        c = np.array([o.position for o in obs])
        r = np.array([o.bounding_radius for o in obs])
        return np.nonzero(np.linalg.norm(c - p, axis=1) <= r + radius)[0].tolist()

    def _endpoint_checks(self, scn):
        """Typed failures for start/goal outside the workspace or in collision (exact)."""
        rob = scn.robot

        def outside(sh):
            lo, hi = sh.bounds()
            return bool(np.any(lo < scn.lower) or np.any(hi > scn.upper))

        poses = [("start", scn.robot_at(scn.start))]
        if scn.goal_orientation is not None:
            poses.append(("goal", scn.robot_at(scn.goal)))
        for tag, sh in poses:
            if outside(sh):
                return (
                    f"{tag}_outside_workspace",
                    f"the robot at the {tag} pose leaves the workspace",
                )
        gp = scn.goal_position
        # Whatever the goal orientation, the body contains its inscribed disk (ball): a goal
        # position closer than that to an obstacle or wall is in collision in every one.
        inner = inscribed_radius(rob)
        goal_out = scn.goal_orientation is None and bool(
            np.any(gp - inner < scn.lower) or np.any(gp + inner > scn.upper)
        )
        pt_near = []
        if scn.goal_orientation is None and not goal_out:
            pt_near = self._near(gp, inner)
        # One batched exact query: both poses against the obstacles near them, and (free goal
        # orientation) the goal position against the obstacles near it.
        pa, pb, tags = [], [], []
        for tag, sh in poses:
            near = self._near(sh.position, sh.bounding_radius)
            pa += [sh] * len(near)
            pb += [scn.obstacles[i] for i in near]
            tags += [tag] * len(near)
        hit = pt_dist = None
        if pa or pt_near:
            A = SQArray.from_shapes(pa + [scn.obstacles[i] for i in pt_near])
            pts = SQArray.points(np.tile(gp, (len(pt_near), 1)))
            if pb:
                pts = SQArray.concat(SQArray.from_shapes(pb), pts)
            nb = len(pa)
            if _separated(A, pts, np.r_[np.zeros(nb), np.full(len(pt_near), inner)]):
                # Every pair provably farther apart than its threshold: the exact query
                # would decide the same (no overlap, goal position not too close).
                hit = np.zeros(nb, bool)
                pt_dist = np.full(len(pt_near), np.inf)
            else:
                res = distances(A, pts)
                # Touching is contact: the certified lower bound must be positive (the rule
                # of check_path), so a pose at distance 0 is refused here, not left to fail.
                hit = res.overlap[:nb] | (res.distance[:nb] - res.gap[:nb] <= 0)
                pt_dist = res.distance[nb:]
        if pa:
            for tag in ("start", "goal"):
                if any(h and t == tag for h, t in zip(hit, tags, strict=True)):
                    return (
                        f"{tag}_in_collision",
                        f"the robot at the {tag} pose touches or overlaps an obstacle "
                        "(certified clearance <= 0)",
                    )
        if scn.goal_orientation is None:
            if goal_out:
                return "goal_outside_workspace", "no robot orientation fits inside the workspace"
            if pt_near and pt_dist.min() <= inner:
                return "goal_in_collision", "the goal position is too close to an obstacle"
        return None

    def _links(self, G, p, other, clear_min, edges=True, direct=True):
        """Collision-checked links from ``p`` to the roadmap, nearest first, and to ``other``.

        Candidates are the nearest roadmap nodes and (``edges``) the projections of ``p`` onto
        the edges at those nodes (the paper's projection, here only one candidate among
        others: a projection can cross an obstacle, so every link is checked).

        Returns
        -------
        links : list of (target, attach, clearance, bottleneck)
            ``attach`` is ``("node", n)`` or ``("edge", a, b)``.
        direct : float or None
            Clearance of the straight link to ``other`` when it is free (None when not
            asked for with ``direct``).
        """
        (links,), d = self._links_many(G, [p], other if direct else None, clear_min, edges)
        return links, d

    def _links_many(self, G, points, other, clear_min, edges=True):
        """:meth:`_links` of several endpoints (and the link ``points[0] -> other`` unless
        ``other`` is None), their first chunks and that link in one clearance batch: each
        segment's clearance does not depend on the others in its batch, and one batch costs
        much less than several on these small sizes. Returns ``(list of links, direct)``."""
        cands = [self._link_candidates(G, p, edges) for p in points]
        A, B, spans = [], [], []
        for p, (T, _, rank) in zip(points, cands, strict=True):
            chunk = rank[: 2 * _KEEP_CONNECT]
            A.append(np.repeat(p[None], len(chunk), 0))
            B.append(T[chunk])
            spans.append(chunk)
        if other is not None:
            A.append(points[0][None])
            B.append(np.asarray(other, float)[None])
        d = len(points[0])
        c, where, _ = segment_clearance(
            self.field, np.vstack(A).reshape(-1, d), np.vstack(B).reshape(-1, d), self.step
        )
        out_all, at = [], 0
        for p, (T, attach, rank), chunk in zip(points, cands, spans, strict=True):
            out = []
            res = (c[at : at + len(chunk)], where[at : at + len(chunk)])
            at += len(chunk)
            lo = len(chunk)
            while True:
                for i, ci, wi in zip(chunk, *res, strict=True):
                    if ci > clear_min and len(out) < _KEEP_CONNECT:
                        out.append((T[i], attach[i], float(ci), wi))
                if not (lo < len(rank) and len(out) < _KEEP_CONNECT):
                    break
                # Links are taken nearest first: the next chunk only when too few were
                # accepted (the accepted links are those of checking all at once; the far
                # ones are the long, expensive ones).
                chunk = rank[lo : lo + max(2 * _KEEP_CONNECT, lo)]
                lo += len(chunk)
                res = segment_clearance(
                    self.field, np.repeat(p[None], len(chunk), 0), T[chunk], self.step
                )[:2]
            out_all.append(out)
        direct = None
        if other is not None and c[-1] > clear_min:
            direct = float(c[-1])
        return out_all, direct

    def _link_candidates(self, G, p, edges):
        """Link targets of ``p`` (nearest nodes, edge projections), their attachments and
        their order by distance; ``(zeros, [], empty)`` without candidates."""
        if G is self.G_free:
            cand = self._free_nodes
        else:
            deg = np.array([G.degree(n) > 0 for n in range(len(self.nodes))], bool)
            cand = np.nonzero(deg)[0]
        if not cand.size:
            return np.zeros((0, len(p))), [], np.zeros(0, int)
        d = np.linalg.norm(self.nodes[cand] - p, axis=1)
        order = cand[np.argsort(d)[:_N_CONNECT]]
        targets = [self.nodes[n] for n in order]
        attach = [("node", int(n)) for n in order]
        if edges:
            seen = set()
            for n in order[:8]:
                for m in G.neighbors(int(n)):
                    if not isinstance(m, (int, np.integer)):
                        continue
                    key = (min(int(n), int(m)), max(int(n), int(m)))
                    if key in seen:
                        continue
                    seen.add(key)
                    a, b = self.nodes[key[0]], self.nodes[key[1]]
                    ab = b - a
                    t = float(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-300))
                    if 0.02 < t < 0.98:
                        targets.append(a + t * ab)
                        attach.append(("edge", key[0], key[1]))
        T = np.array(targets)
        dist = np.linalg.norm(T - p, axis=1)
        return T, attach, np.argsort(dist, kind="stable")

    def link_components(self, positions):
        """Roadmap components (ids of the connected components of the built graph) that each
        position links to, as a query attaches its endpoints: a query between positions
        without a common component can only succeed by their direct link.

        Parameters
        ----------
        positions : array-like, shape (n, d)

        Returns
        -------
        list of frozenset of int
        """
        if getattr(self, "_components", None) is None:
            comp = {}
            for i, nodes in enumerate(nx.connected_components(self.G_free)):
                comp.update(dict.fromkeys(nodes, i))
            self._components = comp
        P = np.asarray(positions, float)
        c, _ = self.field.point_clearance(P)
        clear_min = min(0.0, float(c.min())) - 1e-12 * self.diag
        links, _ = self._links_many(self.G_free, list(P), None, clear_min)
        return [
            frozenset(self._components[att[1]] for _, att, _, _ in ls if att[1] in self._components)
            for ls in links
        ]

    def _attach(self, H, tag, p, links, pos):
        """Add the links of endpoint ``tag`` at ``p`` to the graph ``H`` (new nodes in ``pos``)."""
        for k, (q, att, c, _w) in enumerate(links):
            if att[0] == "node":
                target = att[1]
            else:
                _, a, b = att
                if not H.has_edge(a, b):
                    continue
                target = (tag, k)
                pos[target] = q
                data = dict(H.edges[a, b])
                for end in (a, b):
                    e = dict(data)
                    e["weight"] = float(np.linalg.norm(self.nodes[end] - q))
                    H.add_edge(target, end, **e)
            H.add_edge(tag, target, weight=float(np.linalg.norm(q - p)), clearance=c, planes=())

    # -- query -----------------------------------------------------------------------------
