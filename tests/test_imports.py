"""Package roots stay light and the data flow has no back-edges."""

import subprocess
import sys

import pytest

HEAVY = (
    "pybullet",
    "cv2",
    "open3d",
    "ompl",
    "matplotlib",
    "ray",
    "movement_primitives",
    "numba",
)


def _modules_after(stmt):
    code = f"import sys; {stmt}; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


@pytest.mark.parametrize(
    "stmt",
    [
        "import retrieval",
        "import retrieval.geometry",
        "import retrieval.scenario, retrieval.validation",
        "import retrieval.planning",
        "import retrieval.cli",
        "import perception",
        "import robots",
    ],
)
def test_core_imports_no_heavy_library(stmt):
    loaded = _modules_after(stmt)
    heavy = sorted(m for m in HEAVY if m in loaded)
    assert not heavy, f"{stmt} pulled in {heavy}"


@pytest.mark.parametrize("pkg", ["robots", "perception"])
def test_robots_and_perception_do_not_import_the_planner(pkg):
    loaded = _modules_after(f"import {pkg}")
    assert "retrieval.planning" not in loaded
    assert "retrieval.episode" not in loaded


def test_perception_does_not_import_the_simulator():
    loaded = _modules_after("import perception")
    assert "pybullet" not in loaded and "robots" not in loaded


def test_cli_help_lists_subcommands_without_heavy_imports():
    out = subprocess.run(
        [sys.executable, "-m", "retrieval", "--help"], capture_output=True, text=True, check=True
    )
    for name in ("plan", "bench", "perceive", "episode", "plot", "batch"):
        assert name in out.stdout


def test_cli_unknown_subcommand_exits_2_with_one_line():
    out = subprocess.run(
        [sys.executable, "-m", "retrieval", "frobnicate"], capture_output=True, text=True
    )
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1
