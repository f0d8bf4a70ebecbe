"""The Ray backend on a private local Ray instance (offline): same per-seed outcomes as local.

Deselect with ``-k "not ray"`` where Ray cannot start; skipped when Ray is not installed.
"""

from __future__ import annotations

import pytest

from retrieval.episode import read_results, run_batch
from tests._fixtures_episode import FAKE_FN, SIZE

ray = pytest.importorskip("ray")


def _outcome(r):
    ex = r.get("execution") or {}
    return (r["success"], r["reason"], r.get("detail"), len(ex.get("contacts") or []))


@pytest.mark.slow
def test_ray_backend_gives_the_same_per_seed_outcomes_as_local(tmp_path):
    kw = {"image_size": list(SIZE)}
    run_batch(
        tmp_path / "local",
        episodes=2,
        seed=6,
        workers=2,
        episode_kwargs=kw,
        progress=False,
        timeout=900,
    )
    run_batch(
        tmp_path / "ray",
        episodes=2,
        seed=6,
        workers=2,
        backend="ray",
        episode_kwargs=kw,
        progress=False,
        timeout=900,
    )
    loc, rr = read_results(tmp_path / "local"), read_results(tmp_path / "ray")
    assert sorted(loc) == sorted(rr) == [6, 7]
    for s in loc:
        assert loc[s]["reason"] != "error", loc[s]["detail"]
        assert _outcome(loc[s]) == _outcome(rr[s])
        # Deterministic pipeline: the same plan on both backends.
        pl, pr = loc[s]["plan"], rr[s]["plan"]
        if pr.get("arc_length") is None:  # no plan on either backend (the outcomes agree)
            assert pl.get("arc_length") is None
        else:
            assert pl.get("arc_length") == pytest.approx(pr["arc_length"], rel=1e-9, abs=1e-12)


def test_ray_backend_records_a_crashed_task_as_one_failure(tmp_path):
    s = run_batch(
        tmp_path,
        episodes=3,
        seed=0,
        workers=2,
        backend="ray",
        episode_fn=FAKE_FN,
        episode_kwargs={"crash_seeds": [1]},
        progress=False,
        timeout=120,
    )
    recs = read_results(tmp_path)
    assert recs[1]["reason"] == "error" and "ray" in recs[1]["detail"]
    assert recs[2]["success"] and recs[0]["reason"] == "no_path"
    assert s["failure_reasons"] == {"error": 1, "no_path": 1}
