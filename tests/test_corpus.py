"""The stored hard corpus (``benchmarks/corpus``): deterministic generator, loadable scenes,
witness paths that pass the independent dense check. Samples keep it well under a minute."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from retrieval.scenario import load_scenario
from retrieval.validation import check_path

CORPUS = Path(__file__).resolve().parent.parent / "benchmarks" / "corpus"
SCENES = CORPUS / "scenes"
WITNESSES = CORPUS / "witnesses"


def _generator():
    spec = importlib.util.spec_from_file_location("corpus_generate", CORPUS / "generate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _scene_files():
    return sorted(p for p in SCENES.glob("*.json") if p.name != "index.json")


def _every(items, n):
    """At most ``n`` items spread evenly over the list (deterministic)."""
    if len(items) <= n:
        return list(items)
    idx = np.linspace(0, len(items) - 1, n).round().astype(int)
    return [items[i] for i in idx]


def test_generator_is_deterministic_per_seed():
    gen = _generator()
    for fam in gen.FAMILIES:
        a = gen.generate_scene(0, fam, 1).to_dict()
        b = gen.generate_scene(0, fam, 1).to_dict()
        assert a == b, fam
    # A different seed gives a different scene.
    assert (
        gen.generate_scene(1, "random-2d", 0).to_dict()
        != gen.generate_scene(0, "random-2d", 0).to_dict()
    )


def test_stored_scenes_match_the_generator():
    gen = _generator()
    index = json.loads((SCENES / "index.json").read_text())
    for path in _every(_scene_files(), 20):
        stored = json.loads(path.read_text())
        m = stored["meta"]
        scn = gen.generate_scene(index["seed"], m["family"], m["index"])
        assert json.loads(json.dumps(scn.to_dict())) == stored, path.name


def test_every_stored_scene_loads_with_free_endpoints():
    gen = _generator()
    files = _scene_files()
    assert files, "no corpus scenes stored"
    n2 = n3 = hard = 0
    for path in files:
        scn = load_scenario(path)
        m = scn.meta
        assert {"family", "seed", "hard", "expected"} <= set(m), path.name
        assert m["expected"] in ("feasible", "infeasible", "unknown")
        n2 += scn.dim == 2
        n3 += scn.dim == 3
        hard += bool(m["hard"])
        if scn.dim == 3:
            assert len(scn.obstacles) <= 40, path.name
    # The composition the issue asks for.
    assert n2 + n3 >= 200 and n2 >= 150 and n3 >= 50 and hard >= 100
    # Start and goal collision-free (exact body clearance > 0) and inside the box, sampled.
    for path in _every(files, 40):
        assert gen.endpoints_ok(load_scenario(path), min_clearance=0.0), path.name


def test_stored_witness_paths_pass_the_dense_check():
    files = sorted(WITNESSES.glob("*.json")) if WITNESSES.exists() else []
    verified = []
    for w in files:
        rec = json.loads(w.read_text())
        if rec.get("verified"):
            verified.append((w, rec))
    if not verified:
        pytest.skip("no verified witnesses stored yet")
    two = [v for v in verified if v[1].get("dim") == 2]
    three = [v for v in verified if v[1].get("dim") == 3]
    for w, rec in _every(two, 14) + _every(three, 6):
        scn = load_scenario(SCENES / w.name)
        chk = check_path(scn, np.asarray(rec["poses"], float))
        assert chk.ok, (w.name, chk.reason)
        assert chk.min_body_clearance > 0.0
