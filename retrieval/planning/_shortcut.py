"""Certified shortcuts of a path: the lattice's and the sampling stage's paths made short.

Each candidate segment is densified and accepted only when neighbouring poses' certified
clearance bounds (:func:`retrieval.planning._cspace.lower_bound_clearance`) sum above the body
displacement between them, so a shortcut path stays collision-free with the same certificate
as a lattice move.
"""

from __future__ import annotations

import time

import numpy as np

from retrieval.planning._cspace import lower_bound_clearance
from retrieval.validation import densify

__all__ = ["shortcut_path"]

# Shortcuts are screened with a coarse bound (few uniform directions, plus the face normals
# and axes, exact for box-like shapes); one that misses its certificate by more than
# _REFINE_WORTH times the shortest semi-axis is rejected without the refined bound (which gains
# less than that on the scenes measured), a nearer miss is decided by the refined bound.
_COARSE_DIRS = 16
_REFINE_WORTH = 0.25


def shortcut_path(scenario, rows, spacing, deadline=None, margin=0.0):
    """Greedy shortcuts of a lattice path, each certified like a lattice move.

    A candidate segment is densified (translation steps <= ``spacing / 2``, rotation steps
    moving no body point more than ``spacing / 2``) and accepted when every pair of neighbouring
    poses has lower-bound clearances summing above the body displacement between them (plus
    twice ``margin``). From each kept row, the candidate ends are tested in batches (one bound
    evaluation per batch): far ends first, then the ends between the farthest success and the
    first failure beyond it.

    Parameters
    ----------
    rows : ndarray, shape (n, 3) or (n, 7)
        A lattice path (consecutive rows are certified moves).

    Returns
    -------
    ndarray, shape (k, 3) or (k, 7), a subsequence of ``rows``.
    """
    dim = scenario.dim
    rb = scenario.robot.bounding_radius
    r_min = float(np.min(scenario.robot.axes))
    step = spacing / 2.0
    angle = step / rb

    def ok_many(i, js):
        """Which of the segments ``rows[i] -> rows[j]`` are certified."""
        Ds = [densify(rows[[i, j]], dim, step, angle) for j in js]
        D = np.concatenate(Ds)
        seg = np.repeat(np.arange(len(js)), [len(d) for d in Ds])
        same = seg[1:] == seg[:-1]
        move = np.linalg.norm(np.diff(D[:, :dim], axis=0), axis=1)
        if dim == 2:
            turn = np.abs(np.diff(D[:, 2]))
        else:
            Q = D[:, 3:] / np.linalg.norm(D[:, 3:], axis=1, keepdims=True)
            turn = 2.0 * np.arccos(np.clip(np.abs(np.sum(Q[1:] * Q[:-1], axis=1)), 0.0, 1.0))
        need = move + rb * turn + 2.0 * margin
        g = lower_bound_clearance(scenario, D, n_dirs=_COARSE_DIRS, refine=False)
        worst = _segment_min(g[1:] + g[:-1] - need, seg[1:], same, len(js))
        # Near misses get the refined (tighter) bound; clear failures are not worth it.
        redo = (worst <= 0) & (worst >= -_REFINE_WORTH * r_min)
        if redo.any():
            sel = redo[seg]
            g2 = np.full(len(D), -np.inf)
            g2[sel] = lower_bound_clearance(scenario, D[sel])
            worst2 = _segment_min(g2[1:] + g2[:-1] - need, seg[1:], same, len(js))
            worst = np.where(redo, worst2, worst)
        return worst > 0

    # Straight runs of lattice moves are certified as a whole (every node on them is): keep
    # only the rows where the move changes, and treat each run as one certified segment.
    step_dir = np.diff(rows, axis=0)
    step_dir /= np.maximum(np.abs(step_dir).max(axis=1, keepdims=True), 1e-300)
    turn_at = np.flatnonzero(np.any(np.abs(np.diff(step_dir, axis=0)) > 1e-9, axis=1)) + 1
    rows = rows[np.r_[0, turn_at, len(rows) - 1]]
    n = len(rows)
    out, i = [0], 0
    while i < n - 1:
        if deadline is not None and time.perf_counter() > deadline:
            out.extend(range(i + 1, n))
            break
        good, bad, k = i + 1, n, 1
        while good < n - 1:  # far ends in growing batches, up to the first failure
            far = np.unique(np.minimum(i + 2 ** np.arange(k, k + 3), n - 1))
            far = far[far > good]
            res = ok_many(i, far)
            if not res.all():
                first_fail = int(np.argmin(res))
                good = int(far[:first_fail].max()) if first_fail else good
                bad = int(far[first_fail])
                break
            good = int(far.max())
            k += 3
        for _ in range(2):  # then between the last success and the first failure
            if bad - good <= 1:
                break
            mid = np.unique(np.linspace(good, bad, 7)[1:-1].astype(int))
            mid = mid[(mid > good) & (mid < bad)]
            res = ok_many(i, mid)
            if res.any():
                good = int(mid[res].max())
            fails = mid[~res & (mid > good)]
            bad = int(fails.min()) if len(fails) else bad
        out.append(good)
        i = good
    return rows[np.array(out)]


def _segment_min(vals, seg, same, n):
    """Minimum of ``vals`` per segment id (entries where ``same`` is False straddle two
    segments and are ignored); +inf for a segment without entries."""
    out = np.full(n, np.inf)
    np.minimum.at(out, seg[same], vals[same])
    return out
