"""Planner timing over the built-in scenes: medians of the full plan and of every stage.

Run: ``.venv/bin/python benchmarks/bench_planner.py [--repeats N] [--scenes a,b]``.
Targets (issue 3): 2D full plan <= 10 ms, 3D <= 30 ms. The table names the slowest stage.

``--baseline DIR`` also times a copy of the package (``DIR/retrieval``, e.g. the code before a
change copied to /tmp) in the same run: per scene, a subprocess importing it from ``DIR`` and one
importing the working tree alternate (``--rounds N`` times, the order flipping every round), and
the table gives both medians over all their repeats and their ratio (on a shared, busy machine
only such same-run ratios are comparable).
"""

from __future__ import annotations

import argparse
import statistics
import time

from retrieval.planning import BUILTIN_SCENARIOS, builtin_scenario, plan

TARGET_MS = {2: 10.0, 3: 30.0}


def _measure(names, repeats):
    rows = []
    for name in names:
        scn = builtin_scenario(name)
        plan(scn)  # warm-up (imports, caches)
        totals, cpus, stages, status = [], [], {}, None
        for _ in range(repeats):
            t, c = time.perf_counter(), time.process_time()
            p = plan(scn)
            totals.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c)
            status = p.status if p.ok else f"{p.status}:{p.reason}"
            for k, v in p.timing_s.items():
                if k not in ("total", "build_total"):
                    stages.setdefault(k, []).append(v)
        rows.append(_summary(name, scn.dim, status, totals, cpus, stages))
    return rows


def _summary(name, dim, status, totals, cpus, stages):
    """Medians (ms) of raw per-run seconds: totals, CPU times and every stage."""
    med = {k: statistics.median(v) * 1e3 for k, v in stages.items()}
    slow = max(med, key=med.get)
    return {
        "name": name,
        "dim": dim,
        "status": status,
        "total": statistics.median(totals) * 1e3,
        "cpu": statistics.median(cpus) * 1e3,
        "no_val": statistics.median(totals) * 1e3 - med.get("validate", 0.0),
        "slow": slow,
        "stages": med,
        "raw": {"totals": totals, "cpus": cpus, "stages": stages},
    }


def _subprocess_rows(name, repeats, src):
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([src, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    out = subprocess.run(
        [sys.executable, __file__, "--scenes", name, "--repeats", str(repeats), "--emit-json"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def _compare(names, repeats, baseline, rounds=1):
    import os

    print(
        f"baseline {baseline} vs working tree, {repeats} repeats x {rounds} rounds, "
        "alternating per scene (the order flips every round)"
    )
    print(
        f"{'scene':18s} {'base ms':>8s} {'new ms':>8s} {'ratio':>6s} {'base cpu':>9s}"
        f" {'new cpu':>8s} {'ratio':>6s} {'load':>5s}  new slowest stage"
    )
    src = {"base": os.path.abspath(baseline), "new": None}
    for name in names:
        load = os.getloadavg()[0]
        runs = {"base": [], "new": []}
        for r in range(rounds):
            for tag in ("base", "new") if r % 2 == 0 else ("new", "base"):
                (row,) = _subprocess_rows(name, repeats, src[tag])
                runs[tag].append(row)
        if runs["base"][0]["package"] == runs["new"][0]["package"]:
            raise SystemExit(f"--baseline {baseline}: the same package was imported twice")
        b, n = (_merge_rows(runs[t]) for t in ("base", "new"))
        print(
            f"{name:18s} {b['total']:8.1f} {n['total']:8.1f} {n['total'] / b['total']:6.2f}"
            f" {b['cpu']:9.1f} {n['cpu']:8.1f} {n['cpu'] / b['cpu']:6.2f} {load:5.1f}"
            f"  {n['slow']} ({n['stages'][n['slow']]:.1f} ms)"
            f" status base {b['status']}, new {n['status']}"
        )
        keys = sorted(set(b["stages"]) | set(n["stages"]))
        print(
            "   stage ms base/new: "
            + ", ".join(
                f"{k} {b['stages'].get(k, 0.0):.1f}/{n['stages'].get(k, 0.0):.1f}" for k in keys
            )
        )


def _merge_rows(rows):
    """One summary over the runs of several rounds (medians over all their repeats)."""
    totals = [t for r in rows for t in r["raw"]["totals"]]
    cpus = [c for r in rows for c in r["raw"]["cpus"]]
    stages = {}
    for r in rows:
        for k, v in r["raw"]["stages"].items():
            stages.setdefault(k, []).extend(v)
    return _summary(rows[0]["name"], rows[0]["dim"], rows[0]["status"], totals, cpus, stages)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scenes", default=",".join(BUILTIN_SCENARIOS))
    ap.add_argument("--baseline", metavar="DIR", help="directory holding a baseline retrieval/")
    ap.add_argument("--rounds", type=int, default=1, help="with --baseline: alternations per scene")
    ap.add_argument("--emit-json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    names = args.scenes.split(",")
    if args.baseline:
        _compare(names, args.repeats, args.baseline, args.rounds)
        return
    rows = _measure(names, args.repeats)
    if args.emit_json:
        import json

        import retrieval

        for r in rows:
            r["package"] = retrieval.__file__
        print(json.dumps(rows))
        return
    import os

    print(
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (wall times grow with "
        "load; 'cpu ms' is this process's CPU time)"
    )
    print(
        f"{'scene':18s} {'dim':>3s} {'status':28s} {'median ms':>10s} {'cpu ms':>8s}"
        f" {'w/o validate':>12s} {'target':>7s}  slowest stage"
    )
    for r in rows:
        print(
            f"{r['name']:18s} {r['dim']:3d} {r['status']:28s} {r['total']:10.1f} {r['cpu']:8.1f}"
            f" {r['no_val']:12.1f} {TARGET_MS[r['dim']]:7.0f}  {r['slow']}"
            f" ({r['stages'][r['slow']]:.1f} ms)"
        )
    print("\nper-stage medians (ms):")
    keys = sorted({k for r in rows for k in r["stages"]})
    print(f"{'scene':18s} " + " ".join(f"{k[:9]:>9s}" for k in keys))
    for r in rows:
        print(f"{r['name']:18s} " + " ".join(f"{r['stages'].get(k, 0.0):9.1f}" for k in keys))


if __name__ == "__main__":
    main()
