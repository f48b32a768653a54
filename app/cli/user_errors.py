"""A user's mistake on the command line (a malformed source, a damaged map, an unknown id, a
bad flag value) prints one line on stderr and exits with status 2, without a traceback."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from app.errors import VprError

Command = Callable[[argparse.Namespace], int]


def run_command(
    run: Command, args: argparse.Namespace, also: tuple[type[Exception], ...] = ()
) -> int:
    """``run(args)``; a domain error, a ValueError or one of ``also`` becomes status 2."""
    caught: tuple[type[Exception], ...] = (VprError, ValueError, *also)
    try:
        return run(args)
    except caught as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
