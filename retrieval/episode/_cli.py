"""``retrieval episode``: one end-to-end retrieval in the simulated shelf, headless."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from retrieval.episode._plot import plot_episode
from retrieval.episode._runner import run_episode
from retrieval.errors import ValidationError
from retrieval.scenario import write_atomic

__all__ = ["register", "run", "add_scene_options", "scene_kwargs"]


def add_scene_options(p):
    """``--objects`` and ``--noise``, shared by ``retrieval episode`` and ``retrieval batch``."""
    p.add_argument(
        "--objects",
        choices=("sq", "mesh", "mixed"),
        default="mixed",
        help="neighbours of generated scenes: superellipse prisms, pybullet_data meshes, or"
        " about half each (default mixed)",
    )
    p.add_argument(
        "--noise",
        type=float,
        default=None,
        metavar="M",
        help="Gaussian depth noise sigma in metres (default 0.002: a wrist RGB-D sensor at"
        " shelf range, see perception.WRIST_DEPTH_NOISE)",
    )
    p.add_argument(
        "--unseen",
        choices=("prefer", "cover", "ignore"),
        default="prefer",
        help="shelf that no camera view saw: an obstacle (cover: safe by construction for"
        " objects at least 8 mm across), free (ignore: only the perceived objects block), or"
        " an obstacle unless it blocks every route (prefer, the default)",
    )
    p.add_argument(
        "--side-views",
        default=None,
        metavar="DY,DY",
        help="lateral offsets in metres of the views after the main one (default -0.2,0.2;"
        " 'none': the main view alone)",
    )


def scene_kwargs(args):
    """The run_episode keywords of :func:`add_scene_options`' options (``--objects`` and
    ``--noise`` aside)."""
    kw = {"unseen_space": args.unseen}
    if args.side_views is not None:
        text = args.side_views.strip()
        if text.lower() == "none":
            kw["side_views"] = ()
        else:
            try:
                kw["side_views"] = [float(v) for v in text.split(",")]
            except ValueError:
                raise ValidationError(
                    "--side-views", args.side_views, "expected metres like -0.2,0.2 or none"
                ) from None
    return kw


def register(subparsers):
    p = subparsers.add_parser(
        "episode",
        help="depth image -> superellipses -> plan -> IK execution in PyBullet, with a report",
        description=__doc__.splitlines()[0].split(": ", 1)[1]
        + " With no arguments: the embedded default scene. Exit code 0 on a successful"
        " retrieval, 1 on a failed one (the typed reason is printed), 2 on bad input.",
    )
    p.add_argument(
        "--scene",
        default=None,
        metavar="default|FILE",
        help="'default' (embedded scene) or a scene file; default: the embedded"
        " scene, or a generated one when --seed is given",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="N",
        help="generate the scene robots.generate_scene(N)",
    )
    p.add_argument(
        "--target",
        default=None,
        metavar="ID",
        help="object name to retrieve (default: the scene's designated target)",
    )
    p.add_argument(
        "--margin",
        type=float,
        default=None,
        metavar="M",
        help="planner safety margin in metres (default: measured perception error,"
        " see retrieval.episode.DEFAULT_SAFETY_MARGIN)",
    )
    p.add_argument("--image-size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
    add_scene_options(p)
    p.add_argument(
        "--out",
        default="out/episode",
        metavar="DIR",
        help="where the video, report and figure go unless given one by one"
        " (default: out/episode: episode.mp4, report.json, figure.png)",
    )
    p.add_argument("--video", default=None, metavar="OUT.mp4", help="default: DIR/episode.mp4")
    p.add_argument("--no-video", action="store_true", help="do not record (execution is faster)")
    p.add_argument("--json", default=None, metavar="OUT", help="the full report (JSON)")
    p.add_argument("--png", default=None, metavar="OUT", help="the Fig. 2-style plot")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    scene = args.scene
    if scene is None and args.seed is not None:
        scene = "generated"
    out = Path(args.out)
    video = None if args.no_video else (args.video or str(out / "episode.mp4"))
    json_out = args.json or str(out / "report.json")
    png_out = args.png or str(out / "figure.png")
    artifacts = {}
    rep = run_episode(
        scene,
        seed=args.seed,
        target=args.target,
        safety_margin=args.margin,
        video=video,
        image_size=tuple(args.image_size),
        objects=args.objects,
        depth_noise=args.noise,
        artifacts=artifacts,
        **scene_kwargs(args),
    )
    d = rep.to_dict()
    write_atomic(json_out, json.dumps(d, indent=2, allow_nan=False))
    # An episode that stopped before planning has no plan to draw.
    drawn = bool(d.get("scenario"))
    if drawn:
        plot_episode(d, png_out, artifacts.get("plan"))
    print(rep.summary())
    print(f"  report      {json_out}")
    print(f"  figure      {png_out if drawn else 'none (the episode stopped before planning)'}")
    return 0 if rep.success else 1
