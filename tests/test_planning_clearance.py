"""The roadmap keeps the paper's promise of clearance: widest route, no stage lowers it."""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import pytest

from retrieval.errors import ValidationError
from retrieval.planning import builtin_scenario, plan
from retrieval.planning._route import bottleneck_clearance
from tests._fixtures_planning import random_scene_2d, random_scene_3d


def test_widest_route_beats_the_shortest_route_in_3d():
    # common-3d: the shortest roadmap route squeezes past an obstacle (0.1 m body clearance);
    # a route a few metres longer clears everything by more than 1.4 m.
    scn = builtin_scenario("common-3d")
    shortest = plan(scn, route_clearance=0.0)
    widest = plan(scn)
    assert shortest.ok and widest.ok
    assert widest.min_distance > shortest.min_distance + 0.5
    assert widest.details["stage"] == "roadmap"


@pytest.mark.parametrize("dim,seed", [(2, s) for s in range(6)] + [(3, s) for s in range(6)])
def test_shortcuts_and_smoothing_never_lower_the_raw_route_clearance(dim, seed):
    scn = random_scene_2d(seed, 8) if dim == 2 else random_scene_3d(seed, 10)
    raw = plan(scn, smoothing=False, shortcut=False, escalate=False)
    full = plan(scn, escalate=False)
    if not raw.ok:
        pytest.skip("the roadmap alone finds no route here")
    assert full.ok
    # Both minima are certified to within certified_tol each.
    tol = 2.0 * full.check.certified_tol
    assert full.min_distance >= raw.min_distance - tol


def _brute_bottleneck(G, ends):
    best = -np.inf
    for path in nx.all_simple_paths(G, "s", "g"):
        cs = []
        for a, b in itertools.pairwise(path):
            c = G.edges[a, b]["clearance"]
            own = min([ends[n] for n in (a, b) if n in ends], default=None)
            cs.append(np.inf if own is not None and c >= own else c)
        best = max(best, min(cs))
    return best


@pytest.mark.parametrize("seed", range(25))
def test_bottleneck_clearance_equals_brute_force_over_simple_paths(seed):
    rng = np.random.default_rng(seed)
    G = nx.gnm_random_graph(7, 12, seed=seed)
    G = nx.relabel_nodes(G, {0: "s", 1: "g"})
    for a, b in G.edges:
        G.edges[a, b]["clearance"] = float(rng.uniform(0.0, 1.0))
    ends = {"s": float(rng.uniform(0, 1)), "g": float(rng.uniform(0, 1))}
    want = _brute_bottleneck(G, ends) if nx.has_path(G, "s", "g") else -np.inf
    got = bottleneck_clearance(G, (), ends)
    assert got == pytest.approx(want, abs=1e-12) if np.isfinite(want) else got == want


@pytest.mark.parametrize("bad", [1.5, -0.1, True, "1"])
def test_route_clearance_outside_0_1_is_a_named_error(bad):
    with pytest.raises(ValidationError) as e:
        plan("t-block-2d", route_clearance=bad)
    assert e.value.field == "route_clearance"
