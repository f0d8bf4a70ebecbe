"""``retrieval batch``: seeded episodes on generated scenes, in parallel, resumable."""

from __future__ import annotations

import argparse

from perception import WRIST_DEPTH_NOISE
from retrieval.episode._batch import format_batch_summary, run_batch
from retrieval.episode._cli import add_scene_options, scene_kwargs

__all__ = ["register", "run"]


def register(subparsers):
    p = subparsers.add_parser(
        "batch",
        help="run seeded retrieval episodes in parallel (local processes or Ray)",
        description=__doc__.splitlines()[0].split(": ", 1)[1]
        + " Seeds SEED..SEED+N-1 each give robots.generate_scene(seed). Results are appended to"
        " OUT/episodes.jsonl as episodes finish; rerunning into OUT skips finished seeds.",
    )
    p.add_argument("--episodes", type=int, required=True, metavar="N")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="first seed (default 0)")
    p.add_argument("--workers", type=int, default=2, metavar="K")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (default: local Ray)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument(
        "--margin",
        type=float,
        default=None,
        metavar="M",
        help="planner safety margin in metres (default: the episode default)",
    )
    p.add_argument("--image-size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
    add_scene_options(p)
    p.add_argument(
        "--timeout",
        type=float,
        default=600.0,
        metavar="SEC",
        help="per-episode timeout (default 600 s)",
    )
    p.add_argument(
        "--retry-errors", action="store_true", help="rerun seeds recorded with reason 'error'"
    )
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    kwargs = {
        "image_size": [int(v) for v in args.image_size],
        "objects": args.objects,
        "depth_noise": WRIST_DEPTH_NOISE if args.noise is None else float(args.noise),
        **scene_kwargs(args),
    }
    if args.margin is not None:
        kwargs["safety_margin"] = float(args.margin)
    summary = run_batch(
        args.out,
        episodes=args.episodes,
        seed=args.seed,
        workers=args.workers,
        backend=args.backend,
        address=args.address,
        episode_kwargs=kwargs,
        timeout=args.timeout,
        retry_errors=args.retry_errors,
        progress=not args.no_progress,
    )
    print(format_batch_summary(summary))
    print(f"results: {args.out}/episodes.jsonl, summary: {args.out}/summary.json")
    return 0
