"""The `escort-robot` command line.

Each subcommand lives in ``escort_robot.commands.<name>`` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a callable
taking the parsed namespace and returning the exit code. Bad user input is reported
as one clear message and exit code 2, never a traceback; an operating-system error a
command did not handle (a path it cannot write) as one line and exit code 1.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from escort_robot import __version__

# Order here is the order in --help.
COMMAND_MODULES: tuple[str, ...] = (
    "config",
    "bench",
    "dataset",
    "sim",
    "demo",
    "run",
    "train",
    "eval",
    "export",
    "models",
    "detect",
    "recording",
    "base",
)


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="escort-robot",
        description="Escort robot: perception, tracking, behaviours, motion and safety.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--version", action="version", version=f"escort-robot {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        module = importlib.import_module(f"escort_robot.commands.{name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args))
    except UsageError as exc:
        print(f"escort-robot {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        # What the option checks (commands/outputs.py) could not foresee: a file system
        # refusing a write, a full disk. One line naming the path; the trace with -v.
        logging.getLogger(__name__).debug("%s failed", args.command, exc_info=True)
        where = f": {exc.filename}" if exc.filename else ""
        print(f"escort-robot {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
