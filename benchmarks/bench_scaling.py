"""How sq-voronoi's cost grows with the number of obstacles (random 2D scenes).

    .venv/bin/python benchmarks/bench_scaling.py [--sizes 10 50 200 1000] [--scenes 3]
        [--out /tmp/bench_out/scaling]

For each size n: ``--scenes`` random scenes of n non-overlapping superellipses (semi-axes
15-40 mm, random exponent and angle, the shelf object's scale) in a square whose side grows as
sqrt(n) so the obstacle density stays at about 20 %; start and goal at opposite corners. Times
``build_roadmap`` (build) and ``Roadmap.query`` (query: search, orientation, smoothing and the
final exact validation) and fits ``time ~ n^k`` by least squares on the log-log medians (build,
query and their total). Writes ``<out>.json``, ``<out>.md`` (table and slopes), ``<out>.csv``
(one row per scene) and ``<out>.png`` (the log-log cost curve, matplotlib Agg). Each scene runs
in a child process under an address-space cap (``--mem-gib``, default 5) and reports its peak
resident set size (``resource.getrusage``); a scene that runs out of memory is reported as
``out_of_memory`` (with its peak) instead of exhausting the machine.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import resource
import sys
import time

import numpy as np

from retrieval.geometry import Superellipse
from retrieval.scenario import Scenario, write_atomic

ROBOT = Superellipse(0.035, 0.010, 1.0)
DENSITY = 0.20


def random_scene(n, seed):
    """n non-overlapping random superellipses at ~20 % cover; corners kept free for start/goal."""
    rng = np.random.default_rng([n, seed])
    mean_area = np.pi * 0.0275**2 * 0.9
    side = float(np.sqrt(n * mean_area / DENSITY))
    start = np.array([0.05, 0.05])
    goal = np.array([side - 0.05, side - 0.05])
    obs, centres, radii = [], np.zeros((0, 2)), np.zeros(0)
    tries = 0
    while len(obs) < n and tries < 200 * n:
        tries += 1
        a, b = rng.uniform(0.015, 0.04, 2)
        c = rng.uniform(0.0, side, 2)
        r = float(np.hypot(a, b))
        if min(np.linalg.norm(c - start), np.linalg.norm(c - goal)) < r + 0.06:
            continue
        if len(centres) and np.any(np.linalg.norm(centres - c, axis=1) < radii + r + 0.005):
            continue
        obs.append(Superellipse(a, b, rng.uniform(0.2, 1.5), tuple(c), rng.uniform(-np.pi, np.pi)))
        centres = np.vstack([centres, c])
        radii = np.append(radii, r)
    return Scenario(
        f"random-{n}-{seed}",
        2,
        (0.0, 0.0),
        (side, side),
        ROBOT,
        (*start, np.pi / 4),
        tuple(goal),
        tuple(obs),
        {"seed": seed},
    )


def _peak_rss_mib():
    """Peak resident set size of this process (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _one(n, seed):
    """Build and query one random scene (run in a child process)."""
    from retrieval.planning import build_roadmap

    scn = random_scene(n, seed)
    row = {"n": n, "placed": len(scn.obstacles), "scene": scn.name, "side_m": scn.upper[0]}
    row.update(build_s=None, query_s=None)
    stage = "build"
    try:
        t0 = time.perf_counter()
        rm = build_roadmap(scn)
        row["build_s"] = time.perf_counter() - t0
        stage = "query"
        t0 = time.perf_counter()
        p = rm.query(scn.start, scn.goal)
        row["query_s"] = time.perf_counter() - t0
        row.update(status=p.status, reason=p.reason)
    except MemoryError as e:
        row.update(status="failure", reason=f"out_of_memory in {stage}: {e}"[:200])
    row["peak_rss_mib"] = _peak_rss_mib()
    return row


def _run_child(n, seed, mem_gib, timeout):
    """One scene in a child process under an address-space cap (RLIMIT_AS)."""
    import resource
    import subprocess

    cap = int(mem_gib * 2**30)

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    t0 = time.perf_counter()
    try:
        out = subprocess.run(
            [sys.executable, __file__, "--one", str(n), str(seed)],
            capture_output=True,
            text=True,
            preexec_fn=limit,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        out = None
    if out is None:
        reason = f"timeout ({timeout:.0f} s)"
    elif out.returncode == 0:
        return json.loads(out.stdout.strip().splitlines()[-1])
    else:
        last = (out.stderr.strip().splitlines() or ["?"])[-1]
        reason = "out_of_memory" if "MemoryError" in out.stderr else f"crash: {last[:120]}"
    return {
        "n": n,
        "placed": None,
        "scene": f"random-{n}-{seed}",
        "side_m": None,
        "build_s": None,
        "query_s": None,
        "status": "failure",
        "reason": reason,
        "peak_rss_mib": None,
        "mem_cap_gib": mem_gib,
        "elapsed_s": time.perf_counter() - t0,
    }


def _k(k):
    return "n/a" if k is None else f"{k:.2f}"


def fit_exponent(ns, ts):
    """k and c of t = c n^k (least squares in log-log), ignoring missing values."""
    ns, ts = np.asarray(ns, float), np.asarray(ts, float)
    ok = np.isfinite(ts) & (ts > 0)
    if ok.sum() < 2:
        return None, None
    k, logc = np.polyfit(np.log(ns[ok]), np.log(ts[ok]), 1)
    return float(k), float(np.exp(logc))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 50, 200, 1000])
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--out", default="/tmp/bench_out/scaling")
    ap.add_argument(
        "--mem-gib",
        type=float,
        default=5.0,
        help="address-space cap per scene (a size that exceeds it is reported, "
        "not allowed to exhaust the machine)",
    )
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per scene")
    ap.add_argument("--one", nargs=2, type=int, metavar=("N", "SEED"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(_one(*args.one)))
        return 0
    from retrieval.benchmark import machine_info

    rows = []
    for n in args.sizes:
        for s in range(args.scenes):
            row = _run_child(n, s, args.mem_gib, args.timeout)
            rows.append(row)
            print(
                f"n={n} scene={s}: build {row['build_s']} s, query {row['query_s']} s, "
                f"peak {row['peak_rss_mib']} MiB, {row['status']} {row['reason'] or ''}",
                file=sys.stderr,
                flush=True,
            )
    sizes = sorted({r["n"] for r in rows})

    def med(key, n):
        v = [r[key] for r in rows if r["n"] == n and r[key] is not None]
        return float(np.median(v)) if v else float("nan")

    for r in rows:
        both = r["build_s"] is not None and r["query_s"] is not None
        r["total_s"] = r["build_s"] + r["query_s"] if both else None
    med_b = [med("build_s", n) for n in sizes]
    med_q = [med("query_s", n) for n in sizes]
    med_t = [med("total_s", n) for n in sizes]
    med_m = [med("peak_rss_mib", n) for n in sizes]
    kb, cb = fit_exponent(sizes, med_b)
    kq, cq = fit_exponent(sizes, med_q)
    kt, ct = fit_exponent(sizes, med_t)
    doc = {
        "command": " ".join(sys.argv),
        "machine": machine_info(),
        "rows": rows,
        "sizes": sizes,
        "build_median_s": med_b,
        "query_median_s": med_q,
        "total_median_s": med_t,
        "peak_rss_median_mib": med_m,
        "build_exponent": kb,
        "query_exponent": kq,
        "total_exponent": kt,
    }
    write_atomic(f"{args.out}.json", json.dumps(doc, indent=1))
    keys = ["n", "scene", "placed", "build_s", "query_s", "total_s", "peak_rss_mib", "status"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys + ["reason"], extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    write_atomic(f"{args.out}.csv", buf.getvalue())
    lines = [
        "# sq-voronoi scaling (random 2D scenes, ~20 % obstacle cover)",
        "",
        f"Command: `{doc['command']}`; machine: {doc['machine']['cpu']} "
        f"({doc['machine']['cores']} cores).",
        "",
        "| obstacles | scenes | build median (s) | query median (s) | peak RSS median (MiB) "
        "| successes |",
        "|---|---|---|---|---|---|",
    ]
    for n, b, q, mm in zip(sizes, med_b, med_q, med_m, strict=True):
        ok = sum(r["status"] == "success" for r in rows if r["n"] == n)
        cnt = sum(r["n"] == n for r in rows)
        lines.append(f"| {n} | {cnt} | {b:.3f} | {q:.3f} | {mm:.0f} | {ok}/{cnt} |")
    failed = sorted({(r["n"], r["reason"]) for r in rows if r["query_s"] is None})
    lines += [
        "",
        f"Fitted slopes of the log-log cost curve (time ~ n^k, over the sizes that ran): "
        f"build k = {_k(kb)}, query k = {_k(kq)}, total k = {_k(kt)}. Local slopes of the "
        "total between consecutive sizes (the curve need not be straight): "
        + ", ".join(
            f"{a}-{b}: {_k(fit_exponent([a, b], [ta, tb])[0])}"
            for a, b, ta, tb in zip(sizes, sizes[1:], med_t, med_t[1:], strict=False)
        )
        + ".",
        "",
    ]
    for n, why in failed:
        lines.append(f"n = {n}: did not run to the end ({why}, cap {args.mem_gib} GiB).")
    write_atomic(f"{args.out}.md", "\n".join(lines))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6))
    curves = (("build", med_b, kb, cb, "o"), ("query", med_q, kq, cq, "s"))
    for key, med, k, c, mk in curves + (("total", med_t, kt, ct, "^"),):
        pts = [(r["n"], r[f"{key}_s"]) for r in rows if r[f"{key}_s"] is not None]
        if pts:
            ax.scatter(*zip(*pts, strict=True), s=10, alpha=0.4, marker=mk)
        ax.plot(sizes, med, marker=mk, label=f"{key} (median), k = {_k(k)}")
        if k is not None:
            xs = np.geomspace(min(sizes), max(sizes), 50)
            ax.plot(xs, c * xs**k, "--", lw=0.8, color="gray")
    if any(np.isfinite(med_b)) or any(np.isfinite(med_q)):
        ax.set_xscale("log")
        ax.set_yscale("log")
    ax.set_xlabel("obstacles")
    ax.set_ylabel("time (s)")
    ax.set_title("sq-voronoi: build and query time vs obstacles")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(f"{args.out}.png", dpi=120)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
