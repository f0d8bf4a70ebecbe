"""Bridges through tunnels the roadmap does not enter (retrieval/planning/_bridge.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from retrieval.planning import plan
from retrieval.planning._bridge import find_bridges
from retrieval.scenario import load_scenario
from tests._fixtures_planning import independent_check_3d, tunnel_scene

CORPUS_SCENES = Path(__file__).resolve().parent.parent / "benchmarks" / "corpus" / "scenes"


def test_tunnel_through_merged_blocks_is_crossed_by_a_bridge():
    scn = tunnel_scene()
    roadmap_only = plan(scn, escalate=False)
    assert not roadmap_only.ok  # no Voronoi edge enters the tunnel
    p = plan(scn, time_limit=30.0)
    assert p.ok, p.message
    assert p.details["stage"] == "bridges"
    ok, why = independent_check_3d(scn, p.poses)
    assert ok, why
    # It went through the tunnel: some pose is inside the wall's slab.
    assert np.any((p.poses[:, 0] > 5.5) & (p.poses[:, 0] < 6.3))


def test_bridge_is_centred_level_and_along_the_tunnel():
    scn = tunnel_scene()
    bridges = find_bridges(scn)
    assert bridges
    b = bridges[0]
    centre = b[1]
    # Inside the tunnel (y 2.2 +- 0.247, z 1.6 +- 0.104), long axis along x, level.
    assert 5.5 <= centre[0] <= 6.3
    assert abs(centre[1] - 2.2) < 0.247 - 0.19 and abs(centre[2] - 1.6) < 0.104 - 0.08
    R = Rotation.from_quat(centre[3:]).as_matrix()
    assert abs(abs(R[0, 0]) - 1.0) < 1e-9 and abs(abs(R[2, 2]) - 1.0) < 1e-9
    # Both exits outside the wall, on either side.
    assert min(b[0][0], b[2][0]) < 5.5 and max(b[0][0], b[2][0]) > 6.3
    ok, why = independent_check_3d(scn.replace(start=tuple(b[0]), goal=tuple(b[2])), b)
    assert ok, why


@pytest.mark.parametrize("slack", [0.95])
def test_no_bridge_through_a_tunnel_narrower_than_the_body(slack):
    assert find_bridges(tunnel_scene(slack)) == []


@pytest.mark.parametrize("name", ["tunnel-3d-007", "tunnel-3d-000"])
def test_corpus_tunnel_is_solved_not_timed_out(name):
    # These ended in time_limit before the bridges stage (no roadmap edge enters a tunnel,
    # RRT-Connect found none in 10 s, the lattice ran out of cells).
    scn = load_scenario(CORPUS_SCENES / f"{name}.json")
    p = plan(scn, time_limit=60.0)
    assert p.ok, p.message
    assert p.details["stage"] == "bridges"
    ok, why = independent_check_3d(scn, p.poses)
    assert ok, why
