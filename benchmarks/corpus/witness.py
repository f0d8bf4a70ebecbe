"""Witnesses for the corpus: a verified RRT-Connect path, or an infeasibility certificate.

Run (resumable; scenes that already have a witness file are skipped)::

    nohup nice -n 10 .venv/bin/python benchmarks/corpus/witness.py \
        [--time-limit 120] [--workers 1] [--budget SECONDS] [--family NAME] \
        > /tmp/witness.log 2>&1 &
    .venv/bin/python benchmarks/corpus/witness.py --certificates-only

For each scene in ``scenes/`` it writes ``witnesses/<scene>.json``::

    {scene, family, expected, planner, seed, time_s, verified, timed_out, min_body_clearance,
     poses, status, reason, check_reason, certificate, ...}

* A feasible-by-design or unknown scene gets OMPL RRT-Connect (``plan_ompl``, the project's
  exact body checker, ``time_limit`` s, fixed seed) and the path is re-verified by the
  independent dense check ``retrieval.validation.check_path`` at its default resolution (1 mm,
  0.5 deg): ``verified`` is that check's verdict. A run that finds nothing in the time limit is
  stored as unresolved (``verified: false, timed_out: true``). Where the scene carries a path
  known by construction (``meta.design_path``), RRT-Connect gets ``--design-limit`` seconds
  (default 15) and, if it finds nothing, that path is checked and, if it passes, stored as the
  witness with ``planner: "design"`` (the RRT-Connect attempt stays in ``rrtconnect``).
* A scene with ``meta.expected == "infeasible"`` gets the certificate of
  ``retrieval.planning._certificate.infeasibility_certificate`` when that module exists
  (``certificate: null`` otherwise; re-run with ``--certificates-only`` to fill them in), plus a
  short RRT-Connect sanity run (``--sanity-limit``, default 5 s): a verified path there means
  the construction is wrong, and is stored as such. ``--certificates-only`` also tries the
  certificate on every unresolved scene (a random scene without a path may be provably
  infeasible).

Each scene runs in a fresh worker process (OMPL seeds its generator once per process, so this
is what makes ``seed`` mean the same for every scene), at most ``--workers`` at a time (default
one: the machine is shared), each lowered to nice 10.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import time
import traceback
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SCENES_DIR = HERE / "scenes"
WITNESS_DIR = HERE / "witnesses"

__all__ = ["witness_scene", "certificate_for", "load_witness", "main"]


def _scene_paths(scenes_dir, families=None, names=None):
    paths = sorted(p for p in Path(scenes_dir).glob("*.json") if p.name != "index.json")
    if families:
        paths = [p for p in paths if any(p.stem.startswith(f + "-") for f in families)]
    if names:
        paths = [p for p in paths if p.stem in names]
    return paths


# Families in the order of their expected RRT-Connect cost (pilot runs), cheapest first.
COST_ORDER = (
    "infeasible-2d",
    "infeasible-3d",
    "random-3d",
    "random-2d",
    "shelf-2d",
    "room-3d",
    "slim-corridor-2d",
    "tunnel-3d",
    "rotate-gap-2d",
    "bar-maze-2d",
)


def _cost_rank(stem):
    for i, fam in enumerate(COST_ORDER):
        if stem.startswith(fam + "-"):
            return i
    return len(COST_ORDER)


def load_witness(path):
    """The stored witness dict of a scene file or witness file path (None if absent)."""
    path = Path(path)
    if path.parent.name != WITNESS_DIR.name:
        path = path.parent.parent / WITNESS_DIR.name / path.name
    return json.loads(path.read_text()) if path.exists() else None


def certificate_for(scn):
    """``infeasibility_certificate(scn).to_dict()`` when the module exists, else None.

    Returns
    -------
    (certificate or None, note)
        ``note`` says why there is none (module absent, no certificate found, error).
    """
    try:
        from retrieval.planning._certificate import infeasibility_certificate
    except ImportError as e:
        return None, f"certificate module unavailable: {e}"
    try:
        cert = infeasibility_certificate(scn)
    except Exception as e:  # noqa: BLE001 - recorded, the run goes on
        return None, f"certificate error: {type(e).__name__}: {e}"
    if cert is None:
        return None, "no certificate found"
    return (cert.to_dict() if hasattr(cert, "to_dict") else cert), "certified"


def _ompl():
    """The OMPL wrapper and the body checker, wherever this checkout keeps them.

    They move from ``retrieval.benchmark`` to ``retrieval.planning`` (issue 14: the plan call
    escalates to OMPL); the witness code runs against either layout.
    """
    try:
        from retrieval.planning import _collision as col
        from retrieval.planning import _ompl as om
    except ImportError:
        from retrieval.benchmark import _collision as col
        from retrieval.benchmark import _ompl as om
    return {
        "plan_ompl": om.plan_ompl,
        "BodyChecker": col.BodyChecker,
        "unwrap_headings": col.unwrap_headings,
        "resolution": col.resolution,
    }


def _code_rev():
    """Which ``retrieval`` computed the witness: ``$CORPUS_CODE_REV``, else the git commit of
    the imported package's checkout (``+dirty`` when its ``retrieval/`` has local changes)."""
    rev = os.environ.get("CORPUS_CODE_REV")
    if rev:
        return rev
    import subprocess

    import retrieval

    root = Path(retrieval.__file__).resolve().parent.parent
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "retrieval"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return f"unknown ({root})"
    return head + ("+dirty" if dirty else "")


def _margin(scn):
    """Checker margin: far below the tightest designed clearance (slim corridors leave 1 % of
    the shortest semi-axis each side), and never above the benchmark default (half a step)."""
    step, _ = _ompl()["resolution"](scn)
    return min(0.5 * step, 0.002 * float(np.min(scn.robot.axes)))


def _rrtconnect(scn, time_limit, seed):
    from retrieval.validation import check_path

    plan_ompl = _ompl()["plan_ompl"]
    t0 = time.perf_counter()
    r = plan_ompl(scn, planner="rrtconnect", time_limit=time_limit, seed=seed, margin=_margin(scn))
    out = {
        "status": r.status,
        "reason": r.reason,
        "time_s": float(r.time_s),
        "timed_out": r.reason == "timeout",
        "ompl_checks": r.info.get("checks"),
        "margin_m": r.info.get("margin_m"),
        "verified": False,
        "min_body_clearance": None,
        "check_reason": None,
        "poses": None,
    }
    if r.poses is not None:
        chk = check_path(scn, r.poses)
        out.update(
            verified=bool(chk.ok),
            min_body_clearance=float(chk.min_body_clearance),
            check_reason=chk.reason,
            poses=np.asarray(r.poses, float).tolist(),
            check_s=time.perf_counter() - t0 - float(r.time_s),
        )
    return out


def _window(scn, p, q, pad):
    """Workspace box around two poses, ``pad`` beyond both, clipped to the scene's box."""
    d = scn.dim
    lo = np.maximum(np.minimum(p[:d], q[:d]) - pad, scn.lower)
    hi = np.minimum(np.maximum(p[:d], q[:d]) + pad, scn.upper)
    return lo, hi


def _wrap_heading(pose, dim):
    """A 2D pose with its heading in [-pi, pi) exactly (3D poses unchanged).

    ``plan_ompl`` wraps headings by ``(h + pi) % (2 pi) - pi``, which rounds to exactly +pi
    for headings a few ulps below -pi (a hop ending at -3.1415926535897936); OMPL's SO(2)
    bounds are [-pi, pi) and it then rejects the start ("start tree could not be
    initialized").
    """
    pose = np.array(pose, float)
    if dim == 2 and len(pose) == 3:
        h = math.remainder(float(pose[2]), 2.0 * math.pi)
        pose[2] = h - 2.0 * math.pi if h >= math.pi else h
    return pose


def _rrtconnect_waypoints(scn, time_limit, seed):
    """RRT-Connect between consecutive waypoints (``meta.waypoints``), each hop in a local box.

    A hop's scenario is the scene with the start and goal replaced by the two waypoints and
    the workspace shrunk to their bounding box padded by twice the robot's bounding radius
    (a path inside a sub-box of the workspace is a path of the scene; sampling the small box
    is what makes the narrow turns reachable in the time). A hop between two waypoints whose
    straight motion the exact checker passes is taken as it is. Waypoints that are not free
    are skipped (their neighbours' hop spans them). The concatenated path is verified by the
    dense check on the whole scene like any other.
    """
    from retrieval.validation import check_path

    api = _ompl()
    plan_ompl, BodyChecker, unwrap_headings = (
        api["plan_ompl"],
        api["BodyChecker"],
        api["unwrap_headings"],
    )

    t0 = time.perf_counter()
    d = scn.dim
    W = np.asarray(scn.meta["waypoints"], float)
    checker = BodyChecker(scn, margin=_margin(scn))
    inner = checker.valid(W[1:-1]) if len(W) > 2 else np.zeros(0, bool)
    W = np.vstack([W[:1], W[1:-1][inner], W[-1:]])
    pad = 2.0 * float(scn.robot.bounding_radius)
    rows, hops = [W[:1]], []
    for k in range(len(W) - 1):
        left = time_limit - (time.perf_counter() - t0)
        if left <= 0:
            return {"status": "failure", "reason": "timeout", "hops": hops, "waypoints": len(W)}
        lo, hi = _window(scn, W[k], W[k + 1], pad)
        goal = W[k + 1] if k < len(W) - 2 else np.asarray(scn.goal, float)
        sub = scn.replace(
            start=tuple(_wrap_heading(W[k], d)),
            goal=tuple(_wrap_heading(goal, d)),
            workspace_lower=tuple(lo),
            workspace_upper=tuple(hi),
        )
        if k < len(W) - 2 and checker.motions_valid(W[k][None], W[k + 1][None])[0]:
            # The straight motion is free (the exact checker's continuous test): no search.
            # RRT-Connect rarely finds it in 3D, where random orientations almost never line
            # up with a tunnel.
            rows.append(W[k + 1][None].copy())
            hops.append({"time_s": 0.0, "status": "success", "reason": None, "direct": True})
            continue
        for _attempt in range(3):
            # A hop that fails at once (OMPL once refused a valid start: "start tree could not
            # be initialized") is tried again while time is left.
            left = time_limit - (time.perf_counter() - t0)
            r = plan_ompl(
                sub,
                planner="rrtconnect",
                time_limit=max(left, 1e-3),
                seed=seed,
                margin=_margin(scn),
            )
            hops.append({"time_s": float(r.time_s), "status": r.status, "reason": r.reason})
            if r.poses is not None or time_limit - (time.perf_counter() - t0) <= 0:
                break
        if r.poses is None:
            return {
                "status": "failure",
                "reason": r.reason or "hop_failed",
                "hop": k,
                "hops": hops,
                "waypoints": len(W),
            }
        rows.append(np.asarray(r.poses, float)[1:])
        W[k + 1] = rows[-1][-1]  # where the hop really ended (the goal orientation is free)
    P = np.vstack(rows)
    P[0] = np.asarray(scn.start, float)
    if d == 2:
        P = unwrap_headings(P)  # hops restart at wrapped headings: join them the short way
    chk = check_path(scn, P)
    return {
        "status": "success",
        "reason": None,
        "time_s": time.perf_counter() - t0,
        "verified": bool(chk.ok),
        "min_body_clearance": float(chk.min_body_clearance),
        "check_reason": chk.reason,
        "poses": P.tolist(),
        "hops": hops,
        "waypoints": len(W),
    }


def _design(scn):
    from retrieval.validation import check_path

    dp = scn.meta.get("design_path")
    if not dp:
        return None
    chk = check_path(scn, np.asarray(dp, float))
    return {
        "verified": bool(chk.ok),
        "min_body_clearance": float(chk.min_body_clearance),
        "check_reason": chk.reason,
        "poses": dp,
    }


def witness_scene(
    path, time_limit=120.0, seed=0, sanity_limit=5.0, design_limit=15.0, plain_limit=10.0
):
    """Compute the witness record of one scene file (see the module docstring).

    Scenes with a path known by construction (``meta.design_path``) give RRT-Connect only
    ``design_limit`` seconds before that path is checked instead (the witness budget is
    better spent on scenes that have no other witness). Scenes with waypoints by construction
    (``meta.waypoints``) give plain RRT-Connect ``plain_limit`` seconds, then RRT-Connect between
    the waypoints in local boxes for the rest of ``time_limit``.
    """
    from retrieval.scenario import load_scenario

    scn = load_scenario(path)
    meta = scn.meta
    rec = {
        "scene": scn.name,
        "family": meta.get("family"),
        "dim": scn.dim,
        "hard": bool(meta.get("hard", False)),
        "expected": meta.get("expected", "unknown"),
        "planner": "rrtconnect",
        "seed": int(seed),
        "time_limit_s": float(time_limit),
        "certificate": None,
    }
    t0 = time.perf_counter()
    if rec["expected"] == "infeasible":
        cert, note = certificate_for(scn)
        rec["certificate"], rec["certificate_note"] = cert, note
        rec["certificate_code"] = _code_rev()
        r = _rrtconnect(scn, sanity_limit, seed)
        rec.update(r, time_limit_s=float(sanity_limit))
        if r["verified"]:
            rec["construction_error"] = "a verified path exists in a scene built infeasible"
    else:
        limit = time_limit
        if meta.get("design_path"):
            limit = min(time_limit, design_limit)
        elif meta.get("waypoints"):
            limit = min(time_limit, plain_limit)
        r = _rrtconnect(scn, limit, seed)
        rec.update(r, time_limit_s=float(limit))
        if not r["verified"] and meta.get("waypoints"):
            left = time_limit - (time.perf_counter() - t0)
            wr = _rrtconnect_waypoints(scn, left, seed)
            rec["rrtconnect"] = {k: r[k] for k in ("status", "reason", "time_s", "timed_out")}
            rec["waypoint_run"] = {k: wr.get(k) for k in ("status", "reason", "hops", "waypoints")}
            if wr.get("verified"):
                rec.update(
                    planner="rrtconnect-waypoints",
                    status="success",
                    reason=None,
                    timed_out=False,
                    verified=True,
                    time_s=float(wr["time_s"]),
                    min_body_clearance=wr["min_body_clearance"],
                    check_reason=None,
                    poses=wr["poses"],
                    time_limit_s=float(time_limit),
                )
            else:
                rec.update(
                    timed_out=wr.get("reason") == "timeout", check_reason=wr.get("check_reason")
                )
        if not r["verified"]:
            d = _design(scn)
            if d is not None and d["verified"]:
                rec["rrtconnect"] = {k: r[k] for k in ("status", "reason", "time_s", "timed_out")}
                rec.update(d, planner="design", status="success", reason=None, timed_out=False)
    rec["wall_s"] = time.perf_counter() - t0
    rec["code"] = _code_rev()
    return rec


def _child(path, out_path, time_limit, seed, sanity_limit, design_limit, plain_limit):
    """Worker process body: lower the priority, compute, write atomically."""
    from retrieval.scenario import write_atomic

    try:
        if os.nice(0) < 10:
            os.nice(10 - os.nice(0))
    except OSError:
        pass
    try:
        rec = witness_scene(path, time_limit, seed, sanity_limit, design_limit, plain_limit)
    except Exception as e:  # noqa: BLE001 - one bad scene must not stop the corpus
        rec = {
            "scene": Path(path).stem,
            "verified": False,
            "error": f"{type(e).__name__}: {e}",
            "traceback": traceback.format_exc(),
        }
    write_atomic(out_path, json.dumps(rec, indent=1))


def _certificates_only(paths, out_dir):
    from retrieval.scenario import load_scenario, write_atomic

    n = 0
    for p in paths:
        w = out_dir / p.name
        rec = json.loads(w.read_text()) if w.exists() else None
        scn = load_scenario(p)
        # Built infeasible, or unresolved (no verified path): a certificate settles either.
        if scn.meta.get("expected") != "infeasible" and (rec is None or rec.get("verified")):
            continue
        cert, note = certificate_for(scn)
        rec = rec or {
            "scene": scn.name,
            "family": scn.meta.get("family"),
            "dim": scn.dim,
            "hard": bool(scn.meta.get("hard")),
            "expected": "infeasible",
            "verified": False,
            "poses": None,
        }
        rec["certificate"], rec["certificate_note"] = cert, note
        rec["certificate_code"] = _code_rev()
        write_atomic(w, json.dumps(rec, indent=1))
        n += cert is not None
        print(f"{scn.name}: {note}", flush=True)
    print(f"{n} certificates", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=Path, default=SCENES_DIR)
    ap.add_argument("--out", type=Path, default=WITNESS_DIR)
    ap.add_argument("--time-limit", type=float, default=120.0, help="RRT-Connect seconds/scene")
    ap.add_argument(
        "--sanity-limit",
        type=float,
        default=5.0,
        help="RRT-Connect seconds on scenes built infeasible",
    )
    ap.add_argument(
        "--design-limit",
        type=float,
        default=15.0,
        help="RRT-Connect seconds on scenes with a path known by construction",
    )
    ap.add_argument(
        "--plain-limit",
        type=float,
        default=10.0,
        help="plain RRT-Connect seconds on scenes with waypoints (then local hops)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument(
        "--budget", type=float, default=None, help="total seconds; no new scene starts after it"
    )
    ap.add_argument("--family", action="append", help="only these families (repeatable)")
    ap.add_argument("--scene", action="append", help="only these scene names (repeatable)")
    ap.add_argument("--force", action="store_true", help="recompute existing witnesses")
    ap.add_argument(
        "--retry-unresolved",
        action="store_true",
        help="recompute witnesses that are not verified (and not certified)",
    )
    ap.add_argument(
        "--certificates-only",
        action="store_true",
        help="only (re)compute certificates of the scenes built infeasible",
    )
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    paths = _scene_paths(args.scenes, args.family, args.scene)
    if args.certificates_only:
        _certificates_only(paths, args.out)
        return

    def todo(p):
        w = args.out / p.name
        if args.force or not w.exists():
            return True
        if args.retry_unresolved:
            rec = json.loads(w.read_text())
            return not rec.get("verified") and rec.get("certificate") is None
        return False

    # Cheap families first, so that a run cut short by the budget has witnessed the most scenes.
    jobs = sorted((p for p in paths if todo(p)), key=lambda p: (_cost_rank(p.stem), p.stem))
    print(f"{len(jobs)} of {len(paths)} scenes to witness", flush=True)
    ctx = mp.get_context("fork")
    t0 = time.monotonic()
    running = {}  # process -> (path, start time)
    queue = list(jobs)
    done = 0
    while queue or running:
        over = args.budget is not None and time.monotonic() - t0 > args.budget
        while queue and not over and len(running) < max(1, args.workers):
            p = queue.pop(0)
            proc = ctx.Process(
                target=_child,
                args=(
                    str(p),
                    str(args.out / p.name),
                    args.time_limit,
                    args.seed,
                    args.sanity_limit,
                    args.design_limit,
                    args.plain_limit,
                ),
            )
            proc.start()
            running[proc] = (p, time.monotonic())
        if over and queue:
            print(f"budget reached: {len(queue)} scenes left for a later run", flush=True)
            queue = []
        for proc in list(running):
            proc.join(timeout=0.2)
            if proc.exitcode is None:
                continue
            p, ts = running.pop(proc)
            done += 1
            w = args.out / p.name
            rec = json.loads(w.read_text()) if w.exists() else {}
            tag = (
                "verified"
                if rec.get("verified")
                else "certified"
                if rec.get("certificate")
                else "infeasible-marked, no certificate"
                if rec.get("expected") == "infeasible"
                else "timeout"
                if rec.get("timed_out")
                else rec.get("error") or rec.get("check_reason") or rec.get("reason") or "failed"
            )
            print(
                f"[{done}/{len(jobs)} {time.monotonic() - t0:7.0f}s] {p.stem}: {tag} "
                f"({rec.get('planner')}, {time.monotonic() - ts:.1f}s)",
                flush=True,
            )
    _summary(args.out, paths)


def _summary(out_dir, paths):
    recs = [
        json.loads((out_dir / p.name).read_text()) for p in paths if (out_dir / p.name).exists()
    ]
    ver = sum(bool(r.get("verified")) and r.get("expected") != "infeasible" for r in recs)
    to = sum(bool(r.get("timed_out")) and r.get("expected") != "infeasible" for r in recs)
    inf = sum(r.get("expected") == "infeasible" for r in recs)
    cert = sum(r.get("certificate") is not None for r in recs)
    t = sum(float(r.get("wall_s") or 0.0) for r in recs)
    print(
        f"witnessed {ver}, timed out {to}, infeasible-marked {inf} ({cert} certified), "
        f"{len(recs)} of {len(paths)} scenes done, {t:.0f} s of witness time",
        flush=True,
    )


if __name__ == "__main__":
    sys.exit(main())
