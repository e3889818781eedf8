"""The ``favor`` command line: the same library as the services, no Redis.

Every failure prints the RFC 9457 problem JSON on stdout and exits 2; usage
errors exit 2 with argparse's message on stderr.  Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from typing import Any

from favor import __version__
from favor.errors import FavorError

Command = Callable[[argparse.Namespace], int]
EXIT_OK = 0
EXIT_PROBLEM = 2


def emit(doc: Any) -> None:
    """Write a JSON document to stdout."""
    sys.stdout.write(json.dumps(doc, indent=2) + "\n")
    sys.stdout.flush()


def progress(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def build_parser() -> argparse.ArgumentParser:
    from favor.cli import commands

    parser = argparse.ArgumentParser(
        prog="favor",
        description="FAVORITE: instruction-guided full-body object rearrangement (SMPL-X motion).",
    )
    parser.add_argument("--version", action="version", version=f"favor {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    commands.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Command = args.handler
    try:
        return handler(args)
    except FavorError as e:
        emit(e.problem())
        return EXIT_PROBLEM
    except KeyboardInterrupt:
        progress("interrupted")
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
