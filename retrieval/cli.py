"""The ``retrieval`` console script (also ``python -m retrieval``).

Each subcommand lives in the module that owns it and exposes ``register(subparsers)``; this file
only knows their names, so ``retrieval --help`` imports nothing heavy. A subcommand module keeps
its heavy imports (pybullet, cv2, ompl, matplotlib, ray) inside its ``run`` function.

Exit codes: 0 success, 1 the job ran but its result is a failure (e.g. no path), 2 bad input.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from retrieval.errors import ValidationError

# name -> module that defines register(subparsers)
SUBCOMMANDS = {
    "plan": "retrieval._cli_plan",
    "bench": "retrieval.benchmark._cli",
    "perceive": "retrieval.episode._cli_perceive",
    "episode": "retrieval.episode._cli",
    "plot": "retrieval.episode._cli_plot",
    "batch": "retrieval.episode._cli_batch",
    "fly": "retrieval.episode._cli_fly",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        # One line and exit code 2, as for every other bad input.
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(names=None):
    parser = _Parser(prog="retrieval", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, mod in SUBCOMMANDS.items():
        if names is not None and name not in names:
            # Still list it in --help without importing its module.
            sub.add_parser(name, help=f"(see 'retrieval {name} --help')")
            continue
        try:
            module = importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name and (e.name == mod or mod.startswith(e.name + ".")):
                continue  # not built yet in this checkout
            raise
        module.register(sub)
    return parser


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    wanted = {argv[0]} if argv and argv[0] in SUBCOMMANDS else None
    parser = build_parser(wanted)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ValidationError as e:
        print(f"retrieval {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"retrieval {args.command}: interrupted", file=sys.stderr)
        return 130
