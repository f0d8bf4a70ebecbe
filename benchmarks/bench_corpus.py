"""The planner over the hard corpus (``benchmarks/corpus``): solved, time, clearance, stage.

Run::

    .venv/bin/python benchmarks/bench_corpus.py [--subset 2d|3d|hard|all] [--time-limit 10] \
        [--json OUT] [--markdown OUT] [--family NAME] [--limit N]

Each scene runs ``retrieval.planning.plan(scene, time_limit=...)``; every success is re-checked
by the independent dense check (``retrieval.validation.check_path`` at its default 1 mm /
0.5 deg): a success that fails it is a *false success*. Each scene's status comes from its
stored witness (``benchmarks/corpus/witnesses/<scene>.json``, see ``corpus/witness.py``):

* witnessed-feasible: a path verified by the dense check;
* certified-infeasible: an infeasibility certificate is stored;
* unresolved: neither (counted and listed, never scored as solved or failed).

A *false-infeasible* is a failure whose reason names a cause (``passage_too_narrow``,
``start_in_collision``, ``goal_in_collision``) on a scene with a verified witness.

The table has one row per family, per dimension, for the hard scenes of each dimension and
overall: scenes, witnessed, certified, unresolved, solved (of witnessed), solved within 10 s,
median plan time over the witnessed scenes (failures count with the time they took), median
min body clearance of the solved ones, stage counts (``details["stage"]``, "roadmap" when
absent), false successes, false-infeasible. Failures on witnessed scenes are listed with
reason and message. Results are written atomically; the markdown is also printed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
CORPUS = ROOT / "corpus"
CAUSES = ("passage_too_narrow", "start_in_collision", "goal_in_collision")
FAST_S = 10.0


def _witness_status(w):
    """``"witnessed"``, ``"certified"`` or ``"unresolved"`` for a stored witness (or None)."""
    if w is None:
        return "unresolved"
    if w.get("verified"):
        return "witnessed"
    if w.get("certificate") is not None:
        return "certified"
    return "unresolved"


def _select(paths, subset, families):
    from retrieval.scenario import read_mapping

    out = []
    for p in paths:
        d = read_mapping(p)
        m = d.get("meta") or {}
        if families and m.get("family") not in families:
            continue
        if subset == "2d" and d["dim"] != 2 or subset == "3d" and d["dim"] != 3:
            continue
        if subset == "hard" and not m.get("hard"):
            continue
        out.append(p)
    return out


def run_scene(path, witness_dir, time_limit):
    """Plan one scene and score it; a dict row."""
    from retrieval.planning import plan
    from retrieval.scenario import load_scenario
    from retrieval.validation import check_path

    scn = load_scenario(path)
    m = scn.meta
    wp = Path(witness_dir) / Path(path).name
    w = json.loads(wp.read_text()) if wp.exists() else None
    row = {
        "scene": scn.name,
        "family": m.get("family", "?"),
        "dim": scn.dim,
        "hard": bool(m.get("hard", False)),
        "expected": m.get("expected", "unknown"),
        "witness": _witness_status(w),
        "witness_planner": (w or {}).get("planner") if _witness_status(w) == "witnessed" else None,
    }
    t0 = time.perf_counter()
    try:
        p = plan(scn, time_limit=time_limit)
    except Exception as e:  # noqa: BLE001 - an exception is a failure of the planner, recorded
        row.update(
            ok=False,
            reason="exception",
            message=f"{type(e).__name__}: {e}",
            time_s=time.perf_counter() - t0,
            stage=None,
            min_distance=None,
            check_ok=None,
            false_success=False,
        )
    else:
        wall = time.perf_counter() - t0
        row.update(
            ok=bool(p.ok),
            reason=p.reason,
            message=p.message,
            time_s=float(p.timing_s.get("total", wall)) if p.timing_s else wall,
            wall_s=wall,
            stage=(p.details or {}).get("stage", "roadmap") if p.ok else None,
            min_distance=float(p.min_distance) if p.ok and np.isfinite(p.min_distance) else None,
            check_ok=None,
            false_success=False,
        )
        if p.ok:
            chk = check_path(scn, np.asarray(p.poses, float))
            row.update(
                check_ok=bool(chk.ok),
                check_reason=chk.reason,
                check_min_clearance=float(chk.min_body_clearance),
                false_success=not chk.ok,
            )
    row["false_infeasible"] = (
        not row["ok"] and row["reason"] in CAUSES and row["witness"] == "witnessed"
    )
    return row


def _median(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def summarize(rows):
    """Per-group counts and medians (see the module docstring); a dict group -> stats."""
    groups = {}
    for r in rows:
        keys = [r["family"], f"all {r['dim']}D", "all"]
        if r["hard"]:
            keys.append(f"hard {r['dim']}D")
        for k in keys:
            groups.setdefault(k, []).append(r)
    out = {}
    for k, rs in groups.items():
        wit = [r for r in rs if r["witness"] == "witnessed"]
        solved = [r for r in wit if r["ok"] and not r["false_success"]]
        stages = {}
        for r in rs:
            if r["ok"]:
                stages[r["stage"] or "roadmap"] = stages.get(r["stage"] or "roadmap", 0) + 1
        out[k] = {
            "scenes": len(rs),
            "witnessed": len(wit),
            "certified": sum(r["witness"] == "certified" for r in rs),
            "unresolved": sum(r["witness"] == "unresolved" for r in rs),
            "solved": len(solved),
            "solved_10s": sum(r["time_s"] <= FAST_S for r in solved),
            "solved_pct": 100.0 * len(solved) / len(wit) if wit else None,
            "median_time_s": _median([r["time_s"] for r in wit]),
            "median_clearance_m": _median([r["min_distance"] for r in solved]),
            "stages": stages,
            "false_success": sum(r["false_success"] for r in rs),
            "false_infeasible": sum(r["false_infeasible"] for r in rs),
        }
    return out


def _order(k):
    head = ("all", "all 2D", "all 3D", "hard 2D", "hard 3D")
    return (0, head.index(k)) if k in head else (1, k)


def _fmt(x, nd=3):
    if x is None:
        return "-"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


def render_markdown(rows, summary, meta):
    lines = [
        f"# Corpus benchmark: {meta['n']} scenes, time limit {meta['time_limit']} s",
        "",
        f"retrieval `{meta['commit']}` ({meta['retrieval']}), {meta['date']}, "
        f"subset `{meta['subset']}`, "
        f"{meta['elapsed_s']:.0f} s",
        "",
        "| group | scenes | witnessed | certified | unresolved | solved (of witnessed) | "
        "solved <= 10 s | median time s | median clearance mm | stages | false successes | "
        "false-infeasible |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for k in sorted(summary, key=_order):
        s = summary[k]
        pct = f" ({s['solved_pct']:.1f} %)" if s["solved_pct"] is not None else ""
        clr = s["median_clearance_m"]
        st = ", ".join(f"{a}: {b}" for a, b in sorted(s["stages"].items())) or "-"
        name = f"**{k}**" if k in ("all", "all 2D", "all 3D", "hard 2D", "hard 3D") else k
        lines.append(
            f"| {name} | {s['scenes']} | {s['witnessed']} | {s['certified']} | {s['unresolved']} "
            f"| {s['solved']}{pct} | {s['solved_10s']} | {_fmt(s['median_time_s'])} "
            f"| {_fmt(clr * 1e3 if clr is not None else None, 2)} | {st} "
            f"| {s['false_success']} | {s['false_infeasible']} |"
        )
    fails = [
        r for r in rows if r["witness"] == "witnessed" and not (r["ok"] and not r["false_success"])
    ]
    lines += ["", f"## Failures on witnessed scenes ({len(fails)})", ""]
    if fails:
        lines += ["| scene | reason | time s | message |", "|---|---|---|---|"]
        for r in fails:
            msg = (r.get("message") or "").replace("|", "/").replace("\n", " ")
            reason = "false success" if r["false_success"] else r["reason"]
            lines.append(f"| {r['scene']} | {reason} | {r['time_s']:.2f} | {msg[:160]} |")
    unres = [r["scene"] for r in rows if r["witness"] == "unresolved"]
    lines += ["", f"## Unresolved scenes ({len(unres)})", "", ", ".join(unres) or "none"]
    other = [r for r in rows if r["witness"] != "witnessed" and r["ok"]]
    if other:
        lines += ["", "## Successes on scenes without a witness", ""]
        lines += [f"- {r['scene']} ({r['witness']}, check ok: {r['check_ok']})" for r in other]
    return "\n".join(lines) + "\n"


def _code():
    """Which ``retrieval`` runs: ``$CORPUS_CODE_REV`` if set, else the git commit of the
    imported package's checkout, ``+dirty`` when its ``retrieval/`` has uncommitted changes
    (taken before the run: a commit landing meanwhile does not relabel it)."""
    import os

    import retrieval

    root = Path(retrieval.__file__).resolve().parent.parent
    rev = os.environ.get("CORPUS_CODE_REV")
    if rev:
        return rev, str(root)

    def git(*args):
        return subprocess.run(
            ["git", "-C", str(root), *args], text=True, capture_output=True, check=True
        ).stdout.strip()

    try:
        rev = git("rev-parse", "--short", "HEAD")
        rev += "+dirty" if git("status", "--porcelain", "--", "retrieval") else ""
    except (OSError, subprocess.CalledProcessError):
        rev = "unknown"
    return rev, str(root)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subset", choices=("2d", "3d", "hard", "all"), default="all")
    ap.add_argument("--time-limit", type=float, default=10.0)
    ap.add_argument("--json", type=Path, help="write rows and summary here")
    ap.add_argument("--markdown", type=Path, help="write the table here")
    ap.add_argument("--scenes", type=Path, default=CORPUS / "scenes")
    ap.add_argument("--witnesses", type=Path, default=CORPUS / "witnesses")
    ap.add_argument("--family", action="append", help="only these families (repeatable)")
    ap.add_argument("--limit", type=int, help="only the first N selected scenes (a smoke run)")
    args = ap.parse_args(argv)
    from tqdm import tqdm

    from retrieval.scenario import write_atomic

    paths = sorted(p for p in args.scenes.glob("*.json") if p.name != "index.json")
    paths = _select(paths, args.subset, args.family)[: args.limit]
    code, code_root = _code()
    t0 = time.perf_counter()
    rows = []
    bar = tqdm(paths, desc="corpus", unit="scene", file=sys.stderr)
    for p in bar:
        r = run_scene(p, args.witnesses, args.time_limit)
        rows.append(r)
        bar.set_postfix_str(f"{r['scene']}: {'ok' if r['ok'] else r['reason']}")
    summary = summarize(rows)
    meta = {
        "n": len(rows),
        "time_limit": args.time_limit,
        "subset": args.subset,
        "commit": code,
        "retrieval": code_root,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "elapsed_s": time.perf_counter() - t0,
    }
    md = render_markdown(rows, summary, meta)
    if args.json:
        write_atomic(
            args.json,
            json.dumps({"meta": meta, "summary": summary, "rows": rows}, indent=1, default=float),
        )
    if args.markdown:
        write_atomic(args.markdown, md)
    print(md)


if __name__ == "__main__":
    main()
