"""Command line: ``chua-mission <command>``. Argument parsing and exit codes only.

Each command lives in its own module under ``chua_mission.cli`` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a callable
``(args) -> int``. Exit codes: 0 success, 1 the job ran and found a failure, 2 bad input.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from chua_mission import __version__
from chua_mission.errors import ChuaMissionError

# Modules that define commands, in the order they appear in --help. A module that is not
# present yet is skipped, so commands can land one at a time.
COMMAND_MODULES = ("simulate", "check", "identify", "emulate", "fly", "agent", "demo", "review",
                   "sitl")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="chua-mission",
        description="Chaotically paced embedded-leader swarm transit over MAVLink.",
    )
    parser.add_argument("--version", action="version", version=f"chua-mission {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    parser.commands = sub.choices  # name -> its parser (for errors in the command's own words)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"chua_mission.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"chua_mission.cli.{name}":
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # `chua-mission fly --bogus`: fly's usage, not the top level's
        own = parser.commands.get(getattr(args, "command", None) or "", parser)
        own.error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ChuaMissionError as exc:
        print(f"chua-mission {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"chua-mission {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
