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

import numpy as np
from scipy.spatial import cKDTree

from retrieval.geometry import SQArray, gauge_local

__all__ = ["ClearanceField"]

_K = 3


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
            for i, s in enumerate(self.shapes):
                p = s.sample_boundary(_n_samples(s, spacing))
                pts.append(p)
                nrm.append(s.normals(p))
                ids.append(np.full(len(p), i))
            self.points = np.vstack(pts)
            self.normals_ = np.vstack(nrm)
            self.ids = np.concatenate(ids)
            self.tree = cKDTree(self.points)
            self.arr = SQArray.from_shapes(self.shapes)
            self.brad = np.array([s.bounding_radius for s in self.shapes])

    # -- obstacles ---------------------------------------------------------------------------
    def core_distance(self, points, cap=None, full_inside=True):
        """Estimated distance from each point to the nearest core (negative inside).

        Points farther than ``cap`` (default ``self.cap``) from every boundary sample get
        ``inf``: only small clearances matter to the planner, and capped queries are faster.
        ``full_inside``: gauge-test every obstacle whose bounding sphere holds the point (a point
        deep inside one obstacle may have another's boundary nearest); otherwise only the
        candidates whose tangent planes the point lies behind (enough for body samples, whose
        neighbours cross the boundary).

        Returns
        -------
        dist : ndarray, shape (n,)
        nearest : ndarray, shape (n,) int
            Index of the nearest obstacle (-1 without obstacles).
        """
        q = np.asarray(points, float).reshape(-1, self.dim)
        n = len(q)
        if self.m == 0 or n == 0:
            return np.full(n, np.inf), np.full(n, -1)
        k = min(_K, len(self.points))
        cap = self.cap if cap is None else cap
        e, j = self.tree.query(q, k=k, distance_upper_bound=cap)
        e, j = e.reshape(n, k), j.reshape(n, k)
        dist = np.full(n, np.inf)
        nearest = np.full(n, -1)
        # Candidates come sorted by distance: a point whose nearest sample is beyond the cap has
        # none (most body samples); only the others are worked on.
        rows = np.flatnonzero(j[:, 0] < len(self.points))
        ip = io = np.zeros(0, int)
        if rows.size:
            qr, e, j = q[rows], e[rows], j[rows]
            nr = len(rows)
            far = j >= len(self.points)
            j = np.where(far, 0, j)
            t = np.einsum("nkd,nkd->nk", qr[:, None] - self.points[j], self.normals_[j])
            t = np.where(far, np.inf, t)
            est = np.clip(t, 0.0, e)
            ob = np.where(far, -1, self.ids[j])
            same = ob[:, :, None] == ob[:, None, :]
            best = np.where(same, est[:, None, :], -np.inf).max(axis=2)
            kk = np.argmin(best, axis=1)
            dist[rows] = best[np.arange(nr), kk]
            nearest[rows] = ob[np.arange(nr), kk]
            if not full_inside:
                # Insideness: a point inside a convex obstacle lies behind the tangent plane of
                # every boundary sample of it, so only candidates with t < 0 need the (exact)
                # gauge test, once per (point, obstacle).
                neg = t < 0
                dup = np.any(np.tril(same, -1) & neg[:, None, :], axis=2)
                ip_, kk_ = np.nonzero(neg & ~dup)
                ip, io = rows[ip_], ob[ip_, kk_]
        if full_inside:
            # A point deep inside one obstacle may have another's boundary nearest (or none
            # within the cap): gauge-test every obstacle whose bounding sphere holds it.
            # |q - c|^2 one coordinate at a time: the (n, m, d) difference array and einsum
            # dominated large queries (and a BLAS product is slow on a busy machine).
            c = self.arr.center
            cd2 = np.square(q[:, :1] - c[None, :, 0])
            for k_ in range(1, self.dim):
                cd2 += np.square(q[:, k_ : k_ + 1] - c[None, :, k_])
            ip, io = np.nonzero(cd2 <= (self.brad**2)[None])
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
        return dist, nearest

    def nearest_normal(self, points):
        """Outward normal of the nearest obstacle boundary sample, shape (n, d) (zeros: none)."""
        q = np.asarray(points, float).reshape(-1, self.dim)
        if self.m == 0:
            return np.zeros_like(q)
        _, j = self.tree.query(q, k=1)
        return self.normals_[j]

    def wall_distance(self, points):
        q = np.asarray(points, float).reshape(-1, self.dim)
        return np.minimum(q - self.lower, self.upper - q).min(axis=1)

    def point_clearance(self, points, walls=True):
        """Clearance of the reduced (point) robot: distance to the grown obstacles and walls.

        Returns
        -------
        clear : ndarray, shape (n,)
            ``> 0`` where the shortest robot axis fits.
        nearest : ndarray, shape (n,) int
            Nearest obstacle index, or -1 where a wall is the nearest.
        """
        d, nearest = self.core_distance(points)
        c = d - self.radius
        if walls:
            w = self.wall_distance(points) - self.wall_radius
            nearest = np.where(w < c, -1, nearest)
            c = np.minimum(c, w)
        return c, nearest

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
                out[far] = np.minimum(out[far], self._body_walls(robot, P[far], R[far]))
            return out
        world = np.einsum("nij,kj->nki", R, robot.body_points) + P[:, None]
        flat = world.reshape(-1, self.dim)
        if self.m:
            d, _ = self.core_distance(flat, cap=robot.r_max, full_inside=False)
            # The true surface bulges out between body samples by up to their sagitta.
            body = (d.reshape(n, -1) - robot.body_sag[None]).min(axis=1)
            # Sharp obstacle features can poke in between body samples: test the obstacle's
            # own boundary samples near each pose against the body (gauge), and small
            # obstacles wholly inside the body by their centres.
            inside = self._samples_inside_body(robot, P, R) | self._centres_inside_body(robot, P, R)
            body = np.where(inside, -1.0, body)
        else:
            body = np.full(n, np.inf)
        lo = flat.reshape(n, -1, self.dim).min(axis=1) - self.lower
        hi = self.upper - flat.reshape(n, -1, self.dim).max(axis=1)
        wall = np.minimum(lo, hi).min(axis=1)
        return np.minimum(body, wall)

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
        js = np.concatenate([np.asarray(h, int) for h in hits])
        loc = np.einsum("nji,nj->ni", R[ip], self.points[js] - P[ip])
        eps = np.broadcast_to(robot.shape.eps_array, (len(ip), 2))
        g = gauge_local(loc / robot.shape.axes, eps)
        out[ip[g <= 1.0]] = True
        return out

    def _centres_inside_body(self, robot, P, R):
        cd = np.linalg.norm(P[:, None] - self.arr.center[None], axis=-1)
        ip, io = np.nonzero(cd <= robot.r_max)
        out = np.zeros(len(P), bool)
        if ip.size:
            loc = np.einsum("nji,nj->ni", R[ip], self.arr.center[io] - P[ip])
            eps = np.broadcast_to(robot.shape.eps_array, (len(ip), 2))
            g = gauge_local(loc / robot.shape.axes, eps)
            out[ip[g <= 1.0]] = True
        return out
