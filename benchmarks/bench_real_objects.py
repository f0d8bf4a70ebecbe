"""Perception on real objects: is what perception hands the planner safe on pybullet_data meshes?

For each seed, ``robots.generate_scene(seed, objects=MIX)`` (default ``mesh``: every neighbour
a mesh) is rendered by the wrist camera (640x480), Gaussian depth noise is added (sigma
``--sigma``, default 2 mm: :data:`perception.WRIST_DEPTH_NOISE`), and ``perceive`` runs with the
shelf's region of interest. Ground truth per object is its exact footprint
(``SceneObject.footprint_polygons``: for a mesh, the vertical projection of its convex parts
at the settled pose), and which depth pixels it covers (the simulator's segmentation).

Per true object kind (the mesh kinds, and the superellipse/box/cylinder prisms):

* recall: objects with at least ``--min-visible-px`` (150) visible pixels that are the
  majority object of some perceived object;
* precision: perceived objects whose pixels are mostly one true object, counted once per true
  object (an object's parts and fragments count as one), over those plus the perceived objects
  that are mostly shelf (over all kinds; per kind, the objects split into several perceived
  objects are counted as ``split``);
* containment (``perception._containment.stick_out``): how far the true footprint sticks
  out of the union of *all* obstacles handed to the planner (``result.obstacles`` where
  perception has them, else every fitted superellipse; with the unseen cover,
  ``perception.unseen_obstacles`` over the main and the side views, as episodes plan), on a
  0.25 mm raster: median, 95th percentile, max over the visible objects, and p95 and max over
  *all* objects (``all``: those no view showed included);
* area overhead: area of the obstacles of the perceived objects matched to a true object
  over its true area (median, p95);
* centre error: centroid of those obstacles against the true footprint's centroid;
* frame time: ``perceive``'s total, median and p95 over the frames.

``--figure OUT.png`` draws one scene (``--figure-seed``) from above: the shelf, each object's
true footprint (filled, the target in blue), the obstacles perception hands the planner
(outlines, one colour per perceived object; the cover of the shelf no view saw in thin magenta),
and the parts of the footprints that stick out of them (red), with the depth image and the
perceived segments beside it::

    .venv/bin/python benchmarks/bench_real_objects.py --scenes 24 --figure results/real.png

``--first-frame N`` also times the first frame of N fresh processes (after set-up: the kernels
cached by ``scripts/setup.sh``): ``import perception`` and the first ``perceive``, wall and CPU,
median over the processes::

    .venv/bin/python benchmarks/bench_real_objects.py --scenes 1 --first-frame 5

Observations are cached as ``.npz`` (``--cache``). ``--baseline DIR`` also runs the same
evaluation, on the same cached frames and noise, with the perception package found in ``DIR``
(e.g. a copy of the repository before a change) in a subprocess, and prints before -> after::

    .venv/bin/python benchmarks/bench_real_objects.py --scenes 24 --baseline /tmp/perc_base
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

_ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")

RES = 0.00025  # raster step of the containment and area measures (m)
CROP_MARGIN = 0.03  # raster margin around a true footprint (m): stick-outs cap near this
TARGETS = {
    "recall": ("recall, >= 150 visible px", ">=", 0.99),
    "precision": ("precision (parts count as one)", ">=", 0.95),
    "contain_p95": ("containment p95 (mm)", "<=", 5.0),
    "contain_max": ("containment max (mm)", "<=", 15.0),
    "overhead_median": ("area overhead median", "<=", 1.6),
    "time_median": ("frame time median (ms)", "<=", 50.0),
}


# -- observation (parent process only: needs robots) -----------------------------------------
def observe(seed, n_objects, mix, cache):
    path = None
    if cache is not None:
        path = os.path.join(cache, f"real_{mix}_{n_objects}_{seed:04d}_views.npz")
        if os.path.exists(path):
            return path
    import robots

    scene = robots.generate_scene(int(seed), n_objects=int(n_objects), objects=mix)
    with robots.Simulation(scene) as sim:
        views = sim.observe_views(640, 480)
        obs = views[0]
        # A mesh's footprint depends on its full 3D pose (it may tilt a little as the
        # simulator settles it): read it back whole, not only its planar pose.
        truth = [
            o.with_pose3d(sim.object_pose(o.name)[:3], sim.object_pose(o.name)[3:])
            if o.kind == "mesh"
            else g
            for o, g in zip(scene.objects, sim.ground_truth(), strict=True)
        ]
    ids = {v: k for k, v in obs.seg_names.items()}
    seg = np.full(obs.segmentation.shape, -1, np.int16)
    polys, owner, kinds, visible = [], [], [], []
    for i, t in enumerate(truth):
        sid = ids.get(t.name, -99)
        m = obs.segmentation == sid
        seg[m] = i
        visible.append(int(m.sum()))
        kinds.append(t.mesh.split("/")[0] if t.kind == "mesh" else t.kind)
        for p in t.footprint_polygons():
            polys.append(np.asarray(p, float))
            owner.append(i)
    off = np.cumsum([0] + [len(p) for p in polys])
    sh = scene.shelf
    data = {
        "depth": obs.depth,
        "K": obs.intrinsics,
        "T": obs.camera_pose,
        "seg": seg,
        "poly_xy": np.concatenate(polys),
        "poly_off": off,
        "poly_owner": np.asarray(owner),
        "kinds": np.asarray(kinds),
        "names": np.asarray([t.name for t in truth]),
        "visible_px": np.asarray(visible),
        "target": np.asarray([t.name == scene.target for t in truth]),
        "shelf": np.array([sh.x_min, sh.x_max, sh.y_min, sh.y_max]),
        # The side views (robots.SIDE_VIEWS): only where they saw the board is used.
        "side_depth": np.stack([v.depth for v in views[1:]]),
        "side_K": np.stack([v.intrinsics for v in views[1:]]),
        "side_T": np.stack([v.camera_pose for v in views[1:]]),
    }
    if path is None:
        path = os.path.join("/tmp", f"real_{os.getpid()}_{seed}.npz")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, **data)
    os.replace(tmp, path)
    return path


# -- evaluation (any perception version) -----------------------------------------------------
def _stick_out_fn():
    """``perception._containment.stick_out`` of *this* tree (also when a baseline's perception
    is imported): one implementation of the measure, whatever is measured."""
    import importlib.util

    path = os.path.join(_ROOT, "perception", "_containment.py")
    spec = importlib.util.spec_from_file_location("_bench_metrics", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.stick_out


def _obstacles(res):
    """The obstacles perception hands the planner and the perceived object of each."""
    obst = getattr(res, "obstacles", None)
    if obst is not None:
        owner = getattr(res, "obstacle_owner", None)
        return list(obst), list(owner) if owner is not None else list(range(len(obst)))
    return [o.sq for o in res.objects], list(range(len(res.objects)))


def perceive_frame(data, sigma, seed):
    """``(result, obstacles, owners)`` of one frame: what this tree's perception hands the
    planner. A tree with the unseen cover (``perception.unseen_obstacles``) perceives with its
    hidden-part priors off, as episodes do, and adds the cover of the shelf that neither the
    main view nor the side views saw (owner -1); the moved body's clear zone is the perceived
    target's fit. An older tree: its obstacles alone."""
    import perception

    class _S:
        def __init__(self, lim):
            self.shelf = type(
                "S", (), dict(zip(("x_min", "x_max", "y_min", "y_max"), lim, strict=True))
            )()

    depth = data["depth"]
    if sigma > 0:
        depth = perception.add_depth_noise(depth, sigma, 0.0, np.random.default_rng(10_000 + seed))
    cover = hasattr(perception, "unseen_obstacles")
    kw = {"hidden_priors": False} if cover else {}
    params = perception.shelf_params(_S(data["shelf"]), **kw)
    res = perception.perceive(depth, data["K"], data["T"], params=params)
    obst, owner = _obstacles(res)
    if not cover or res.coverage is None or "side_depth" not in data:
        return res, obst, owner
    cov = res.coverage
    for k in range(len(data["side_depth"])):
        d = data["side_depth"][k]
        if sigma > 0:
            rng = np.random.default_rng([20_000 + seed, k])
            d = perception.add_depth_noise(d, sigma, 0.0, rng)
        cov = cov.union(
            perception.view_coverage(d, data["side_K"][k], data["side_T"][k], res.plane, cov)
        )
    major, _ = _majority(data, res)
    ti = int(np.flatnonzero(data["target"])[0]) if data["target"].any() else -1
    clear = [o.sq for k, o in enumerate(res.objects) if major[k] == ti and ti >= 0]
    unseen = perception.unseen_obstacles(cov, known=obst, clear=clear)
    return res, obst + list(unseen), owner + [-1] * len(unseen)


def _majority(data, res):
    """Majority true object of each perceived object (pixels of label k + 1; -1 where it is
    mostly shelf or has no majority), and how many perceived objects with pixels have none."""
    seg, lab = data["seg"], res.label_image
    n_true, n_perc = len(data["kinds"]), len(res.objects)
    both = (lab > 0) & (seg >= -1)
    counts = np.zeros((n_perc + 1, n_true + 1), np.int64)
    np.add.at(counts, (lab[both], seg[both] + 1), 1)
    major, fp = np.full(n_perc, -1), 0
    for k in range(n_perc):
        row = counts[k + 1]
        if row.sum() == 0:
            continue
        j = int(np.argmax(row))
        if j == 0 or row[j] < 0.5 * row.sum():
            fp += 1
        else:
            major[k] = j - 1
    return major, fp


def evaluate_frame(data, res, obst=None, owner=None):
    """Per true object: matched, split, stick-out (m), overhead, centre error (m)."""
    n_true = len(data["kinds"])
    n_perc = len(res.objects)
    major, fp = _majority(data, res)
    if obst is None:
        obst, owner = _obstacles(res)
    xy, off, pown = data["poly_xy"], data["poly_off"], data["poly_owner"]
    stick_out = _stick_out_fn()
    rows = []
    for i in range(n_true):
        polys = [xy[off[j] : off[j + 1]] for j in np.flatnonzero(pown == i)]
        mine_k = [k for k in range(n_perc) if major[k] == i]
        stick, _union, truth, (X, Y) = stick_out(polys, obst, RES, CROP_MARGIN)
        _s, mine, _t, _g = stick_out(
            polys, [s for s, o in zip(obst, owner, strict=True) if o in mine_k], RES, CROP_MARGIN
        )
        row = {
            # The target is the robot's body, not an obstacle: its own row.
            "kind": "target" if bool(data["target"][i]) else str(data["kinds"][i]),
            "visible_px": int(data["visible_px"][i]),
            "target": bool(data["target"][i]),
            "found": bool(mine_k),
            "n_perceived": len(mine_k),
            "stick_out": stick,
            "overhead": float(mine.sum() / max(truth.sum(), 1)) if mine_k else None,
            "centre": None,
        }
        if mine_k and mine.any():
            ct = np.array([X[truth].mean(), Y[truth].mean()])
            cm = np.array([X[mine].mean(), Y[mine].mean()])
            row["centre"] = float(np.linalg.norm(ct - cm))
        rows.append(row)
    return rows, fp, int(np.sum(major >= 0)), len({int(m) for m in major if m >= 0})


def _q(v, scale=1.0):
    v = np.asarray([x for x in v if x is not None], float) * scale
    if v.size == 0:
        return {"median": float("nan"), "p95": float("nan"), "max": float("nan"), "n": 0}
    return {
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
        "n": int(v.size),
    }


def run_eval(paths, sigma, min_visible):
    frames = []
    for seed, path in paths:
        z = np.load(path, allow_pickle=False)
        frames.append((seed, {k: z[k] for k in z.files}))
    # Warm-up (imports, first calls) is not a frame's time.
    perceive_frame(frames[0][1], 0.0, frames[0][0])
    rows, times, cpu, n_fp, n_distinct, n_cover = [], [], [], 0, 0, []
    for seed, d in frames:
        t0, c0 = time.perf_counter(), time.process_time()
        res, obst, owner = perceive_frame(d, sigma, seed)
        times.append(time.perf_counter() - t0)
        # CPU time next to the wall clock: on a shared machine the two differ.
        cpu.append(time.process_time() - c0)
        n_cover.append(sum(o < 0 for o in owner))
        r, fp, _tp, distinct = evaluate_frame(d, res, obst, owner)
        for x in r:
            x["seed"] = int(seed)
        rows += r
        n_fp += fp
        n_distinct += distinct
    out = {"times_ms": _q(times, 1e3), "cpu_ms": _q(cpu, 1e3), "kinds": {}}
    out["unseen_obstacles"] = _q(n_cover)
    out["load_average"] = os.getloadavg()
    out["precision"] = n_distinct / max(n_distinct + n_fp, 1)
    out["n_false_positive"] = n_fp
    kinds = sorted({r["kind"] for r in rows})
    for kind in [*kinds, "all"]:
        # "all": every obstacle, i.e. every object but the target (the robot's own body).
        sel = [r for r in rows if (r["kind"] == kind or (kind == "all" and r["kind"] != "target"))]
        vis = [r for r in sel if r["visible_px"] >= min_visible]
        out["kinds"][kind] = {
            "n": len(sel),
            "n_visible": len(vis),
            "recall": float(np.mean([r["found"] for r in vis])) if vis else float("nan"),
            "split": int(sum(r["n_perceived"] > 1 for r in vis)),
            "contain_mm": _q([r["stick_out"] for r in vis], 1e3),
            # Every object, the ones no view showed included: what the unseen cover is for.
            "contain_all_mm": _q([r["stick_out"] for r in sel], 1e3),
            "overhead": _q([r["overhead"] for r in vis]),
            "centre_mm": _q([r["centre"] for r in vis], 1e3),
        }
    out["worst"] = sorted(
        [r for r in rows if r["visible_px"] >= min_visible and r["kind"] != "target"],
        key=lambda r: -r["stick_out"],
    )[:10]
    return out


# -- figure ------------------------------------------------------------------------------------
def draw_figure(path, seed, data, sigma):
    """The scene of ``data`` from above with truth, obstacles and stick-outs (PNG at ``path``)."""
    import matplotlib  # only for the figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # only for the figure
    from matplotlib.collections import PolyCollection  # only for the figure

    from perception import add_depth_noise

    depth = data["depth"]
    if sigma > 0:
        depth = add_depth_noise(depth, sigma, 0.0, np.random.default_rng(10_000 + seed))
    res, obst, owner = perceive_frame(data, sigma, seed)
    stick_out = _stick_out_fn()
    xy, off, pown = data["poly_xy"], data["poly_off"], data["poly_owner"]
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(13, 5.2), gridspec_kw={"width_ratios": [1, 1.25]})
    ax0.imshow(depth, cmap="gray_r")
    lab = np.ma.masked_less_equal(res.label_image, 0)
    ax0.imshow(lab, cmap="tab20", alpha=0.45, interpolation="nearest")
    ax0.set_title(f"depth (noise {sigma * 1e3:.0f} mm) and perceived segments")
    ax0.set_axis_off()
    x0, x1, y0, y1 = data["shelf"].tolist()
    ax1.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="k", lw=1.2))
    worst = 0.0
    for i in range(len(data["kinds"])):
        polys = [xy[off[j] : off[j + 1]] for j in np.flatnonzero(pown == i)]
        color = "#4a7fd1" if bool(data["target"][i]) else "#b5b5b5"
        ax1.add_collection(PolyCollection(polys, facecolors=color, edgecolors="none", alpha=0.8))
        if bool(data["target"][i]) or data["visible_px"][i] < 150:
            continue
        d, union, truth, (X, Y) = stick_out(polys, obst, RES, CROP_MARGIN)
        out = truth & ~union
        if out.any():
            ax1.scatter(X[out], Y[out], s=0.3, c="#d62728", marker=".", lw=0)
        worst = max(worst, d)
        c = np.concatenate(polys).mean(axis=0)
        ax1.annotate(str(data["kinds"][i]), c, fontsize=6, ha="center", va="center")
    cmap = plt.get_cmap("tab20")
    for sq, k in zip(obst, owner, strict=True):
        b = sq.sample_boundary(160)
        # The unseen cover (owner -1) in thin magenta, the objects' obstacles by object.
        color, lw = ("#c040c0", 0.5) if k < 0 else (cmap(k % 20), 1.0)
        ax1.plot(*np.vstack([b, b[:1]]).T, color=color, lw=lw)
    ax1.set_aspect("equal")
    ax1.set_xlim(x0 - 0.02, x1 + 0.02)
    ax1.set_ylim(y0 - 0.02, y1 + 0.02)
    ax1.set_xlabel("x (m)")
    ax1.set_ylabel("y (m)")
    ax1.set_title(
        f"seed {seed}: true footprints (grey; target blue), {len(obst)} obstacles (outlines),"
        f" stick-out (red) max {worst * 1e3:.1f} mm",
        fontsize=9,
    )
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=150)
    plt.close(fig)
    os.replace(tmp, path)


_FIRST_FRAME = """
import sys, time
t0, c0 = time.perf_counter(), time.process_time()
import numpy as np
from perception import perceive, shelf_params
t1, c1 = time.perf_counter(), time.process_time()
z = np.load(sys.argv[1])
class S:
    shelf = type("S", (), dict(zip(("x_min", "x_max", "y_min", "y_max"), z["shelf"])))()
t2, c2 = time.perf_counter(), time.process_time()
perceive(z["depth"], z["K"], z["T"], params=shelf_params(S))
t3, c3 = time.perf_counter(), time.process_time()
print(t1 - t0, c1 - c0, t3 - t2, c3 - c2)
"""


def first_frame(path, n, root):
    """Wall and CPU seconds of ``import perception`` and of the first ``perceive`` (of the
    frame at ``path``) in ``n`` fresh processes: medians."""
    rows = []
    for _ in range(n):
        out = subprocess.run(
            [sys.executable, "-c", _FIRST_FRAME, path],
            capture_output=True,
            text=True,
            check=True,
            cwd=root,
            env=dict(os.environ, PYTHONPATH=root),
        )
        rows.append([float(v) for v in out.stdout.split()])
    med = np.median(np.array(rows), axis=0)
    keys = ("import_wall", "import_cpu", "first_wall", "first_cpu")
    return dict(zip(keys, med.tolist(), strict=True))


# -- report ------------------------------------------------------------------------------------
def _fmt(v, f="{:.2f}"):
    return "nan" if v is None or not np.isfinite(v) else f.format(v)


def print_table(after, before=None):
    def cell(key, sub, k, f="{:.2f}"):
        a = after["kinds"][k]
        va = a[key][sub] if sub else a[key]
        if before is None or k not in before["kinds"]:
            return _fmt(va, f)
        b = before["kinds"][k]
        vb = b[key][sub] if sub else b[key]
        return f"{_fmt(vb, f)} -> {_fmt(va, f)}"

    cols = [
        ("n vis", lambda k: str(after["kinds"][k]["n_visible"])),
        ("recall", lambda k: cell("recall", None, k)),
        ("split", lambda k: cell("split", None, k, "{:.0f}")),
        ("contain med mm", lambda k: cell("contain_mm", "median", k, "{:.1f}")),
        ("contain p95 mm", lambda k: cell("contain_mm", "p95", k, "{:.1f}")),
        ("contain max mm", lambda k: cell("contain_mm", "max", k, "{:.1f}")),
        ("n all", lambda k: str(after["kinds"][k]["n"])),
        ("all: p95 mm", lambda k: cell("contain_all_mm", "p95", k, "{:.1f}")),
        ("all: max mm", lambda k: cell("contain_all_mm", "max", k, "{:.1f}")),
        ("overhead med", lambda k: cell("overhead", "median", k)),
        ("centre med mm", lambda k: cell("centre_mm", "median", k, "{:.1f}")),
    ]
    kinds = list(after["kinds"])
    print("| kind | " + " | ".join(c for c, _ in cols) + " |")
    print("| --- |" + " --- |" * len(cols))
    for k in kinds:
        print(f"| {k} | " + " | ".join(fn(k) for _, fn in cols) + " |")
    t, p = after["times_ms"], after["precision"]
    if before is not None:
        tb, pb = before["times_ms"], before["precision"]
        cb, ca = before["cpu_ms"], after["cpu_ms"]
        print(
            f"\nprecision {pb:.3f} -> {p:.3f} (false positives {before['n_false_positive']} -> "
            f"{after['n_false_positive']}); frame time median {tb['median']:.1f} -> "
            f"{t['median']:.1f} ms, p95 {tb['p95']:.1f} -> {t['p95']:.1f} ms (CPU median "
            f"{cb['median']:.1f} -> {ca['median']:.1f} ms; load average "
            f"{before['load_average'][0]:.1f} / {after['load_average'][0]:.1f})"
        )
    else:
        print(
            f"\nprecision {p:.3f} (false positives {after['n_false_positive']}); frame time "
            f"median {t['median']:.1f} ms, p95 {t['p95']:.1f} ms (CPU median "
            f"{after['cpu_ms']['median']:.1f} ms; load average {after['load_average'][0]:.1f})"
        )
    a = after["kinds"]["all"]
    vals = {
        "recall": a["recall"],
        "precision": p,
        "contain_p95": a["contain_mm"]["p95"],
        "contain_max": a["contain_mm"]["max"],
        "overhead_median": a["overhead"]["median"],
        "time_median": t["median"],
    }
    print("\ntargets (all kinds):")
    for key, (label, op, goal) in TARGETS.items():
        v = vals[key]
        ok = v >= goal if op == ">=" else v <= goal
        print(f"  {label:<34} {v:8.3f} {op} {goal:<6} {'met' if ok else 'NOT met'}")


def _write_json(path, data):
    """Write ``data`` as JSON to a temporary file beside ``path``, then rename it over."""
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1)
    os.replace(tmp, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=24)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--n-objects", type=int, default=8, help="neighbours besides the target")
    ap.add_argument("--objects", choices=("sq", "mesh", "mixed"), default="mesh")
    ap.add_argument("--sigma", type=float, default=None, help="depth noise (m), default 2 mm")
    ap.add_argument("--min-visible-px", type=int, default=150)
    ap.add_argument("--cache", default="/tmp/bench_real_objects_cache")
    ap.add_argument("--baseline", default=None, metavar="DIR", help="perception before, see above")
    ap.add_argument("--root", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--eval-only", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", default=None)
    ap.add_argument("--figure", default=None, metavar="PNG", help="draw one scene, see above")
    ap.add_argument("--figure-seed", type=int, default=None, help="default: the first seed")
    ap.add_argument("--first-frame", type=int, default=0, metavar="N", help="see above")
    args = ap.parse_args(argv)
    sys.path.insert(0, os.path.abspath(args.root or _ROOT))
    if args.sigma is None:
        from perception import WRIST_DEPTH_NOISE

        args.sigma = WRIST_DEPTH_NOISE
    seeds = range(args.first_seed, args.first_seed + args.scenes)
    if args.eval_only:
        paths = [
            (
                s,
                os.path.join(args.cache, f"real_{args.objects}_{args.n_objects}_{s:04d}_views.npz"),
            )
            for s in seeds
        ]
        out = run_eval(paths, args.sigma, args.min_visible_px)
        _write_json(args.json, out)
        return 0
    t0 = time.perf_counter()
    paths = []
    for s in seeds:
        paths.append((s, observe(s, args.n_objects, args.objects, args.cache)))
        if len(paths) % 10 == 0:
            print(f"observed {len(paths)} scenes ({time.perf_counter() - t0:.0f} s)", flush=True)
    before = None
    if args.baseline:
        tmp = os.path.join(args.cache, f"baseline_{os.getpid()}.json")
        cmd = [sys.executable, os.path.abspath(__file__), "--eval-only", "--root", args.baseline]
        cmd += ["--scenes", str(args.scenes), "--first-seed", str(args.first_seed)]
        cmd += ["--n-objects", str(args.n_objects), "--objects", args.objects]
        cmd += ["--sigma", str(args.sigma), "--min-visible-px", str(args.min_visible_px)]
        cmd += ["--cache", args.cache, "--json", tmp]
        env = dict(os.environ, PYTHONPATH=os.path.abspath(args.baseline))
        subprocess.run(cmd, check=True, env=env, cwd=os.path.abspath(args.baseline))
        with open(tmp) as f:
            before = json.load(f)
        os.remove(tmp)
    after = run_eval(paths, args.sigma, args.min_visible_px)
    print(
        f"\n{args.scenes} scenes (seeds {args.first_seed}..{args.first_seed + args.scenes - 1}),"
        f" objects={args.objects}, depth noise {args.sigma * 1e3:.1f} mm"
        + (f"; before = {args.baseline}" if before else "")
    )
    print_table(after, before)
    print(
        "\nworst stick-outs:",
        [(r["seed"], r["kind"], round(1e3 * r["stick_out"], 1)) for r in after["worst"][:6]],
    )
    if args.json:
        _write_json(args.json, {"after": after, "before": before, "args": vars(args)})
    if args.first_frame:
        ff = first_frame(paths[0][1], args.first_frame, os.path.abspath(args.root or _ROOT))
        print(
            f"first frame of a fresh process (median of {args.first_frame}): import perception"
            f" {ff['import_wall']:.3f} s wall / {ff['import_cpu']:.3f} s CPU, first perceive"
            f" {ff['first_wall']:.3f} s wall / {ff['first_cpu']:.3f} s CPU"
        )
    if args.figure:
        seed = args.first_seed if args.figure_seed is None else args.figure_seed
        z = np.load(observe(seed, args.n_objects, args.objects, args.cache), allow_pickle=False)
        draw_figure(args.figure, seed, {k: z[k] for k in z.files}, args.sigma)
        print(f"figure -> {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
