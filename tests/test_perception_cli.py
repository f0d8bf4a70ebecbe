"""``retrieval perceive`` on a simulated scene (one PyBullet render, ~20 s) and its bad input."""

import json

import numpy as np
import pytest

from retrieval.cli import main


def test_perceive_cli_bad_noise_exits_2(tmp_path, capsys):
    code = main(["perceive", "--noise", "-1", "--json", str(tmp_path / "o.json")])
    assert code == 2
    err = capsys.readouterr().err
    assert "noise" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o.json").exists()


def test_perceive_cli_missing_output_dir_exits_2(tmp_path):
    assert main(["perceive", "--json", str(tmp_path / "nope" / "o.json")]) == 2


def test_perceive_cli_simulated_scene(tmp_path):
    pytest.importorskip("pybullet")
    out, png = tmp_path / "p.json", tmp_path / "p.png"
    # Superellipse prisms only: the accuracy asserted below is against superellipse truth.
    code = main(
        ["perceive", "--seed", "0", "--objects", "sq", "--json", str(out), "--png", str(png)]
    )
    assert code == 0
    data = json.loads(out.read_text())
    objs = data["result"]["objects"]
    assert data["result"]["status"] == "ok"
    assert len(data["truth"]) == 9
    ev = data["errors"]
    # Every object of this scene is visible: all found, none spurious, millimetre accurate.
    assert ev["missed"] == [] and ev["spurious"] == [] and len(objs) == 9
    assert np.median([m["center"] for m in ev["matches"]]) < 2e-3
    assert np.median([m["iou"] for m in ev["matches"]]) > 0.93
    for o in objs:
        assert o["sq"]["shape"] == "superellipse" and o["sq"]["a"] >= o["sq"]["b"]
    import cv2

    img = cv2.imread(str(png))
    assert img.shape == (480, 640, 3)
    # Fitted outlines are drawn in green on the grey depth image.
    green = (img[..., 1] > 200) & (img[..., 0] < 80) & (img[..., 2] < 80)
    assert green.sum() > 200
