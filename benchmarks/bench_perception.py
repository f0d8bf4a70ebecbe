"""Perception accuracy and speed on seeded cluttered scenes from the ``robots`` simulator.

For each seed, ``robots.generate_scene(seed, n_objects, objects=MIX)`` (``--objects``, default
``sq``: these accuracy figures are against superellipse truth; for meshes see
``benchmarks/bench_real_objects.py``) is rendered by the wrist camera
(640x480) and compared with ``Simulation.ground_truth()``. The pipeline runs twice per scene:
on the clean depth and with Gaussian noise (sigma = 2 mm by default, seeded per scene).
Reported: recall / precision (all objects, and objects wider than 2 cm, i.e. ``2 b > 2 cm``),
centre error, angle error (aspect >= 1.3), semi-axis error (max of the two), eps error and
footprint IoU, median and 95th percentile; time per frame with the per-stage split.

Rendering a scene takes seconds (generation settles the clutter in PyBullet), so observations
are cached as ``.npz`` files (``--cache``); rerunning only re-runs perception.

    .venv/bin/python benchmarks/bench_perception.py --scenes 100 --json results/perception.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from perception import add_depth_noise, perceive, shelf_params  # noqa: E402
from retrieval.episode._cli_perceive import (  # noqa: E402
    evaluate,
    observe_scene,
    write_json_atomic,
)

GOALS = {
    "recall_wide": ("recall, objects wider than 2 cm", ">=", 1.0),
    "center_mm": ("centre error median (mm)", "<=", 2.0),
    "angle_deg": ("angle error median (deg)", "<=", 2.0),
    "axis_mm": ("semi-axis error median (mm)", "<=", 2.0),
    "iou": ("footprint IoU median", ">=", 0.93),
    "time_ms": ("time per frame median (ms)", "<=", 50.0),
}


def _load_or_observe(seed, n_objects, cache, mix="sq"):
    tag = "" if mix == "sq" else f"{mix}_"
    path = (
        None if cache is None else os.path.join(cache, f"scene_k2_{tag}{n_objects}_{seed:04d}.npz")
    )
    if path and os.path.exists(path):
        z = np.load(path, allow_pickle=False)
        return {k: z[k] for k in z.files}
    import json

    scene, obs, truth = observe_scene(seed, n_objects, objects=mix)
    seg_ids = {v: k for k, v in obs.seg_names.items()}
    visible = np.array(
        [np.count_nonzero(obs.segmentation == seg_ids.get(t.name, -99)) for t in truth]
    )
    sh = scene.shelf
    data = {
        "depth": obs.depth,
        "K": obs.intrinsics,
        "T": obs.camera_pose,
        "truth": np.array(
            [
                [
                    t.footprint.a,
                    t.footprint.b,
                    t.footprint.eps,
                    *t.footprint.center,
                    t.footprint.theta,
                    t.height,
                ]
                for t in truth
            ]
        ),
        "kinds": np.array([t.kind for t in truth]),
        "visible_px": visible,
        "shelf": np.array([sh.x_min, sh.x_max, sh.y_min, sh.y_max]),
        "scene_json": np.array(json.dumps(scene.to_dict())),
    }
    if path:
        os.makedirs(cache, exist_ok=True)
        tmp = path + ".tmp.npz"
        np.savez_compressed(tmp, **data)
        os.replace(tmp, path)
    return data


class _Shelf:
    """Just what ``shelf_params`` reads from a scene."""

    def __init__(self, lim):
        self.shelf = type(
            "S", (), dict(zip(("x_min", "x_max", "y_min", "y_max"), lim, strict=True))
        )()


def _truths(data):
    from retrieval.geometry import Superellipse

    return [Superellipse(r[0], r[1], r[2], (r[3], r[4]), r[5]) for r in data["truth"]]


def _stats(values, scale=1.0):
    v = np.asarray(values, float) * scale
    if v.size == 0:
        return {"median": float("nan"), "p95": float("nan"), "n": 0}
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "n": int(v.size)}


def run_condition(scenes, sigma, params_fn, min_visible_px):
    rows = {"center": [], "angle": [], "axis": [], "eps": [], "iou": []}
    n_truth = n_found = n_fits = n_flagged = 0
    n_wide = n_wide_found = n_vis = n_vis_found = 0
    timings = []
    missed = []
    for seed, data in scenes:
        depth = data["depth"]
        if sigma > 0:
            depth = add_depth_noise(depth, sigma, 0.0, np.random.default_rng(10_000 + seed))
        K = data["K"]
        c0 = time.process_time()
        res = perceive(depth, K, data["T"], params=params_fn(data))
        # CPU time next to the wall-clock stages: on a shared machine the two differ.
        timings.append(dict(res.timings, cpu_total=time.process_time() - c0))
        truths = _truths(data)
        ev = evaluate(res, truths)
        found = {m["truth"] for m in ev["matches"]}
        n_truth += len(truths)
        n_found += len(found)
        n_fits += len(res.objects)
        n_flagged += sum(o.quality.flagged for o in res.objects)
        for i, t in enumerate(truths):
            wide = 2 * min(t.a, t.b) > 0.02
            vis = data["visible_px"][i] >= min_visible_px
            n_wide += wide
            n_wide_found += wide and i in found
            n_vis += vis
            n_vis_found += vis and i in found
            if i not in found:
                missed.append({"seed": seed, "truth": i, "visible_px": int(data["visible_px"][i])})
        for m in ev["matches"]:
            rows["center"].append(m["center"])
            rows["axis"].append(m["axis"])
            rows["eps"].append(m["eps"])
            rows["iou"].append(m["iou"])
            if m["aspect"] >= 1.3:
                rows["angle"].append(m["angle"])
    stages = sorted({k for t in timings for k in t})
    return {
        "sigma": sigma,
        "n_scenes": len(scenes),
        "n_truth": n_truth,
        "recall": n_found / max(n_truth, 1),
        "recall_wide": n_wide_found / max(n_wide, 1),
        "recall_visible": n_vis_found / max(n_vis, 1),
        "precision": (n_fits and len(rows["center"]) / n_fits) or 0.0,
        "flagged_fraction": n_flagged / max(n_fits, 1),
        "center_mm": _stats(rows["center"], 1e3),
        "angle_deg": _stats(rows["angle"], 180 / np.pi),
        "axis_mm": _stats(rows["axis"], 1e3),
        "eps": _stats(rows["eps"]),
        "iou": _stats(rows["iou"]),
        "time_ms": {s: _stats([t.get(s, np.nan) for t in timings], 1e3) for s in stages},
        "missed": missed,
    }


def _print(cond):
    print(
        f"\n== sigma = {cond['sigma'] * 1e3:.1f} mm, {cond['n_scenes']} scenes, "
        f"{cond['n_truth']} objects"
    )
    print(
        f"recall {cond['recall']:.3f} (wider than 2 cm {cond['recall_wide']:.3f}, "
        f"visible {cond['recall_visible']:.3f}), precision {cond['precision']:.3f}, "
        f"flagged {cond['flagged_fraction']:.3f}"
    )
    print(f"{'metric':<22}{'median':>10}{'p95':>10}{'n':>6}")
    for key, label in (
        ("center_mm", "centre error (mm)"),
        ("angle_deg", "angle error (deg)"),
        ("axis_mm", "semi-axis error (mm)"),
        ("eps", "eps error"),
        ("iou", "footprint IoU"),
    ):
        s = cond[key]
        print(f"{label:<22}{s['median']:>10.3f}{s['p95']:>10.3f}{s['n']:>6d}")
    print(f"{'time (ms)':<22}{'median':>10}{'p95':>10}")
    order = ["backproject", "plane", "filter", "heightmap", "segment", "fit", "total", "cpu_total"]
    for s in order:
        if s in cond["time_ms"]:
            t = cond["time_ms"][s]
            print(f"  {s:<20}{t['median']:>10.1f}{t['p95']:>10.1f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=100, help="number of seeded scenes")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--n-objects", type=int, default=8, help="obstacles besides the target")
    ap.add_argument(
        "--objects", choices=("sq", "mesh", "mixed"), default="sq", help="neighbours (robots)"
    )
    ap.add_argument("--sigma", type=float, default=0.002, help="depth noise of the noisy run (m)")
    ap.add_argument("--cache", default=os.path.join("/tmp", "bench_perception_cache"))
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument(
        "--min-visible-px",
        type=int,
        default=200,
        help="'visible' objects show at least this many pixels (segmentation)",
    )
    ap.add_argument("--observe-only", action="store_true", help="only fill the cache")
    ap.add_argument("--json", help="write the results here (atomic)")
    args = ap.parse_args(argv)
    if args.scenes < 1:
        ap.error("--scenes must be >= 1")
    cache = None if args.no_cache else args.cache
    scenes = []
    t0 = time.perf_counter()
    for seed in range(args.first_seed, args.first_seed + args.scenes):
        scenes.append((seed, _load_or_observe(seed, args.n_objects, cache, args.objects)))
        if (seed - args.first_seed) % 10 == 9:
            print(
                f"observed {len(scenes)}/{args.scenes} scenes ({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
    if args.observe_only:
        return 0

    def params_fn(data):
        return shelf_params(_Shelf(data["shelf"]))

    # Warm-up: imports and first-call costs are not part of a frame's time. The fit's rare
    # least_squares fallback imports scipy.optimize on first use (~0.2 s): import it here, or
    # the first frame that needs the fallback pays for it.
    import scipy.optimize  # noqa: F401

    perceive(
        scenes[0][1]["depth"],
        scenes[0][1]["K"],
        scenes[0][1]["T"],
        params=params_fn(scenes[0][1]),
    )
    results = {
        "n_scenes": args.scenes,
        "n_objects_per_scene": args.n_objects + 1,
        "objects": args.objects,
        "load_average": os.getloadavg(),
        "conditions": [],
    }
    for sigma in (0.0, args.sigma):
        cond = run_condition(scenes, sigma, params_fn, args.min_visible_px)
        results["conditions"].append(cond)
        _print(cond)
    print("\n== goals")
    for cond in results["conditions"]:
        for key, (label, op, goal) in GOALS.items():
            v = cond[key]
            if key == "time_ms":
                v = v["total"]["median"]
            elif isinstance(v, dict):
                v = v["median"]
            ok = v >= goal if op == ">=" else v <= goal
            print(
                f"  sigma {cond['sigma'] * 1e3:.0f} mm  {label:<36} {v:8.3f} {op} {goal:<6} "
                f"{'met' if ok else 'NOT met'}"
            )
    print(f"load average during the run: {os.getloadavg()}")
    if args.json:
        write_json_atomic(args.json, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
