"""Conservative voxel look-ups for the clearance field (internal to the planner).

Split from ``_field`` (which imports :class:`_VoxelIndex` from here); every answer is a
superset of the exact one, so the field's results do not depend on it.
"""

from __future__ import annotations

import numpy as np


class _VoxelIndex:
    """Conservative voxel look-ups that let :meth:`ClearanceField.core_distance` skip work.

    Most query points (roadmap edge samples) have no boundary sample within the cap, yet a
    KD-tree query costs about as much for them as for the others; and the bounding-sphere test
    of every point against every obstacle is a dense (points x obstacles) pass. A grid of
    voxels of size ``s`` over the samples (dilated by the cap) and the bounding spheres answers
    both conservatively: a point whose voxel is ``far`` has no sample closer than ``cap``
    (the voxel and every occupied one differ by more than ``cap / s`` voxels in a coordinate),
    and the obstacles listed for a voxel include every bounding sphere that meets it. Exact
    tests follow on what remains, so results are the same as without the index.
    """

    MAX_VOXELS = 1 << 18
    MAX_SPHERE_ENTRIES = 1 << 21

    def __init__(self, points, centres, radii, cap):
        d = points.shape[1]
        finite = bool(np.isfinite(cap)) and cap > 0
        lo = (centres - radii[:, None]).min(axis=0)
        hi = (centres + radii[:, None]).max(axis=0)
        if finite:
            lo = np.minimum(lo, points.min(axis=0) - cap)
            hi = np.maximum(hi, points.max(axis=0) + cap)
        # A margin for round-off: nothing near the box edges may fall outside the grid.
        pad = 1e-6 * float((hi - lo).max()) + 1e-12
        lo, hi = lo - pad, hi + pad
        ext = float((hi - lo).max())
        # A few voxels per boundary sample: a finer grid costs more to build than it saves.
        nvox = min(self.MAX_VOXELS, max(4096, 8 * len(points)))
        s = max(ext / nvox ** (1.0 / d), 1e-12)
        if finite:
            # Just above cap / j: the dilation below then reaches j voxels, cap + 1e-6 cap.
            s = max(s, cap * (1.0 + 1e-6) / max(1, int(round(cap / s))))
        self.lo, self.s = lo, s
        self.shape = (np.floor((hi - lo) / s).astype(int) + 1).clip(1)
        self.finite_cap = cap if finite else None
        self.occ = None
        self._near = {}
        if finite:
            self.occ = np.zeros(self.shape, bool)
            idx, _ = self._index(points)
            self.occ[tuple(idx.T)] = True
        # Voxels of each bounding sphere's box, as (voxel, obstacle) lists sorted by voxel.
        # Many large spheres: the dense test is as cheap (then ``sphere_pairs`` is unavailable).
        self._centres, self._radii = centres, radii
        self.sph_obs, self.sph_start = self._lists(radii) or (None, None)
        self._reach = {}

    def _lists(self, radii):
        a, _ = self._index(self._centres - radii[:, None], clip=True)
        b, _ = self._index(self._centres + radii[:, None], clip=True)
        dims = b - a + 1
        size = np.prod(dims, axis=1)
        if size.sum() > self.MAX_SPHERE_ENTRIES:
            return None
        return self._sphere_lists(a, dims, size)

    def _sphere_lists(self, a, dims, size):
        d = len(dims[0])
        obs = np.repeat(np.arange(len(a)), size)
        rest = np.arange(int(size.sum())) - np.repeat(np.cumsum(size) - size, size)
        cell = np.empty((len(obs), d), int)
        for k in range(d - 1, -1, -1):
            dk = dims[obs, k]
            cell[:, k] = a[obs, k] + rest % dk
            rest //= dk
        vox = np.ravel_multi_index(tuple(cell.T), self.shape)
        order = np.argsort(vox, kind="stable")  # obstacles stay ascending within a voxel
        counts = np.bincount(vox, minlength=int(np.prod(self.shape)))
        return obs[order], np.concatenate([[0], np.cumsum(counts)])

    def _index(self, q, clip=False):
        idx = np.floor((q - self.lo) / self.s).astype(int)
        inside = np.all((idx >= 0) & (idx < self.shape), axis=1)
        if clip:
            idx = np.clip(idx, 0, self.shape - 1)
        return idx, inside

    def flat(self, q):
        """Flat voxel index of each point (-1 outside the grid)."""
        idx, inside = self._index(q)
        out = np.full(len(q), -1)
        if inside.any():
            out[inside] = np.ravel_multi_index(tuple(idx[inside].T), self.shape)
        return out

    def _near_mask(self, cap):
        # Cube dilation: a voxel more than ``reach`` voxels from every occupied one in some
        # coordinate is more than ``reach * s > cap`` from every sample (1e-9: round-off).
        reach = int(np.floor(cap / self.s * (1.0 + 1e-9))) + 1
        if reach not in self._near:
            if len(self._near) > 8:
                self._near.clear()
            near = self.occ
            for ax in range(near.ndim):
                near = _dilate_axis(near, reach, ax)
            self._near[reach] = near.ravel()
        return self._near[reach]

    def may_be_near(self, flat, cap):
        """Points that may have a boundary sample closer than ``cap`` (all when unknown)."""
        if self.occ is None or not np.isfinite(cap):
            return np.ones(len(flat), bool)
        near = self._near_mask(cap)[np.maximum(flat, 0)]
        # Outside the grid nothing is within the grid's own cap of a sample.
        return np.where(flat >= 0, near, not cap <= self.finite_cap)

    def sphere_pairs(self, flat):
        """``(point, obstacle)`` candidate pairs, sorted by point then obstacle."""
        return _pairs(flat, self.sph_obs, self.sph_start)

    def reach_pairs(self, flat, reach):
        """Like :meth:`sphere_pairs` for the spheres grown by ``reach``: every pair whose
        grown sphere holds the point, for points in the grid (``flat >= 0``); None when the
        lists would be too large."""
        # Round the reach up to 1/16 voxel: callers pad it by a round-off term that varies
        # with each batch, and an exact key rebuilt the lists on every call (a larger reach
        # only adds candidates, so the pairs stay a superset).
        q = self.s / 16.0
        key = float(np.ceil(reach / q) * q)
        if key not in self._reach:
            if len(self._reach) > 8:
                self._reach.clear()
            self._reach[key] = self._lists(self._radii + key)
        lists = self._reach[key]
        return None if lists is None else _pairs(flat, *lists)


def _pairs(flat, obs, start):
    ok = flat >= 0
    f = np.where(ok, flat, 0)
    a = start[f]
    cnt = np.where(ok, start[f + 1] - a, 0)
    ip = np.repeat(np.arange(len(flat)), cnt)
    first = np.cumsum(cnt) - cnt
    io = obs[np.arange(int(cnt.sum())) - np.repeat(first - a, cnt)]
    return ip, io


def _dilate_axis(mask, reach, axis):
    """Boolean dilation of ``mask`` by ``reach`` cells both ways along ``axis``."""
    n = mask.shape[axis]
    c = np.cumsum(mask, axis=axis, dtype=np.int32)
    zero = np.zeros_like(np.take(c, [0], axis=axis))
    c = np.concatenate([zero, c], axis=axis)
    i = np.arange(n)
    hi = np.take(c, np.minimum(i + reach + 1, n), axis=axis)
    lo = np.take(c, np.maximum(i - reach, 0), axis=axis)
    return hi > lo
