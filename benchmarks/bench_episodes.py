"""End-to-end episode benchmark: perception error -> safety margin, its effect, stage times.

Runs seeded batches on generated scenes (``retrieval.episode.run_batch``, local processes) with
safety margin 0 and with the default margin, then reports:

* the perception footprint error that matters for contacts: how far each true footprint sticks
  out of its fitted superellipse (``outward``), for obstacles and for the held target, median /
  p95 / max, and the held object's tracking error; the margin this suggests (p95 obstacle +
  p95 target + max tracking + 0.5 mm mesh tolerance, rounded up to 1 mm) against
  ``retrieval.episode.DEFAULT_SAFETY_MARGIN``;
* success rate (95% Wilson interval), contacts and displaced objects, with margin 0 and the
  default margin on the same seeds;
* median episode time by stage.

With ``--timing`` it measures throughput instead (issue 19):

* ``retrieval episode --no-video`` on the default scene as separate processes (wall time,
  process start, report and figure included), median of ``--repeat`` runs;
* ``--episodes`` generated seeds in one warm process, the way a batch worker runs them
  (simulator reused, kernels loaded): median time per stage, and the execution speed in
  simulated seconds per wall second and per CPU second (the CPU figure is what the code costs
  when the machine is shared);
* the video's cost: frames rendered per second at 640x480 and 320x240, and one execution with
  and without recording.

With ``--compare OLD NEW`` (two batch folders or ``episodes.jsonl`` files) it prints the
per-seed identity check: success/failure, reason, contact count and first contact per seed, and
every seed where they differ.

Usage::

    .venv/bin/python benchmarks/bench_episodes.py --episodes 40 --workers 2 --out /tmp/bench_ep
    .venv/bin/python benchmarks/bench_episodes.py --timing --episodes 10 --repeat 3
    .venv/bin/python benchmarks/bench_episodes.py --compare OLD_DIR NEW_DIR
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def _outward(records):
    obs, tgt = [], []
    for r in records:
        p = (r.get("perception") or {}).get("objects") or {}
        for name, e in p.items():
            (tgt if name == r.get("target") else obs).append(e.get("outward"))
    return [v for v in obs if v is not None], [v for v in tgt if v is not None]


def _q(v):
    v = np.asarray(v, float)
    if not v.size:
        return "n/a"
    return (
        f"median {1e3 * np.median(v):.2f} mm, p95 {1e3 * np.quantile(v, 0.95):.2f} mm,"
        f" max {1e3 * v.max():.2f} mm (n={v.size})"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--image-size", type=int, nargs=2, default=(640, 480))
    ap.add_argument("--out", default="/tmp/bench_episodes")
    ap.add_argument("--timing", action="store_true", help="throughput instead (see above)")
    ap.add_argument("--repeat", type=int, default=3, help="--timing: CLI runs of the default")
    ap.add_argument(
        "--cli-seeds",
        type=int,
        default=0,
        help="--timing: also run `retrieval episode --no-video --seed S` as processes for this"
        " many seeds from --seed (per-stage medians over them)",
    )
    ap.add_argument("--no-warm", action="store_true", help="--timing: skip the warm worker")
    ap.add_argument("--no-video-cost", action="store_true", help="--timing: skip the video cost")
    ap.add_argument("--compare", nargs=2, metavar=("OLD", "NEW"), help="per-seed identity check")
    args = ap.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    if args.timing:
        return timing(args)

    from retrieval.episode import (
        DEFAULT_SAFETY_MARGIN,
        format_batch_summary,
        read_results,
        run_batch,
    )

    out = Path(args.out)
    results = {}
    for label, margin in (("margin_0", 0.0), ("margin_default", DEFAULT_SAFETY_MARGIN)):
        d = out / label
        s = run_batch(
            d,
            episodes=args.episodes,
            seed=args.seed,
            workers=args.workers,
            episode_kwargs={"safety_margin": margin, "image_size": list(args.image_size)},
        )
        recs = read_results(d)
        results[label] = (margin, s, recs)
        print(
            f"\n== {label} ({1e3 * margin:.1f} mm), seeds {args.seed}.."
            f"{args.seed + args.episodes - 1} =="
        )
        print(format_batch_summary(s))

    _, _, recs0 = results["margin_0"]
    obs, tgt = _outward(recs0.values())
    print("\n== perception footprint error (true outline outside the fitted one) ==")
    print("obstacles:", _q(obs))
    print("targets:  ", _q(tgt))
    trk = [
        ((r.get("execution") or {}).get("target_tracking_error_mm") or {}).get("max")
        for r in recs0.values()
    ]
    trk = [1e-3 * v for v in trk if v is not None]
    print("held-object tracking error (max per episode):", _q(trk))
    if obs and tgt:
        # Perception (obstacle + target, p95), execution (max tracking), simulation geometry
        # (convex collision shapes within 0.5 mm of the superellipse).
        parts = [np.quantile(obs, 0.95), np.quantile(tgt, 0.95), max(trk, default=0.0), 5e-4]
        sug = math.ceil(1e3 * sum(parts)) / 1e3
        print(
            "suggested margin = p95 obstacle + p95 target + max tracking + 0.5 mm ="
            f" {1e3 * sum(parts):.2f} mm -> {1e3 * sug:.0f} mm;"
            f" DEFAULT_SAFETY_MARGIN = {1e3 * DEFAULT_SAFETY_MARGIN:.1f} mm"
        )

    print("\n== effect of the margin, per seed (only seeds whose outcome differs) ==")
    r0, r1 = results["margin_0"][2], results["margin_default"][2]
    for s in sorted(set(r0) & set(r1)):
        a, b = r0[s], r1[s]
        if (a.get("reason"), a.get("success")) != (b.get("reason"), b.get("success")):
            ca = (a.get("clearance") or {}).get("simulated")
            cb = (b.get("clearance") or {}).get("simulated")
            fa = "n/a" if ca is None else f"{1e3 * ca:.1f} mm"
            fb = "n/a" if cb is None else f"{1e3 * cb:.1f} mm"
            print(
                f"seed {s}: margin 0 -> {a.get('reason') or 'success'} (sim clearance {fa});"
                f" default -> {b.get('reason') or 'success'} (sim clearance {fb})"
            )
    (out / "bench_summary.json").write_text(
        json.dumps({k: v[1] for k, v in results.items()}, indent=2, default=str)
    )


# -- per-seed identity (--compare) -------------------------------------------------------------
def _records(path):
    p = Path(path)
    p = p / "episodes.jsonl" if p.is_dir() else p
    out = {}
    for line in p.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            out[r["seed"]] = r
    return out


def _outcome(r):
    ex = r.get("execution") or {}
    cs = ex.get("contacts") or []
    first = None
    if cs:
        c = cs[0]
        first = (c.get("body_a"), c.get("link_a"), c.get("body_b"), c.get("step"))
    pl = r.get("plan") or {}
    return {
        "success": bool(r.get("success")),
        "reason": r.get("reason"),
        "contacts": len(cs),
        "first_contact": first,
        "max_displacement_mm": round(1e3 * float(ex.get("max_displacement") or 0.0), 2),
        # The plan, to tell execution differences from planning ones (the margin ladder's
        # rungs have wall-clock limits, so a loaded machine can plan another path).
        "plan": (r.get("safety_margin"), pl.get("n_poses"), round(pl.get("arc_length") or 0, 6)),
    }


def compare(old, new):
    a, b = _records(old), _records(new)
    seeds = sorted(set(a) & set(b))
    same_outcome = same_contacts = same_plan = 0
    for s in seeds:
        oa, ob = _outcome(a[s]), _outcome(b[s])
        so = (oa["success"], oa["reason"]) == (ob["success"], ob["reason"])
        sc = oa["contacts"] == ob["contacts"]
        sp = oa["plan"] == ob["plan"]
        same_outcome += so
        same_contacts += sc
        same_plan += sp
        if not (so and sc and oa["first_contact"] == ob["first_contact"]):
            print(f"seed {s}{'' if sp else ' (another plan)'}: {oa} -> {ob}")
    n = len(seeds)
    print(f"{n} seeds in both: success/failure and reason identical {same_outcome}/{n},")
    print(f"contact counts identical {same_contacts}/{n}; the same plan on {same_plan}/{n}")


# -- throughput (--timing) -------------------------------------------------------------------
ROOT = Path(__file__).resolve().parents[1]


def _median(v):
    v = [x for x in v if x is not None]
    return float(np.median(v)) if v else float("nan")


def _cli_runs(repeat, out, seeds=(None,)):
    import resource

    walls, cpus, stages, stages_cpu = [], [], {}, {}
    for k in range(repeat):
        for seed in seeds:
            d = f"{out}/{k}-{seed}"
            cmd = [sys.executable, "-m", "retrieval", "episode", "--no-video", "--out", d]
            cmd += [] if seed is None else ["--seed", str(seed)]
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            subprocess.run(cmd, cwd=ROOT, check=False, capture_output=True)
            walls.append(time.perf_counter() - t0)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
            rep = json.loads(Path(f"{d}/report.json").read_text())
            t = rep["times"]
            for st, v in t.items():
                stages.setdefault(st, []).append(v)
            for st, v in (rep.get("times_cpu") or {}).items():
                stages_cpu.setdefault(st, []).append(v)
            print(
                f"  run {k} {'default' if seed is None else f'seed {seed}'}: {walls[-1]:.2f} s"
                f" wall, {cpus[-1]:.2f} s CPU ("
                + ", ".join(f"{s} {v:.2f}" for s, v in t.items() if v is not None)
                + ")"
            )
    what = "default scene" if seeds == (None,) else f"{len(seeds)} scenes"
    print(
        f"retrieval episode --no-video ({what}): median {_median(walls):.2f} s wall,"
        f" {_median(cpus):.2f} s CPU per process"
    )
    print("  median stage times: " + ", ".join(f"{k} {_median(v):.2f}s" for k, v in stages.items()))
    if stages_cpu:
        print(
            "  median stage CPU:   "
            + ", ".join(f"{k} {_median(v):.2f}s" for k, v in stages_cpu.items())
        )


def _warm_episodes(seeds, image_size):
    import robots._sim as sim_mod
    from retrieval.episode import run_episode

    sim_mod.set_reuse(True)
    run_episode(seed=seeds[0], image_size=image_size)  # warm-up: imports, kernels, simulator
    stages, stages_cpu, rates, cpu_rates, totals, cpus = {}, {}, [], [], [], []
    for seed in seeds:
        c0 = time.process_time()
        t0 = time.perf_counter()
        d = run_episode(seed=seed, image_size=image_size).to_dict()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        totals.append(wall)
        cpus.append(cpu)
        for k, v in d["times"].items():
            stages.setdefault(k, []).append(v)
        for k, v in (d.get("times_cpu") or {}).items():
            stages_cpu.setdefault(k, []).append(v)
        ex = d.get("execution") or {}
        if ex.get("wall_time_s"):
            rates.append(ex["sim_time_s"] / ex["wall_time_s"])
            # CPU share of the execution, assumed the episode's CPU/wall ratio.
            cpu_rates.append(ex["sim_time_s"] / (ex["wall_time_s"] * cpu / wall))
        print(
            f"  seed {seed}: {wall:.2f} s wall, {cpu:.2f} s CPU,"
            f" {d['reason'] or 'success'}, execute {d['times'].get('execute') or 0:.2f} s"
        )
    sim_mod.set_reuse(False)
    print(
        f"warm worker, {len(seeds)} generated seeds: median {_median(totals):.2f} s wall,"
        f" {_median(cpus):.2f} s CPU per episode"
    )
    print("  median stage times: " + ", ".join(f"{k} {_median(v):.2f}s" for k, v in stages.items()))
    print(
        "  median stage CPU:   "
        + ", ".join(f"{k} {_median(v):.2f}s" for k, v in stages_cpu.items())
    )
    print(
        f"  execution: median {_median(rates):.1f}x real time per wall second,"
        f" {_median(cpu_rates):.1f}x per CPU second"
    )


def _video_cost():
    import robots
    from tests._fixtures_robots import corridor_scene, straight_path

    sc = corridor_scene(0.07)
    with robots.Simulation(sc) as sim:
        for w, h in ((640, 480), (320, 240)):
            sim.render_view(w, h)  # warm-up
            n = 10
            t0 = time.perf_counter()
            for _ in range(n):
                sim.render_view(w, h)
            fps = n / (time.perf_counter() - t0)
            print(f"video frames (TinyRenderer, path overlay) {w}x{h}: {fps:.1f} per second")
    path = straight_path(sc, x_end=0.50)
    for label, video in (("no video", None), ("video 480x360 @30fps", "/tmp/bench_video.mp4")):
        with robots.Simulation(sc) as sim:
            rep = sim.execute_se2_path(path, speed=0.1, video=video)
        print(
            f"execution {label}: {rep.sim_time_s:.2f} s simulated in {rep.wall_time_s:.2f} s"
            f" ({rep.video_frames} frames)"
        )


def timing(args):
    sys.path.insert(0, str(ROOT))
    seeds = list(range(args.seed, args.seed + args.episodes))
    # The processes' reports stay in OUT/timing (stage times, wall and CPU).
    tmp = Path(args.out) / "timing"
    tmp.mkdir(parents=True, exist_ok=True)
    _cli_runs(args.repeat, tmp)
    if args.cli_seeds:
        _cli_runs(1, tmp, tuple(range(args.seed, args.seed + args.cli_seeds)))
    if not args.no_warm:
        _warm_episodes(seeds, tuple(args.image_size))
    if not args.no_video_cost:
        _video_cost()


if __name__ == "__main__":
    main()
