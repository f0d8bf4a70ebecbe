"""``retrieval bench``: regenerate the paper's benchmark tables (or run any scenes)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys

from retrieval.benchmark._report import render_csv, render_markdown, write_ompl_logs
from retrieval.benchmark._runner import run_benchmark
from retrieval.scenario import write_atomic

HELP = """Examples:
  retrieval bench --suite paper-2d --planners sq-voronoi,astar,rrtstar,ga --trials 20 \\
      --json out/bench2d.json --markdown out/bench2d.md --csv out/bench2d.csv
  retrieval bench --suite paper-3d my_scene.yaml --planners sq-voronoi,sphere --trials 5 \\
      --time-limit 30 --json out/bench3d.json --ompl-log out/bench3d.log
Rerunning with the same --json resumes an interrupted run."""


def _option(text):
    # planner.key=value, value parsed as JSON when possible (numbers, true/false, strings)
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise argparse.ArgumentTypeError(f"expected PLANNER.KEY=VALUE, got {text!r}")
    lhs, val = text.split("=", 1)
    planner, key = lhs.split(".", 1)
    try:
        v = json.loads(val)
    except json.JSONDecodeError:
        v = val
    return planner, key, v


def register(subparsers):
    p = subparsers.add_parser(
        "bench",
        help="benchmark planners on scenes (the paper's tables)",
        description=__doc__.splitlines()[0],
        epilog=HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--suite",
        nargs="+",
        required=True,
        metavar="SUITE|SCENE|FILE",
        help="paper-2d, paper-3d, built-in scene names or scenario files",
    )
    p.add_argument(
        "--planners",
        nargs="+",
        default=["sq-voronoi,astar,rrtstar,ga"],
        metavar="LIST",
        help="comma/space separated planner names",
    )
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time-limit", type=float, default=10.0, help="seconds per planner run")
    p.add_argument("--json", required=True, metavar="OUT", help="results document (resumable)")
    p.add_argument("--markdown", metavar="OUT")
    p.add_argument("--csv", metavar="OUT")
    p.add_argument(
        "--ompl-log",
        metavar="OUT",
        help="OMPL benchmark log(s) for ompl_benchmark_statistics / Planner Arena",
    )
    p.add_argument(
        "--option",
        action="append",
        type=_option,
        default=[],
        metavar="PLANNER.KEY=VALUE",
        help="planner option, repeatable",
    )
    p.add_argument("--keep-poses", action="store_true", help="store every path in the JSON")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args):
    planners = [x for item in args.planners for x in item.replace(",", " ").split()]
    options = {}
    for planner, key, value in args.option:
        options.setdefault(planner, {})[key] = value
    doc = run_benchmark(
        args.suite,
        planners,
        trials=args.trials,
        seed=args.seed,
        time_limit=args.time_limit,
        options=options,
        json_path=args.json,
        progress=not args.no_progress,
        command="retrieval " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
        keep_poses=args.keep_poses,
    )
    if args.markdown:
        write_atomic(args.markdown, render_markdown(doc))
    if args.csv:
        write_atomic(args.csv, render_csv(doc))
    if args.ompl_log:
        for path in write_ompl_logs(doc, args.ompl_log):
            print(f"wrote {path}", file=sys.stderr)
    n_ok = sum(r["success"] for r in doc["records"])
    print(f"{n_ok}/{len(doc['records'])} runs succeeded; results in {args.json}")
    return 0
