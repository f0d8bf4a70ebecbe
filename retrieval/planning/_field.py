"""Fast clearance estimates from sampled obstacle boundaries (internal to the planner).

The exact certified distance (``retrieval.geometry``) costs about a millisecond per batch
iteration, far too slow for the thousands of roadmap samples a plan needs. Here every obstacle
boundary is sampled once with its outward normals and put in one KD-tree. The distance from a
point ``q`` to a convex obstacle is bracketed by its nearest boundary samples ``p_k``:

* upper bound ``|q - p_k|`` (a boundary point), and
* lower bound ``n_k . (q - p_k)`` (the tangent plane at ``p_k`` supports the convex set),

so the estimate (the lower bound clipped into the bracket) errs by second order in the sample
spacing. Insideness comes from the closed-form gauge. These are *estimates* used to prune and to
choose; the final path is always judged by :func:`retrieval.validation.check_path`.
"""

from __future__ import annotations

from itertools import chain

import numpy as np
from scipy.spatial import cKDTree

from retrieval.geometry import SQArray, gauge_local
from retrieval.geometry._superquadric import sample_boundaries
from retrieval.planning._prefilter import body_samples_near, centre_pairs, points_near
from retrieval.planning._voxels import _VoxelIndex

__all__ = ["ClearanceField"]

_K = 3
_VOXELS_FROM = 20000  # points x obstacles of a query batch
_COLUMNS_FROM = 200  # points with candidates: column-wise estimate from here on


def _n_samples(shape, spacing):
    ax = np.asarray(shape.axes, float)
    if shape.dim == 2:
        perim = np.pi * (3 * (ax[0] + ax[1]) - np.sqrt((3 * ax[0] + ax[1]) * (ax[0] + 3 * ax[1])))
        # Box-like shapes (small eps) have up to 4/pi the ellipse's perimeter.
        return int(np.clip(np.ceil(1.3 * perim / spacing), 32, 3000))
    area = 4 * np.pi * ((ax[0] * ax[1]) ** 1.6 + (ax[0] * ax[2]) ** 1.6 + (ax[1] * ax[2]) ** 1.6)
    area = (area / 3) ** (1 / 1.6) * 1.5
    return int(np.clip(np.ceil(area / spacing**2), 200, 6000))


class ClearanceField:
    """Distance estimates to a set of convex SQ cores, optionally grown by ``radius``.

    Parameters
    ----------
    shapes : sequence of SQ
        The cores (original obstacles for exact growth, or the paper-grown SQs).
    radius : float
        Subtracted from every core distance (exact Minkowski growth); 0 for paper growth.
    lower, upper : ndarray, shape (d,)
        Workspace box; walls count as obstacles for point clearances.
    wall_radius : float
        Subtracted from wall distances (the robot's shortest semi-axis + margin).
    spacing : float
        Target boundary sample spacing.
    cap : float
        Distances beyond ``cap`` are reported as ``inf``.
    """

    def __init__(self, shapes, radius, lower, upper, wall_radius, spacing, cap=np.inf):
        self.shapes = list(shapes)
        self.radius = float(radius)
        self.lower = np.asarray(lower, float)
        self.upper = np.asarray(upper, float)
        self.wall_radius = float(wall_radius)
        self.cap = float(cap)
        self.spacing = float(spacing)
        self.dim = len(self.lower)
        self.m = len(self.shapes)
        if self.m:
            pts, nrm, ids = [], [], []
            counts = [_n_samples(s, spacing) for s in self.shapes]
            for i, (s, p) in enumerate(
                zip(self.shapes, sample_boundaries(self.shapes, counts), strict=True)
            ):
                pts.append(p)
                nrm.append(s.normals(p))
                ids.append(np.full(len(p), i))
            self.points = np.vstack(pts)
            self.normals_ = np.vstack(nrm)
            self.ids = np.concatenate(ids)
            self.tree = cKDTree(self.points)
            self.arr = SQArray.from_shapes(self.shapes)
            self.brad = np.array([s.bounding_radius for s in self.shapes])
            self._voxel_index = None  # built on the first large query (see _voxels)

    @property
    def _voxels(self):
        if self._voxel_index is None:
            self._voxel_index = _VoxelIndex(self.points, self.arr.center, self.brad, self.cap)
        return self._voxel_index

    # -- obstacles ---------------------------------------------------------------------------
    def core_distance(self, points, cap=None, full_inside=True, *, known_far=None, probe=None):
        """Estimated distance from each point to the nearest core (negative inside).

        Points farther than ``cap`` (default ``self.cap``) from every boundary sample get
        ``inf``: only small clearances matter to the planner, and capped queries are faster.
        ``full_inside``: gauge-test every obstacle whose bounding sphere holds the point (a point
        deep inside one obstacle may have another's boundary nearest); otherwise only the
        candidates whose tangent planes the point lies behind (enough for body samples, whose
        neighbours cross the boundary).

        ``known_far`` (bool, shape (n,)): points the caller knows to have no boundary sample
        within ``cap`` (their KD-tree query is skipped). ``probe`` (> ``cap``): also return each
        point's distance to its nearest boundary sample where below ``probe`` (else ``inf``),
        which bounds that distance at nearby points (it is 1-Lipschitz); the other results are
        the same as without it.

        Returns
        -------
        dist : ndarray, shape (n,)
        nearest : ndarray, shape (n,) int
            Index of the nearest obstacle (-1 without obstacles).
        sample_dist : ndarray, shape (n,)
            Only with ``probe``.
        """
        q = np.asarray(points, float).reshape(-1, self.dim)
        n = len(q)
        if self.m == 0 or n == 0:
            out = np.full(n, np.inf), np.full(n, -1)
            return out if probe is None else (*out, np.full(n, np.inf))
        k = min(_K, len(self.points))
        cap = self.cap if cap is None else cap
        bound = cap if probe is None else max(cap, probe)
        mask = np.ones(n, bool) if known_far is None else ~np.asarray(known_far, bool)
        # The voxel index pays off on large batches only (its look-ups cost a few calls).
        vox = None
        if full_inside and n * self.m >= _VOXELS_FROM:
            vox = self._voxels.flat(q)
            mask &= self._voxels.may_be_near(vox, bound)
            ask = np.flatnonzero(mask)
            if np.isfinite(bound) and ask.size * self.m >= _VOXELS_FROM:
                # Sharper than the voxels: spheres, boxes and supporting planes per obstacle.
                mask[ask] = points_near(self, q[ask], bound, vox[ask])
        elif not full_inside and known_far is None:
            # Only the sample query needs the voxels here: look up the points still asked
            # (body samples come with the sharper box and plane tests done: no voxels then).
            sub = np.flatnonzero(mask)
            if sub.size * self.m >= _VOXELS_FROM:
                mask[sub] = self._voxels.may_be_near(self._voxels.flat(q[sub]), bound)
        if mask.all():
            e, j = self.tree.query(q, k=k, distance_upper_bound=bound)
            e, j = e.reshape(n, k), j.reshape(n, k)
        else:
            # The others have no sample within the cap: what the tree would answer for them.
            ask = np.flatnonzero(mask)
            e = np.full((n, k), np.inf)
            j = np.full((n, k), len(self.points))
            if ask.size:
                ea, ja = self.tree.query(q[ask], k=k, distance_upper_bound=bound)
                e[ask], j[ask] = ea.reshape(-1, k), ja.reshape(-1, k)
        sample_dist = None
        if probe is not None:
            sample_dist = e[:, 0].copy()
            # Exactly what a query bounded by the cap returns (neighbours closer than it).
            beyond = e >= cap
            e[beyond], j[beyond] = np.inf, len(self.points)
        dist = np.full(n, np.inf)
        nearest = np.full(n, -1)
        # Candidates come sorted by distance: a point whose nearest sample is beyond the cap has
        # none (most body samples); only the others are worked on.
        rows = np.flatnonzero(j[:, 0] < len(self.points))
        ip = io = np.zeros(0, int)
        if rows.size:
            res = self._sample_estimate(q[rows], e[rows], j[rows], behind=not full_inside)
            dist[rows], nearest[rows], neg = res
            if not full_inside:
                ip_, kk_ = np.nonzero(neg)
                ip, io = rows[ip_], self.ids[j[rows][ip_, kk_]]
        if full_inside:
            # A point deep inside one obstacle may have another's boundary nearest (or none
            # within the cap): gauge-test every obstacle whose bounding sphere holds it.
            # |q - c|^2 one coordinate at a time: the (n, m, d) difference array and einsum
            # dominated large queries (and a BLAS product is slow on a busy machine).
            c = self.arr.center
            if vox is None or self._voxels.sph_obs is None:
                ip, io = centre_pairs(q, c, self.brad)
            else:
                # Candidate pairs from the voxel index, then the same exact test on those only.
                ip, io = self._voxels.sphere_pairs(vox)
                cd2 = np.square(q[ip, 0] - c[io, 0])
                for k_ in range(1, self.dim):
                    cd2 += np.square(q[ip, k_] - c[io, k_])
                keep = cd2 <= np.square(self.brad)[io]
                ip, io = ip[keep], io[keep]
        if ip.size:
            loc = np.einsum("nij,ni->nj", self.arr.rotation[io], q[ip] - self.arr.center[io])
            g = gauge_local(loc / self.arr.axes[io], self.arr.eps[io])
            ins = g < 1.0
            if ins.any():
                pen = -(1.0 - g[ins]) * self.arr.axes[io[ins]].min(axis=1)
                pi, oi = ip[ins], io[ins]
                order = np.argsort(pen)[::-1]  # most negative written last
                dist[pi[order]] = np.minimum(dist[pi[order]], pen[order])
                deeper = dist[pi] == pen
                nearest[pi[deeper]] = oi[deeper]
        if probe is not None:
            return dist, nearest, sample_dist
        return dist, nearest

    def _sample_estimate(self, q, e, j, behind=True):
        """Distance estimate of points from their nearest boundary samples (see the module).

        ``e``, ``j`` (n, k): the tree's neighbour distances and indices (``len(points)``: none
        within the bound), at least one per point. Per obstacle among the candidates, the
        largest clipped tangent-plane bound; the estimate is the smallest of those (the first
        candidate's obstacle on ties). Column by column: the (n, k, k) same-obstacle arrays
        cost more than the tree query on large batches.

        Returns
        -------
        dist : ndarray, shape (n,)
        nearest : ndarray, shape (n,) int
        first_behind : ndarray, shape (n, k) bool, or None without ``behind``
            Candidates behind their tangent plane (``t < 0``) that are the first such of their
            obstacle: one gauge test per (point, obstacle) decides insideness.
        """
        k = e.shape[1]
        N = len(self.points)
        if len(q) < _COLUMNS_FROM:
            return self._sample_estimate_small(q, e, j, behind)
        est, ob, neg = [], [], []
        for c in range(k):
            jc = j[:, c]
            far = jc >= N
            jc = np.where(far, 0, jc)
            # The same einsum kernel as over (n, k, d): identical round-off.
            t = np.einsum("nd,nd->n", q - self.points[jc], self.normals_[jc])
            t = np.where(far, np.inf, t)
            est.append(np.clip(t, 0.0, e[:, c]))
            ob.append(np.where(far, -1, self.ids[jc]))
            neg.append(t < 0)
        dist = nearest = None
        first = []
        for a in range(k):
            best = est[a]
            dup = np.zeros(len(q), bool) if behind else None
            for b in range(k):
                if b != a:
                    same = ob[b] == ob[a]
                    best = np.where(same, np.maximum(best, est[b]), best)
                    if behind and b < a:
                        dup |= same & neg[b]
            if behind:
                first.append(neg[a] & ~dup)
            if a == 0:
                dist, nearest = best, ob[0]
            else:
                # argmin's first minimum: only a strictly smaller value replaces it.
                better = best < dist
                dist = np.where(better, best, dist)
                nearest = np.where(better, ob[a], nearest)
        return dist, nearest, (np.column_stack(first) if behind else None)

    def _sample_estimate_small(self, q, e, j, behind=True):
        """:meth:`_sample_estimate` as whole (n, k, k) arrays: fewer calls on small batches,
        the same values (the same operations element by element)."""
        N = len(self.points)
        far = j >= N
        j = np.where(far, 0, j)
        t = np.einsum("nkd,nkd->nk", q[:, None] - self.points[j], self.normals_[j])
        t = np.where(far, np.inf, t)
        est = np.clip(t, 0.0, e)
        ob = np.where(far, -1, self.ids[j])
        same = ob[:, :, None] == ob[:, None, :]
        best = np.where(same, est[:, None, :], -np.inf).max(axis=2)
        kk = np.argmin(best, axis=1)
        r = np.arange(len(q))
        if not behind:
            return best[r, kk], ob[r, kk], None
        neg = t < 0
        dup = np.any(np.tril(same, -1) & neg[:, None, :], axis=2)
        return best[r, kk], ob[r, kk], neg & ~dup

    def nearest_normal(self, points):
        """Outward normal of the nearest obstacle boundary sample, shape (n, d) (zeros: none)."""
        q = np.asarray(points, float).reshape(-1, self.dim)
        if self.m == 0:
            return np.zeros_like(q)
        _, j = self.tree.query(q, k=1)
        return self.normals_[j]

    def wall_distance(self, points):
        q = np.asarray(points, float).reshape(-1, self.dim)
        # Column by column: the same minimum without the (n, d) temporaries and axis reduction.
        out = np.minimum(q[:, 0] - self.lower[0], self.upper[0] - q[:, 0])
        for k in range(1, self.dim):
            out = np.minimum(out, np.minimum(q[:, k] - self.lower[k], self.upper[k] - q[:, k]))
        return out

    def point_clearance(self, points, walls=True, *, known_far=None, probe=None):
        """Clearance of the reduced (point) robot: distance to the grown obstacles and walls.

        ``known_far`` and ``probe`` as in :meth:`core_distance` (with ``probe`` the nearest
        sample distance is returned third).

        Returns
        -------
        clear : ndarray, shape (n,)
            ``> 0`` where the shortest robot axis fits.
        nearest : ndarray, shape (n,) int
            Nearest obstacle index, or -1 where a wall is the nearest.
        """
        res = self.core_distance(points, known_far=known_far, probe=probe)
        d, nearest = res[0], res[1]
        c = d - self.radius
        if walls:
            w = self.wall_distance(points) - self.wall_radius
            nearest = np.where(w < c, -1, nearest)
            c = np.minimum(c, w)
        return (c, nearest) if probe is None else (c, nearest, res[2])

    # -- robot body --------------------------------------------------------------------------
    def body_clearance(self, robot, positions, rotations, above=None):
        """Estimated clearance of the robot body at poses (negative: collision or outside).

        Parameters
        ----------
        robot : RobotModel
        positions : ndarray, shape (n, d)
        rotations : ndarray, shape (n, d, d)
        above : float, optional
            Only values up to ``above`` are needed exactly: a pose whose centre is so far from
            every obstacle that the whole body clears ``above`` gets that centre bound
            (``> above``) instead of the full body estimate.

        Returns
        -------
        ndarray, shape (n,)
        """
        P = np.asarray(positions, float)
        R = np.asarray(rotations, float)
        n = len(P)
        if n == 0:
            return np.zeros(0)
        bp = robot.body_points
        # Every body sample lies within ``rho`` of the centre (padded for round-off): a lower
        # bound on the sampled body's wall distance, so the walls are only evaluated where
        # they can be the minimum.
        rho = float(np.sqrt(np.einsum("kd,kd->k", bp, bp).max()))
        rho += 1e-9 * rho + 1e-12 * float(np.max(self.upper - self.lower))

        def wall_bound(Q):
            return np.minimum(Q - self.lower, self.upper - Q).min(axis=1) - rho

        if above is not None and self.m:
            # Every body point lies within r_max of the centre and the distance is 1-Lipschitz:
            # the centre's distance minus r_max bounds the body's (the slack absorbs the
            # estimate's sampling error). Only the remaining poses need the body samples.
            slack = robot.body_spacing + self.spacing
            reach = robot.r_max + max(float(above), 0.0) + 2.0 * slack
            dc, _ = self.core_distance(P, cap=reach)
            far = dc > reach
            out = np.empty(n)
            out[far] = np.minimum(dc[far], reach) - robot.r_max - slack  # > above
            near = ~far
            if near.any():
                # A centre inside an obstacle is a collision even when the whole body is.
                out[near] = np.minimum(self.body_clearance(robot, P[near], R[near]), dc[near])
            if far.any():
                # The walls can only lower a far pose's value where its centre is within the
                # body's radius of one (the others keep their centre bound exactly).
                fi = np.flatnonzero(far)
                fi = fi[wall_bound(P[fi]) < out[fi]]
                if fi.size:
                    out[fi] = np.minimum(out[fi], self._body_walls(robot, P[fi], R[fi]))
            return out
        world = np.einsum("nij,kj->nki", R, robot.body_points) + P[:, None]
        if self.m:
            # Sharp obstacle features can poke in between body samples: test the obstacle's
            # own boundary samples near each pose against the body (gauge), and small
            # obstacles wholly inside the body by their centres. Those poses are collisions
            # (-1) whatever their body samples say, so only the others query the samples.
            inside = self._samples_inside_body(robot, P, R) | self._centres_inside_body(robot, P, R)
            body = np.full(n, -1.0)
            out = np.flatnonzero(~inside)
            if out.size:
                flat = world[out].reshape(-1, self.dim)
                far = self._may_have_samples(P[out], R[out], robot.body_points, rho, robot.r_max)
                far = ~far.ravel()
                d, _ = self.core_distance(flat, cap=robot.r_max, full_inside=False, known_far=far)
                # The true surface bulges out between body samples by up to their sagitta.
                body[out] = (d.reshape(len(out), -1) - robot.body_sag[None]).min(axis=1)
        else:
            body = np.full(n, np.inf)
        # Only poses whose centre is within the body's radius of a wall can have the wall
        # as their minimum; the sampled wall distance is computed for those only.
        wi = np.flatnonzero(wall_bound(P) < body)
        if wi.size:
            pts = world[wi]
            lo = pts.min(axis=1) - self.lower
            hi = self.upper - pts.max(axis=1)
            body[wi] = np.minimum(body[wi], np.minimum(lo, hi).min(axis=1))
        return body

    def _may_have_samples(self, P, R, body, rho, bound):
        """Body samples that may have a boundary sample within ``bound``
        (:func:`~retrieval.planning._prefilter.body_samples_near`), shape (n_poses, n_body)."""
        return body_samples_near(self, P, R, body, rho, bound)

    def _body_walls(self, robot, P, R):
        world = np.einsum("nij,kj->nki", R, robot.body_points) + P[:, None]
        lo = world.min(axis=1) - self.lower
        hi = self.upper - world.max(axis=1)
        return np.minimum(lo, hi).min(axis=1)

    def _samples_inside_body(self, robot, P, R):
        out = np.zeros(len(P), bool)
        hits = self.tree.query_ball_point(P, robot.r_max)
        cnt = np.fromiter((len(h) for h in hits), int, len(hits))
        if cnt.sum() == 0:
            return out
        ip = np.repeat(np.arange(len(P)), cnt)
        js = np.fromiter(chain.from_iterable(hits), int, int(cnt.sum()))
        loc = np.einsum("nji,nj->ni", R[ip], self.points[js] - P[ip])
        eps = np.broadcast_to(robot.shape.eps_array, (len(ip), 2))
        g = gauge_local(loc / robot.shape.axes, eps)
        out[ip[g <= 1.0]] = True
        return out

    def _centres_inside_body(self, robot, P, R):
        ip, io = centre_pairs(P, self.arr.center, np.full(self.m, robot.r_max))
        out = np.zeros(len(P), bool)
        if ip.size:
            loc = np.einsum("nji,nj->ni", R[ip], self.arr.center[io] - P[ip])
            eps = np.broadcast_to(robot.shape.eps_array, (len(ip), 2))
            g = gauge_local(loc / robot.shape.axes, eps)
            out[ip[g <= 1.0]] = True
        return out
