"""``retrieval plot``: the paper's Fig. 2 (obstacles to smoothed path) as one PNG."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from retrieval.episode._plot import plot_episode, plot_scenario
from retrieval.errors import ValidationError

__all__ = ["register", "run"]


def register(subparsers):
    p = subparsers.add_parser(
        "plot",
        help="plot a plan's construction (paper Fig. 2) for a scenario or an episode report",
        description=__doc__.splitlines()[0].split(": ", 1)[1]
        + " SCENARIO is a scenario file, a built-in name, or 'default' (the embedded shelf scene"
        " with its ground-truth footprints).",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("scenario", nargs="?", default=None, metavar="SCENARIO")
    src.add_argument(
        "--episode-json",
        default=None,
        metavar="FILE",
        help="an episode report written by 'retrieval episode --json'",
    )
    p.add_argument("--out", required=True, metavar="PNG")
    p.add_argument(
        "--margin",
        type=float,
        default=0.0,
        metavar="M",
        help="planner safety margin for SCENARIO (metres, default 0)",
    )
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    if args.episode_json:
        path = Path(args.episode_json)
        try:
            d = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValidationError("episode_json", str(path), f"cannot read: {e}") from None
        info = plot_episode(d, args.out)
    else:
        info = plot_scenario(args.scenario, args.out, safety_margin=args.margin)
    print(f"wrote {args.out}: {info}")
    return 0
