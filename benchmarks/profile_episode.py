"""Profile one `retrieval episode` end to end: cProfile table, stage times, flame graph.

Runs the command in this process under cProfile (process start excluded: the interpreter is
already up; imports included) and prints

* the episode's own stage times (``report.json``) and the time outside ``run_episode``
  (imports, report, figure);
* where the time goes by kind (``tottime`` summed over functions: PyBullet physics, contact
  queries, IK, rendering, perception, planning, plotting, the rest);
* the top functions by own time and by cumulative time.

With ``--py-spy`` (``.venv/bin/pip install py-spy``) it also records the same command as a
separate process and writes a flame graph SVG, process start included.

Usage::

    .venv/bin/python benchmarks/profile_episode.py --tag after --py-spy
    .venv/bin/python benchmarks/profile_episode.py --seed 3 --video   # with the video's cost
    .venv/bin/python benchmarks/profile_episode.py --tag after --cpu  # CPU time (loaded machine)

Outputs go to ``benchmarks/profiles/``: ``episode_<scene>_<tag>.txt`` (the tables), ``.svg``
(the flame graph) and, with ``--prof``, ``.prof`` (for snakeviz or pstats).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# (kind, predicate on (file, function name)) in order; the first match wins.
KINDS = [
    ("physics (stepSimulation)", lambda f, n: n == "<built-in method pybullet.stepSimulation>"),
    (
        "contact queries (closest points, contacts, boxes)",
        lambda f, n: (
            n
            in (
                "<built-in method pybullet.getClosestPoints>",
                "<built-in method pybullet.getContactPoints>",
                "<built-in method pybullet.getAABB>",
            )
        ),
    ),
    (
        "IK (PyBullet solver, numpy chain)",
        lambda f, n: "calculateInverseKinematics" in n or f.endswith("robots/_ik.py"),
    ),
    ("rendering (getCameraImage)", lambda f, n: "getCameraImage" in n),
    ("other PyBullet calls", lambda f, n: "pybullet." in n),
    ("simulation Python (robots)", lambda f, n: "/robots/" in f),
    ("perception (incl. Numba dispatch)", lambda f, n: "/perception/" in f or "numba" in f),
    (
        "planning, geometry, validation",
        lambda f, n: (
            any(k in f for k in ("/retrieval/planning/", "/retrieval/geometry/"))
            or f.endswith("retrieval/validation.py")
        ),
    ),
    ("plotting (matplotlib)", lambda f, n: "matplotlib" in f or f.endswith("_plot.py")),
    ("imports (module loading)", lambda f, n: "importlib" in f or "marshal" in n or "_imp." in n),
]


def _kind_table(stats):
    totals = {}
    for (f, _line, name), (_cc, _nc, tt, _ct, _callers) in stats.stats.items():
        label = "rest"
        for k, pred in KINDS:
            if pred(f, name):
                label = k
                break
        totals[label] = totals.get(label, 0.0) + tt
    return sorted(totals.items(), key=lambda kv: -kv[1])


def _top(prof, key, n):
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats(key).print_stats(n)
    lines = buf.getvalue().splitlines()
    start = next((i for i, s in enumerate(lines) if s.strip().startswith("ncalls")), 0)
    return "\n".join(lines[start:])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=None, help="generated scene (default: default)")
    ap.add_argument("--video", action="store_true", help="record the video too")
    ap.add_argument("--tag", default="now", help="file name tag, e.g. before/after")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "profiles"))
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--py-spy", action="store_true", help="also write a py-spy flame graph")
    ap.add_argument("--prof", action="store_true", help="keep the raw cProfile file (.prof)")
    ap.add_argument(
        "--cpu",
        action="store_true",
        help="profile CPU time (time.process_time) instead of wall time: on a shared machine"
        " it is what the code itself costs",
    )
    args = ap.parse_args(argv)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = f"episode_{'default' if args.seed is None else f'seed{args.seed}'}_{args.tag}"
    work = Path(tempfile.mkdtemp(prefix="profile-episode-"))
    cli = ["episode", "--out", str(work)]
    if args.seed is not None:
        cli += ["--seed", str(args.seed)]
    if not args.video:
        cli.append("--no-video")

    t0 = time.perf_counter()
    c0 = time.process_time()
    prof = cProfile.Profile(time.process_time) if args.cpu else cProfile.Profile()
    prof.enable()
    from retrieval.cli import main as retrieval_main

    try:
        code = retrieval_main(cli)
    finally:
        prof.disable()
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    if args.prof:
        prof.dump_stats(out / f"{name}.prof")
    stats = pstats.Stats(prof)
    report = json.loads((work / "report.json").read_text())
    times = report.get("times", {})
    ex = report.get("execution") or {}

    lines = [f"# retrieval {' '.join(cli)}  (exit {code}; {'with' if args.video else 'no'} video)"]
    lines.append(
        f"wall in process (imports, episode, report, figure): {wall:.2f} s ({cpu:.2f} s CPU);"
        f" the tables below are {'CPU' if args.cpu else 'wall'} time"
    )
    stage = ", ".join(f"{k} {v:.2f}s" for k, v in times.items() if v is not None)
    lines.append(f"episode stages: {stage}")
    outside = wall - times.get("total", 0.0)
    lines.append(f"outside run_episode (imports, report, figure): {outside:.2f} s")
    if ex:
        sim_s, wall_s = ex.get("sim_time_s", 0.0), ex.get("wall_time_s", 0.0) or float("nan")
        extra = ex.get("extra") or {}
        steps = extra.get("physics_steps", ex.get("n_steps"))
        lines.append(
            f"execution: {sim_s:.2f} s simulated in {wall_s:.2f} s = {sim_s / wall_s:.1f}x real"
            f" time; {ex.get('n_waypoints')} waypoints, {steps} physics steps"
            f" ({extra.get('coarse_steps', 0)} coarse) for {ex.get('n_steps')} steps of 1/240 s;"
            f" {extra.get('kinematic_waypoints', 0)} kinematic waypoints"
        )
    lines.append(f"\n## own {'CPU' if args.cpu else 'wall'} time by kind (cProfile tottime)")
    total = sum(v for _, v in _kind_table(stats)) or 1.0
    for k, v in _kind_table(stats):
        lines.append(f"{v:8.2f} s  {100 * v / total:5.1f}%  {k}")
    lines.append(f"\n## top {args.top} by own time")
    lines.append(_top(prof, "tottime", args.top))
    lines.append(f"\n## top {args.top} by cumulative time")
    lines.append(_top(prof, "cumulative", args.top))
    text = "\n".join(lines) + "\n"
    (out / f"{name}.txt").write_text(text)
    print(text)

    if args.py_spy:
        spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
        svg = out / f"{name}.svg"
        cmd = [spy, "record", "-r", "100", "-o", str(svg), "--", sys.executable, "-m", "retrieval"]
        cmd += cli
        t1 = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, check=False, capture_output=True)
        print(
            f"py-spy flame graph ({time.perf_counter() - t1:.1f} s, process start included): {svg}"
        )
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
