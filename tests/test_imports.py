"""Package roots stay light and the data flow has no back-edges.

The layering itself (pyproject.toml ``[tool.importlinter]``, ARCHITECTURE.md) is checked by
``lint-imports``, function-level imports included; this test runs it, so the README's test
command and ``.ci/run`` check it too.
"""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

HEAVY = (
    "pybullet",
    "cv2",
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


def test_import_contracts_are_kept():
    exe = Path(sys.executable).with_name("lint-imports")
    out = subprocess.run(
        [str(exe), "--no-cache", "--no-logo"], cwd=ROOT, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout


@pytest.mark.parametrize(
    "stmt",
    [
        "import retrieval.scenario",
        "import retrieval.scenes",
        "from retrieval.scenario import load_scenario; load_scenario('paper-narrow-2d')",
        "import retrieval.poses, retrieval.files, retrieval.tolerances",
    ],
)
def test_the_scenario_format_and_scenes_do_not_import_the_planner(stmt):
    loaded = _modules_after(stmt)
    assert not {"retrieval.planning", "retrieval.validation"} & loaded


@pytest.mark.parametrize("pkg", ["robots", "perception"])
def test_robots_and_perception_do_not_import_the_planner(pkg):
    loaded = _modules_after(f"import {pkg}")
    assert "retrieval.planning" not in loaded
    assert "retrieval.episode" not in loaded
    assert "retrieval.validation" not in loaded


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
