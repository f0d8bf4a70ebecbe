"""``retrieval perceive``: render a generated shelf scene, run the pipeline, compare with truth.

Also the simulator glue shared with ``benchmarks/bench_perception.py``. It lives in the top
layer (it imports ``robots`` to render the scene and ``perception`` to perceive it). Only light
package roots are imported here (``retrieval --help`` loads every subcommand's module):
``perception.perceive`` loads its stages on first use, OpenCV is imported inside the functions
that draw and encode the overlay.
"""

from __future__ import annotations

import json
import os

import numpy as np

import perception
import robots
from retrieval.errors import ValidationError
from retrieval.files import atomic_path, write_atomic

__all__ = [
    "register",
    "run",
    "observe_scene",
    "evaluate",
    "overlay_image",
    "write_json_atomic",
]


def observe_scene(seed, n_objects=8, width=640, height=480, objects="mixed"):
    """Generate scene ``seed`` (neighbours ``objects``: ``"sq"``, ``"mesh"`` or ``"mixed"``),
    render the wrist camera, read the ground truth.

    Returns
    -------
    scene : robots.ShelfScene
    obs : robots.Observation
    truth : list of robots.SceneObject
        Poses as read back from the simulator.
    """
    scene = robots.generate_scene(int(seed), n_objects=int(n_objects), objects=objects)
    with robots.Simulation(scene) as sim:
        obs = sim.observe(width=int(width), height=int(height))
        truth = sim.ground_truth()
    return scene, obs, truth


def evaluate(result, truths, gate=0.02):
    """Per-object errors of a PerceptionResult against ground-truth footprints.

    Parameters
    ----------
    result : PerceptionResult
    truths : list of Superellipse
    gate : float
        Matching gate (m), see :func:`perception.match_objects`.

    Returns
    -------
    dict
        ``matches`` (list of dicts with ``truth``, ``fit`` indices and the errors),
        ``missed`` (truth indices), ``spurious`` (fit indices).
    """
    fits = result.superellipses
    pairs = perception.match_objects(truths, fits, gate=gate)
    matches = []
    for ti, fi in pairs:
        e = perception.object_errors(truths[ti], fits[fi])
        e.update(truth=ti, fit=fi, flagged=result.objects[fi].quality.flagged)
        matches.append(e)
    got_t = {p[0] for p in pairs}
    got_f = {p[1] for p in pairs}
    return {
        "matches": matches,
        "missed": [i for i in range(len(truths)) if i not in got_t],
        "spurious": [i for i in range(len(fits)) if i not in got_f],
    }


def overlay_image(depth, result, K, T, truths=()):
    """Depth image (grey) with fitted outlines (green, red if flagged) and truth (blue), BGR."""
    import cv2  # heavy optional dependency (perception extra)

    d = np.asarray(depth, dtype=float)
    ok = np.isfinite(d)
    img = np.zeros(d.shape, np.uint8)
    if ok.any():
        lo, hi = np.percentile(d[ok], [1, 99])
        img[ok] = np.clip(255 * (1 - (d[ok] - lo) / max(hi - lo, 1e-9)), 0, 255).astype(np.uint8)
    out = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)

    def draw(sq, h, color):
        xy = sq.sample_boundary(180)
        world = np.column_stack([xy, np.full(len(xy), h)])
        cam = (world - T[:3, 3]) @ T[:3, :3]
        good = cam[:, 2] > 1e-6
        if good.sum() < 3:
            return
        uv = cam[good, :2] / cam[good, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        pts = np.round(uv * 4).astype(np.int32).reshape(-1, 1, 2)  # 2 bits of sub-pixel
        cv2.polylines(out, [pts], True, color, 1, cv2.LINE_AA, shift=2)

    z0 = 0.0 if result.plane is None else float(-result.plane.offset)
    for t in truths:
        draw(t.footprint, z0 + t.height, (255, 128, 0))
    for o in result.objects:
        draw(o.sq, z0 + o.height, (0, 0, 255) if o.quality.flagged else (0, 255, 0))
    return out


def write_json_atomic(path, data):
    """Write JSON to a temporary file in the same directory, then rename over ``path``."""
    write_atomic(path, json.dumps(data, indent=2))


def _write_png_atomic(path, img):
    import cv2  # heavy optional dependency (perception extra)

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"could not encode {os.path.abspath(path)}")
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(buf.tobytes())


def register(subparsers):
    p = subparsers.add_parser(
        "perceive",
        help="fit superellipses to a simulated depth image and compare with ground truth",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("--seed", type=int, default=0, help="scene seed (robots.generate_scene)")
    p.add_argument("--n-objects", type=int, default=8, help="obstacles besides the target")
    p.add_argument(
        "--objects",
        choices=("sq", "mesh", "mixed"),
        default="mixed",
        help="neighbours: superellipse prisms, pybullet_data meshes, or about half each",
    )
    p.add_argument("--noise", type=float, default=0.0, help="Gaussian depth noise sigma (m)")
    p.add_argument("--dropout", type=float, default=0.0, help="fraction of pixels dropped")
    p.add_argument("--json", required=True, metavar="OUT", help="result file (JSON)")
    p.add_argument("--png", metavar="OUT", help="overlay of the fitted outlines on the depth")
    p.set_defaults(func=run)


def run(args):
    for name in ("noise", "dropout"):
        v = getattr(args, name)
        if not np.isfinite(v) or v < 0 or (name == "dropout" and v >= 1):
            raise ValidationError(name, v, "expected >= 0 (dropout < 1)")
    for path in (args.json, args.png):
        if path and not os.path.isdir(os.path.dirname(os.path.abspath(path))):
            raise ValidationError("output", path, "directory does not exist")
    scene, obs, truth = observe_scene(args.seed, args.n_objects, 640, 480, args.objects)
    depth = perception.add_depth_noise(
        obs.depth, args.noise, args.dropout, np.random.default_rng(args.seed)
    )
    K = obs.intrinsics
    result = perception.perceive(depth, K, obs.camera_pose, params=perception.shelf_params(scene))
    truths = [t.footprint for t in truth]
    ev = evaluate(result, truths)
    out = {
        "seed": args.seed,
        "noise": args.noise,
        "dropout": args.dropout,
        "result": result.to_dict(),
        "truth": [t.to_dict() for t in truth],
        "errors": ev,
    }
    write_json_atomic(args.json, out)
    if args.png:
        _write_png_atomic(args.png, overlay_image(depth, result, K, obs.camera_pose, truth))
    m = ev["matches"]
    cen = np.median([e["center"] for e in m]) * 1e3 if m else float("nan")
    iou = np.median([e["iou"] for e in m]) if m else float("nan")
    print(
        f"seed {args.seed}: {result.status}, {len(result.objects)} fitted / {len(truths)} true, "
        f"{len(ev['missed'])} missed, {len(ev['spurious'])} spurious, "
        f"centre error median {cen:.2f} mm, IoU median {iou:.3f}, "
        f"{result.timings['total'] * 1e3:.0f} ms -> {args.json}"
    )
    return 0 if result.status == "ok" else 1
