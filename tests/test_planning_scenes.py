"""Built-in scenes: success with the exact check, the paper's behaviours and beyond-paper cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from retrieval.planning import BUILTIN_SCENARIOS, REASONS, builtin_scenario, plan
from retrieval.validation import check_path, densify
from tests._fixtures_planning import independent_check_2d

SCENES_2D = ["paper-narrow-2d", "t-block-2d", "u-block-2d", "maze-2d"]
SCENES_3D = ["pillars-3d", "trap-3d", "common-3d", "complex-3d"]


@pytest.fixture(scope="module")
def plans():
    cache = {}

    def get(name, **kw):
        key = (name, tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = plan(builtin_scenario(name), **kw)
        return cache[key]

    return get


def test_builtin_names_cover_the_issue():
    expected = set(SCENES_2D + SCENES_3D + ["blocked-gap-2d"])
    assert expected <= set(BUILTIN_SCENARIOS)


@pytest.mark.parametrize("name", SCENES_2D + SCENES_3D)
def test_builtin_scene_succeeds_and_validates(plans, name):
    p = plans(name)
    assert p.status == "success", p.message
    chk = check_path(p.scenario, p.poses, max_step=1e-3 if p.scenario.dim == 2 else 0.02)
    assert chk.ok, chk.reason
    assert p.min_distance > 0
    assert np.allclose(p.poses[0], p.scenario.start, atol=1e-9)
    assert np.allclose(p.poses[-1, : p.scenario.dim], p.scenario.goal_position, atol=1e-9)


@pytest.mark.parametrize("name", SCENES_2D)
def test_builtin_2d_passes_independent_check(plans, name):
    p = plans(name)
    ok, why = independent_check_2d(p.scenario, p.poses, n_boundary=200, step=2e-3)
    assert ok, why


def test_pillars_drone_tilts_through_the_one_passable_gap(plans):
    p = plans("pillars-3d")
    assert p.ok, p.message
    scn = p.scenario
    P = densify(p.poses, 3, 0.05, 0.05)  # the path as flown, not just its vertices
    # Inside the pillar slab (x within the pillars' 9..11 m) the centre is in the 0.8 m gap
    # between pillars 1 and 2 (y in 5.6..6.4) ...
    inside = (P[:, 0] > 9.2) & (P[:, 0] < 10.8)
    assert inside.any()
    assert np.all((P[inside, 1] > 5.6) & (P[inside, 1] < 6.4))
    # ... and the drone's shortest body axis (local z, 0.2 m) points across the gap (y), not up:
    # it has rolled away from its level start attitude by about 90 degrees.
    short = Rotation.from_quat(P[inside, 3:]).as_matrix()[:, :, 2]
    assert np.all(np.abs(short[:, 1]) > 0.9), np.abs(short[:, 1]).min()
    assert np.all(np.abs(short[:, 2]) < 0.45)
    start_short = Rotation.from_quat(scn.start[3:]).as_matrix()[:, 2]
    assert abs(start_short[2]) > 0.99


def test_u_block_start_inside_succeeds(plans):
    p = plans("u-block-2d")
    assert p.ok, p.message
    # the start really is inside the U: between the walls, above the bottom, below the rims
    x, y = p.scenario.start_position
    assert 0.185 < x < 0.315 and 0.13 < y < 0.30
    assert [0, 1, 2] in p.diagram.clusters


def test_maze_cluster_cells_roadmap_fails_and_the_complete_stage_solves_it(plans):
    ours = plans("maze-2d")
    assert ours.ok, ours.message
    assert ours.details["stage"] == "roadmap"
    paper = plans("maze-2d", cluster_cells="cluster")
    # The paper's construction: merged walls form two non-convex clusters; their two cells'
    # shared boundary does not follow the corridors, so no roadmap route exists. The lattice
    # stage behind the roadmap finds the path anyway.
    assert len(paper.diagram.clusters) == 2
    assert paper.details["roadmap_failure"]["reason"] in REASONS
    assert paper.ok and paper.details["stage"] == "lattice"
    assert check_path(paper.scenario, paper.poses).ok


def test_blocked_gap_is_a_certified_failure_naming_the_gap(plans):
    p = plans("blocked-gap-2d")
    assert p.status == "failure"
    assert p.reason == "passage_too_narrow"
    assert p.details["stage"] == "certificate"
    cert = p.details["certificate"]
    assert cert["obstacles"] == [0, 1]
    assert "obstacles 0, 1" in p.message and "20.0 mm" in p.message
    gaps = cert["gaps"]
    assert gaps and abs(gaps[0]["width"] - 0.015) < 5e-4


def test_paper_growth_option_runs_and_validates(plans):
    p = plans("t-block-2d", growth="paper")
    assert p.status in ("success", "failure")
    if p.ok:
        assert check_path(p.scenario, p.poses).ok
