"""``--impair SPEC``: the one option of every command that opens UDP links
(:mod:`chua_mission.mavlink.impair` describes the spec)."""

from __future__ import annotations

import argparse
from typing import Any

HELP = ("impair the links: loss with bursts, delay with jitter (reordering follows), "
        "duplication and cut-offs, seeded, for example "
        "loss=10%%,burst=4,delay=40ms,jitter=20ms,dup=1%%,cut=5s-7s,seed=1 (lockstep: in "
        "simulated time; docs/emulator.md)")


def add_impair_argument(p: argparse.ArgumentParser, what: str = "") -> None:
    p.add_argument("--impair", metavar="SPEC", default=None, help=HELP + what)


def impair_spec(args: argparse.Namespace) -> Any:
    """The parsed ``--impair`` (None when not given); ConfigError (exit 2) on a bad spec."""
    from chua_mission.mavlink.impair import parse_impair

    text = getattr(args, "impair", None)
    return None if text is None else parse_impair(text)
