"""The ``favor`` command line: the same library as the services, no Redis.

Every failure prints the RFC 9457 problem JSON on stdout and exits 2; usage
errors exit 2 with argparse's message on stderr.  Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import atexit
import gc
import json
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

from favor import __version__
from favor.errors import FavorError, invalid_request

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
    evaluations = commands.register(sub)
    import importlib

    # Each further command family lives in its own module with ``register(sub, evaluations)``;
    # ``evaluations`` is the ``favor eval`` sub-parsers action, so a family can add ``favor eval X``.
    for name in COMMAND_MODULES:
        importlib.import_module(f"favor.cli.{name}").register(sub, evaluations)
    return parser


COMMAND_MODULES: tuple[str, ...] = ("ingest", "export", "data", "inet", "knet")
"""The command families beside :mod:`favor.cli.commands`, by module name under ``favor.cli``."""


THREADS_ENV = "FAVOR_TORCH_THREADS"
"""torch's intra-op thread count for the command (default 1; ``OMP_NUM_THREADS`` when that is set instead)."""


def torch_threads() -> None:
    """Set the thread count torch starts with (its first import reads ``OMP_NUM_THREADS``).

    One thread by default: the work is many small tensor operations, and on 2 idle cores the
    kitchen's ``favor rearrange`` took 3.47 s with one thread and 4.38 s with two (CPU 4.2 vs
    8.2 s; ``bench/bench_rearrange.py --threads 1,2``); beside other work two threads are several
    times slower.  The services set ``OMP_NUM_THREADS=1`` in their containers for the same reason.
    """
    value = os.environ.get(THREADS_ENV)
    if value is None:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        return
    if not value.strip().isdigit() or not 1 <= int(value) <= 256:
        raise invalid_request(f"{THREADS_ENV} must be a whole number of threads from 1 to 256, got {value!r}")
    os.environ["OMP_NUM_THREADS"] = str(int(value))


def _quick_exit() -> None:
    """At interpreter exit, :func:`gc.freeze` everything: the shutdown's own collections then skip
    the objects a job left (torch, the scene, the body model), which took 0.6–2.5 s of a cold
    ``favor rearrange`` (docs/motion.md "Cold start").  Registered once per process; atexit handlers
    registered later (``tempfile``, logging) still run first."""
    global _exit_registered
    if not _exit_registered:
        atexit.register(gc.freeze)
        _exit_registered = True


_exit_registered = False


def main(argv: Sequence[str] | None = None) -> int:
    _quick_exit()
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Command = args.handler
    try:
        torch_threads()
        return handler(args)
    except FavorError as e:
        emit(e.problem())
        return EXIT_PROBLEM
    except ModuleNotFoundError as e:
        if e.name != "torch":
            raise
        # torch is the `torch` extra (the gateway's install has none): say what to install, not a traceback
        detail = "this command needs PyTorch, which this install lacks: pip install 'favorite-service[torch]'"
        emit(FavorError("stage-unavailable", f"{detail} (make setup installs it)", 503).problem())
        return EXIT_PROBLEM
    except KeyboardInterrupt:
        progress("interrupted")
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
