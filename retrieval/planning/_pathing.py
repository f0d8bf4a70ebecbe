"""Turning a roadmap path into checked poses: orientation, corner cuts, shortcut, smoothing.

Mixed into :class:`retrieval.planning.Roadmap`; every method works on the roadmap's robot
model and clearance fields. Internal body checks are estimates (``_field``); the final word is
the exact ``check_path`` in the query loop.
"""

from __future__ import annotations

import time

import numpy as np

from retrieval.planning._graph import segment_clearance
from retrieval.planning._orient import (
    build_poses,
    densify_blocks,
    segment_rotations,
    symmetric_nearest,
)
from retrieval.planning._smooth import dmp_smooth, shortcut, splice
from retrieval.planning._util import check_time, point_segment_distance
from retrieval.validation import densify

_BLENDS = (0.25, 0.5)
_MAX_CUT_DEPTH = 3  # a roadmap corner becomes at most 2**3 corners by repeated cuts


class _PathMixin:
    def _check_rows(self, rows, tol):
        """Body check of pose rows; pose pairs already checked in this query are not redone.

        Returns the positions and pose-pair indices of the failing samples.
        """
        check_time(getattr(self, "_deadline", None))
        cache = self._pair_cache
        n = len(rows) - 1
        # One key per pose pair: the bytes of its two rows and the tolerance.
        if n > 0:
            tb = np.float64(tol).tobytes()
            rb = np.ascontiguousarray(rows, dtype=np.float64).tobytes()
            w = rows.shape[1] * 8
            keys = [rb[p * w : (p + 2) * w] + tb for p in range(n)]
        else:
            keys = []
        todo = [p for p, k in enumerate(keys) if k not in cache]
        if todo:
            t = np.array(todo)
            pos, rots, pair = densify_blocks(rows, self.scenario.dim, self.step, self.ang_step, t)
            c = self._shared_clearance(pos, rots, pair, t, tol)
            bad = c <= tol
            bad_at = np.split(np.flatnonzero(bad), np.searchsorted(pair[bad], t[1:]))
            for p, b in zip(todo, bad_at, strict=True):
                cache[keys[p]] = pos[b]
        bad_pos, bad_pair = [], []
        for p, k in enumerate(keys):
            if len(cache[k]):
                bad_pos.append(cache[k])
                bad_pair += [p] * len(cache[k])
        d = self.scenario.dim
        return (np.vstack(bad_pos) if bad_pos else np.zeros((0, d))), np.array(bad_pair, int)

    def _shared_clearance(self, pos, rots, pair, segs, tol):
        """Body clearance estimates of densified samples, a pose shared by consecutive pairs
        evaluated once: the last sample of pair ``p`` is pose ``p + 1`` (up to round-off),
        which is also the first sample of pair ``p + 1``."""
        starts = np.flatnonzero(np.r_[True, pair[1:] != pair[:-1]])
        src = np.arange(len(pos))
        linked = np.diff(segs) == 1
        src[starts[1:][linked] - 1] = starts[1:][linked]
        own = src == np.arange(len(pos))
        c = np.empty(len(pos))
        c[own] = self.body_field.body_clearance(self.robot, pos[own], rots[own], above=tol)
        return c[src]

    def _body_ok(self, rows, tol):
        pos, rots, pair = densify_blocks(rows, self.scenario.dim, self.step, self.ang_step)
        c = self._shared_clearance(pos, rots, pair, np.arange(max(len(rows) - 1, 1)), tol)
        return c > tol, pair

    def _normals(self, H, W, keys):
        d = self.scenario.dim
        mids = 0.5 * (W[1:] + W[:-1])
        out = self.field.nearest_normal(mids) if len(mids) else np.zeros((0, d))
        if d == 3:
            for s, (a, b) in enumerate(keys):
                pl = H.edges[a, b].get("planes", ()) if H.has_edge(a, b) else ()
                if pl:
                    best = min(pl, key=lambda k: self.planes[k].gap)
                    out[s] = self.planes[best].normal
        return out

    def _realize(self, W, normals, start_rot, goal_rot, tol):
        """Pose rows along waypoints with turns, body-checked; or the failing segments.

        A failing turn (or a segment failing within the body's half length of a corner, where
        the body pokes ahead of the turn) is first cut: the corner is replaced by two points at
        up to the half length back and forward (the cut segment must keep point clearance),
        then spread (rotate while moving); only if both fail are its segments reported.
        """
        dim = self.scenario.dim
        W = [np.asarray(w, float) for w in W]
        nrm = [np.asarray(n, float) for n in normals]
        origin = list(range(len(W) - 1))  # original segment index of each current segment
        # Cut generation of each vertex: a cut replaces a vertex by two new ones, which may be
        # cut again; without a bound on the lineage the vertex count grows without end where no
        # cut can succeed (pillars-3d trials spent 30 s here before giving up).
        depth = [0] * len(W)
        blend = {}
        flips = {}
        cuts = {}
        r_max = self.robot.r_max
        for _ in range(60):
            check_time(getattr(self, "_deadline", None))
            Wa = np.array(W)
            k = len(Wa) - 1
            seg_rot = segment_rotations(self.robot, Wa, np.array(nrm).reshape(-1, dim), start_rot)
            g_rot = goal_rot
            if dim == 2:
                # A flipped vertex turns the long way round (the body is symmetric under pi).
                off, prev = 0.0, start_rot
                for i in range(k):
                    th = seg_rot[i] + off
                    if flips.get(i) and abs(th - prev) > 1e-12:
                        off -= np.pi * np.sign(th - prev)
                        th = seg_rot[i] + off
                    seg_rot[i] = th
                    prev = th
                if goal_rot is not None:
                    # The body is symmetric under a half turn: the goal heading counts modulo
                    # pi (as in check_path), so the final turn is at most a quarter turn.
                    last = seg_rot[-1] if seg_rot else start_rot
                    g_rot = goal_rot + np.pi * np.round((last - goal_rot) / np.pi)
                    if flips.get(k) and abs(g_rot - last) > 1e-12:
                        g_rot -= np.pi * np.sign(g_rot - last)
            elif goal_rot is not None:
                g_rot = symmetric_nearest(goal_rot, seg_rot[-1] if seg_rot else start_rot)
            rows, blocks = build_poses(dim, Wa, seg_rot, start_rot, g_rot, blend)
            bad_pos, bad_pair = self._check_rows(rows, tol)
            if not len(bad_pair):
                return rows, None
            seg_fail, vert_fail = set(), set()
            for p_, x in zip(bad_pair, bad_pos, strict=True):
                b0, b1 = int(blocks[p_]), int(blocks[p_ + 1])
                if b0 == b1:
                    vert_fail.add(b0)
                elif 0 < b1 < k and np.linalg.norm(x - Wa[b1]) <= r_max:
                    vert_fail.add(b1)
                elif 0 < b0 < k and np.linalg.norm(x - Wa[b0]) <= r_max:
                    vert_fail.add(b0)
                else:
                    seg_fail.add(b0)
            if seg_fail:
                self._attempt = rows
                return None, sorted({origin[s] for s in seg_fail if 0 <= s < k})
            # Fix every failing vertex, from the last one back (cuts shift later indices).
            give_up = set()
            keys = {v: tuple(np.round(Wa[v] / (1e-6 * self.diag)).astype(int)) for v in vert_fail}
            pre = self._precut(
                W,
                [
                    v
                    for v in vert_fail
                    if 0 < v < k and cuts.get(keys[v], 0) < 3 and depth[v] < _MAX_CUT_DEPTH
                ],
                r_max,
            )
            for v in sorted(vert_fail, reverse=True):
                k = len(W) - 1
                key = keys[v]
                if (
                    0 < v < k
                    and cuts.get(key, 0) < 3
                    and depth[v] < _MAX_CUT_DEPTH
                    and self._cut(W, nrm, origin, v, r_max, pre)
                ):
                    cuts[key] = cuts.get(key, 0) + 1
                    depth[v : v + 1] = [depth[v] + 1] * 2
                    blend = {(i + 1 if i > v else i): a for i, a in blend.items() if i != v}
                    flips = {(i + 1 if i > v else i): f for i, f in flips.items() if i != v}
                    continue
                cur = blend.get(v, 0.0)
                nxt = [x for x in _BLENDS if x > cur]
                if nxt and k > 0:
                    blend[v] = nxt[0]
                    continue
                if dim == 2 and not flips.get(v):
                    flips[v] = True
                    blend[v] = 0.0
                    continue
                give_up.update({origin[min(v, k - 1)], origin[max(v - 1, 0)]})
            if give_up:
                self._attempt = rows
                return None, sorted(give_up)
        return None, []

    def _cut_ends(self, W, v, r_max):
        """The corner cut at vertex ``v``: points up to the half length back and forward."""
        a, p, b = W[v - 1], W[v], W[v + 1]
        la, lb = np.linalg.norm(p - a), np.linalg.norm(b - p)
        beta = min(r_max, 0.45 * la, 0.45 * lb)
        if beta <= 1e-9 * self.diag:
            return None
        return p - beta * (p - a) / la, p + beta * (b - p) / lb

    def _precut(self, W, vs, r_max):
        """Clearance and normal of the cut at each vertex in ``vs`` for the current ``W``, in
        one batch (a segment's clearance and a point's normal do not depend on the batch);
        :meth:`_cut` uses an entry only while its three waypoints are unchanged."""
        out = {}
        for v in vs:
            ends = self._cut_ends(W, v, r_max)
            if ends is not None:
                out[v] = (W[v - 1].copy(), W[v].copy(), W[v + 1].copy(), *ends)
        if out:
            A = np.array([e[3] for e in out.values()])
            B = np.array([e[4] for e in out.values()])
            c, _, _ = segment_clearance(self.field, A, B, self.step)
            n_mid = self.field.nearest_normal(0.5 * (A + B))
            for i, v in enumerate(out):
                out[v] = out[v] + (c[i], n_mid[i])
        return out

    def _cut(self, W, nrm, origin, v, r_max, pre=None):
        ent = (pre or {}).get(v)
        if ent is not None and all(
            np.array_equal(x, y) for x, y in zip(ent[:3], W[v - 1 : v + 2], strict=True)
        ):
            A, B, c0, n_mid = ent[3:]
        else:
            ends = self._cut_ends(W, v, r_max)
            if ends is None:
                return False
            A, B = ends
            c0 = segment_clearance(self.field, A[None], B[None], self.step)[0][0]
            n_mid = None
        if not c0 > 0:
            return False
        if n_mid is None:
            n_mid = self.field.nearest_normal(0.5 * (A + B))[0]
        W[v : v + 1] = [A, B]
        nrm[v:v] = [n_mid]
        origin[v:v] = [origin[v - 1]]
        return True

    def _rescue(self, tol, timing):
        rows = getattr(self, "_attempt", None)
        self._attempt = None
        if rows is None or len(rows) < 3:
            return None
        tic = time.perf_counter()
        dim = self.scenario.dim
        out = None
        nseg = len(rows) - 1
        for nw in (int(np.clip(3 * nseg, 10, 40)), int(np.clip(8 * nseg, 30, 80))):
            cand = dmp_smooth(rows, dim, self.robot.r_max, nw)
            ok, _ = self._body_ok(cand, tol)
            if ok.all():
                out = cand
                break
        timing["smooth"] += time.perf_counter() - tic
        return out

    def _realize_shortcut(self, W, normals, seg_clear, start_rot, goal_rot, tol, timing):
        """Shortcut the waypoints, then realize; failing shortcuts fall back to the originals.

        Returns ``(rows, None, label)`` or ``(None, failing original segments, None)``.
        """
        o = self.options
        keep = list(range(len(W)))
        if o.shortcut and len(W) > 2:
            floor = o.clearance_floor
            # Default: the route's own bottleneck, so shortcuts never lower its clearance.
            floor = float(np.min(seg_clear)) if floor is None else floor
            tic = time.perf_counter()
            keep, _ = shortcut(self.field, W, seg_clear, floor, self.step)
            dt = time.perf_counter() - tic
            timing["shortcut"] += dt
            timing["_sc"] = dt
        for _ in range(6):
            W2 = W[keep]
            a_, b_ = np.array(keep[:-1], int), np.array(keep[1:], int)
            nrm = normals[a_].reshape(-1, W.shape[1])
            cut = np.flatnonzero(b_ != a_ + 1)
            if cut.size:
                # Shortcut segments lie on no roadmap edge: the nearest boundary's normal.
                nrm[cut] = self.field.nearest_normal(0.5 * (W[a_[cut]] + W[b_[cut]]))
            rows, fails = self._realize(W2, nrm, start_rot, goal_rot, tol)
            if rows is not None:
                label = "shortcut" if len(keep) < len(W) else "raw"
                return rows, None, label
            orig = [keep[s] for s in fails if keep[s + 1] == keep[s] + 1]
            full = set(keep)
            for s in fails:
                full.update(range(keep[s], keep[s + 1] + 1))
            if orig or sorted(full) == keep:
                return None, orig or [keep[s] for s in fails], None
            keep = sorted(full)
        return None, [], None

    def _refine(self, base, base_label, tol, timing, deadline):
        """Candidate paths, best first: DMP-smoothed (with fallbacks), then the base path."""
        o = self.options
        dim = self.scenario.dim
        check_time(deadline)
        tic = time.perf_counter()
        smoothed = []
        if o.smoothing and len(base) > 2:
            nseg = len(base) - 1
            r_rot = self.robot.r_max
            for nw in (int(np.clip(3 * nseg, 10, 40)), int(np.clip(8 * nseg, 30, 80))):
                cand = dmp_smooth(base, dim, r_rot, nw)
                ok, pair = self._body_ok(cand, tol)
                if ok.all():
                    smoothed.append((f"dmp(w={nw})", cand))
                    break
            else:
                bad = np.unique(pair[~ok])
                pad = max(2, len(cand) // 20)
                sp = splice(cand, base, dim, r_rot, bad, pad)
                ok2, _ = self._body_ok(sp, tol)
                if ok2.all():
                    smoothed.append(("dmp+raw-local", sp))
        timing["smooth"] += time.perf_counter() - tic
        return smoothed + [(base_label, base)]

    def _exact_failure_segment(self, rows, W, chk):
        if chk is None or chk.first_collision is None:
            return None
        D = densify(rows, self.scenario.dim, self.options.max_step, self.options.max_angle)
        p = D[min(chk.first_collision, len(D) - 1), : self.scenario.dim]
        seg_d = point_segment_distance(p, W[:-1], W[1:])
        return int(np.argmin(seg_d)) if len(seg_d) else None
