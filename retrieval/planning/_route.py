"""Route selection on the roadmap: widest first, then shortest among the wide enough.

The paper searches the roadmap for the shortest route, which is not the one with the highest
clearance: in 3D the shortest route often squeezes past an obstacle that a slightly longer
route clears widely. The planner instead takes the *bottleneck* clearance ``b*`` (the largest
value such that start and goal are joined by edges of clearance >= ``b*``), then the shortest
route among edges of clearance >= ``route_clearance * b*``. A link from the start or the goal
to the roadmap counts as infinitely wide when it keeps that endpoint's own clearance (no route
can do better there, and a tight start must not make every route look equal), and with its
own clearance when it passes closer to an obstacle than that. ``route_clearance = 1``
is the widest route (shortest among the widest), smaller values trade clearance for length,
0 is the paper's shortest route.

The bottleneck is read off a maximum spanning tree (the tree path between two nodes maximizes
the smallest edge on it), computed with SciPy on the edge arrays.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree

__all__ = ["bottleneck_clearance", "link_clearance"]


def link_clearance(a, b, c, ends):
    """The clearance the route search uses for edge ``(a, b)`` of clearance ``c``: ``c`` for a
    roadmap edge; for a link at an endpoint (``"s"``/``"g"``, clearances in ``ends``) ``inf``
    when it keeps at least that endpoint's own clearance, else ``c``."""
    own = min((ends[n] for n in (a, b) if n in ends), default=None)
    if own is None:
        return c
    return np.inf if c >= own else c


def bottleneck_clearance(H, hidden=(), ends=None):
    """Largest ``b`` such that ``"s"`` and ``"g"`` are joined in ``H`` by edges whose
    :func:`link_clearance` is >= ``b`` (edges in ``hidden`` are left out).

    Parameters
    ----------
    H : networkx.Graph
        Edges carry ``clearance`` (metres).
    hidden : set of (node, node)
    ends : dict, optional
        Clearance of the endpoint positions ``{"s": ..., "g": ...}``; default: endpoint
        links count as infinitely wide.

    Returns
    -------
    float
        ``-inf`` when start and goal are not joined at all.
    """
    ends = {"s": -np.inf, "g": -np.inf} if ends is None else ends
    index = {n: i for i, n in enumerate(H.nodes)}
    if "s" not in index or "g" not in index:
        return -np.inf
    rows, cols, clear = [], [], []
    for a, b, c in H.edges(data="clearance"):
        if (a, b) in hidden:
            continue
        rows.append(index[a])
        cols.append(index[b])
        clear.append(link_clearance(a, b, float(c), ends))
    if not rows:
        return -np.inf
    clear = np.asarray(clear)
    finite = np.isfinite(clear)
    top = float(clear[finite].max()) if finite.any() else 0.0
    # Minimum spanning tree of "top - clearance" (shifted to stay > 0: SciPy drops zero
    # weights) is a maximum spanning tree of the clearances.
    w = np.where(finite, top - clear, -1.0) + 2.0
    n = len(index)
    T = minimum_spanning_tree(coo_matrix((w, (rows, cols)), shape=(n, n)).tocsr())
    _, pred = breadth_first_order(T, index["s"], directed=False, return_predecessors=True)
    g = index["g"]
    if pred[g] < 0:
        return -np.inf
    best = np.inf
    v = g
    while v != index["s"]:
        u = int(pred[v])
        wt = max(T[u, v], T[v, u])
        if wt > 1.5:  # a roadmap edge (terminal links have weight 1: infinitely wide)
            best = min(best, top + 2.0 - wt)
        v = u
    # The shift and back lose the last bits: report a hair less, so that the bottleneck edge
    # itself passes a ">= b" test.
    return float(best) - 4.0 * np.finfo(float).eps * (abs(top) + 2.0)
