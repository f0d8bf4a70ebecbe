"""``retrieval fly``: plan an SE(3) path for the ellipsoidal drone and replay it in PyBullet."""

from __future__ import annotations

import argparse
from pathlib import Path

from retrieval.episode._fly import DEFAULT_FPS, DEFAULT_SPEED, run_flight

__all__ = ["register", "run"]


def register(subparsers):
    p = subparsers.add_parser(
        "fly",
        help="plan an SE(3) drone path through a 3D scene, replay it in PyBullet, report it",
        description=__doc__.splitlines()[0].split(": ", 1)[1]
        + " Writes DIR/flight.mp4 (a chase camera), DIR/report.json (planned vs simulated"
        " clearance, contacts with times, out-of-bounds, planning and flight times, attitude"
        " smoothness) and DIR/figure.png. Exit code 0 on a clean flight, 1 when there is no"
        " path (the planner's typed reason is printed) or the flight touches an obstacle or"
        " leaves the workspace, 2 on bad input.",
    )
    p.add_argument(
        "scene",
        nargs="?",
        default="pillars-3d",
        metavar="SCENE|FILE",
        help="a built-in 3D scene (pillars-3d, trap-3d, complex-3d, common-3d,"
        " blocked-pillars-3d) or a 3D scenario file (default: pillars-3d)",
    )
    p.add_argument(
        "--margin",
        type=float,
        default=0.0,
        metavar="M",
        help="planner safety margin in metres (default 0)",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="V",
        help="replay speed along the path, m/s (default 2)",
    )
    p.add_argument(
        "--out",
        default="out/fly",
        metavar="DIR",
        help="where the video, report and figure go unless given one by one"
        " (default: out/fly: flight.mp4, report.json, figure.png)",
    )
    p.add_argument("--video", default=None, metavar="OUT.mp4", help="default: DIR/flight.mp4")
    p.add_argument("--no-video", action="store_true", help="do not film (the flight is faster)")
    p.add_argument("--json", default=None, metavar="OUT", help="the report (JSON)")
    p.add_argument("--png", default=None, metavar="OUT", help="the figure")
    p.add_argument("--width", type=int, default=640, metavar="W", help="video width (640)")
    p.add_argument("--height", type=int, default=480, metavar="H", help="video height (480)")
    p.add_argument(
        "--fps", type=float, default=None, metavar="F", help="video frames per simulated second"
    )
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    video = None if args.no_video else (args.video or str(out / "flight.mp4"))
    res = run_flight(
        args.scene,
        margin=args.margin,
        speed=DEFAULT_SPEED if args.speed is None else args.speed,
        video=video,
        width=args.width,
        height=args.height,
        fps=DEFAULT_FPS if args.fps is None else args.fps,
        png=args.png or str(out / "figure.png"),
        json_out=args.json or str(out / "report.json"),
    )
    print(res.summary())
    return 0 if res.success else 1
