"""``favor ingest`` (a capture file -> a dataset sequence + report) and ``favor eval ingest``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from favor.cli import EXIT_OK, EXIT_PROBLEM, emit, progress
from favor.errors import FavorError, invalid_request


def register(sub: argparse._SubParsersAction, evaluations: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ingest",
        help="a motion capture (C3D, AMASS .npz, favor.motion/v1) -> a fitted dataset sequence + report",
        description="Writes DIR/<name>.npz (a dataset sequence, docs/contracts.md#dataset-sequence), optionally the "
        "favor.motion/v1 JSON, and prints the "
        "favor.ingest-report/v1 JSON on stdout; exit 2 with a problem JSON on failure (nothing written).",
    )
    p.add_argument("capture", type=Path, help="capture file: .c3d, AMASS-style .npz or favor.motion/v1 .json")
    p.add_argument("--markers", default="auto", help="auto (best-matching preset), a preset name, or a MAP.json")
    p.add_argument(
        "--object",
        action="append",
        default=[],
        metavar="NAME=SHAPE",
        help="a marker group (labels or prefix starting with NAME) tracked as a rigid object: box, cylinder, "
        "sphere or the id of an object in --scene; repeatable",
    )
    p.add_argument("--scene", type=Path, default=None, help="the favor.scene/v1 the capture was recorded in")
    p.add_argument("--instruction", default=None, help="what the subject was asked to do")
    p.add_argument("--fps", type=int, default=30, help="output frame rate (default 30)")
    p.add_argument("--up", choices=("auto", "y", "z"), default="auto", help="the file's up axis")
    p.add_argument("--name", default=None, help="sequence name (default: the capture's stem)")
    p.add_argument("-o", "--out", type=Path, required=True, help="output folder for <name>.npz")
    p.add_argument("--motion", type=Path, default=None, help="also write the favor.motion/v1 JSON here")
    p.set_defaults(handler=cmd_ingest)

    e = evaluations.add_parser(
        "ingest",
        help="ingest quality: synthetic captures with ground truth and the real recordings (exit 2 below thresholds)",
    )
    e.add_argument("--data", type=Path, default=None, help="folder holding c3d/ (default: ../shared/data)")
    e.add_argument("--synthetic", type=int, default=2, help="synthetic captures from the product's motions")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--no-real", action="store_true", help="skip the real recordings")
    e.set_defaults(handler=cmd_eval_ingest)


def _markers_option(value: str) -> str | dict[str, Any]:
    if value.lower().endswith(".json"):
        path = Path(value)
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise FavorError("invalid-marker-map", f"{value}: not a readable favor.marker-map/v1 JSON ({e})") from e
        if not isinstance(doc, dict):
            raise FavorError("invalid-marker-map", f"{value}: a favor.marker-map/v1 document is a JSON object")
        return doc
    return value


def _objects_option(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        name, sep, shape = item.partition("=")
        if not sep or not name.strip() or not shape.strip():
            raise invalid_request(f"--object wants NAME=SHAPE (e.g. boite=box), got {item!r}")
        out[name.strip()] = shape.strip()
    return out


def options_from_args(args: argparse.Namespace) -> Any:
    """The :class:`favor.schemas.ingest.IngestOptions` the flags describe (validation is a problem)."""
    from pydantic import ValidationError

    from favor.schemas.ingest import IngestOptions
    from favor.schemas.validate import load_scene

    scene = load_scene(args.scene) if args.scene is not None else None
    try:
        return IngestOptions(
            markers=_markers_option(args.markers),
            objects=_objects_option(args.object),
            scene=scene,
            instruction=args.instruction,
            fps=args.fps,
            up=args.up,
            name=args.name,
        )
    except ValidationError as e:
        raise invalid_request(f"invalid ingest options: {e.errors()[0]['loc']}: {e.errors()[0]['msg']}") from e


def cmd_ingest(args: argparse.Namespace) -> int:
    from favor.capture.ingest import ingest_file, report_json, with_motion
    from favor.dataset.sequence import write_sequence

    options = options_from_args(args)
    if not args.capture.is_file():
        raise FavorError("invalid-capture", f"{args.capture}: no such file", 422)
    progress(f"ingesting {args.capture.name}")
    result = ingest_file(args.capture, options)
    if args.motion is not None:
        result = with_motion(result)
    path = write_sequence(args.out / f"{result.sequence.name}.npz", result.sequence)
    if args.motion is not None and result.motion is not None:
        _write_json(args.motion, result.motion)
    progress(f"wrote {path}")
    emit(report_json(result))
    return EXIT_OK


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    """Atomic: a temporary file beside ``path``, renamed."""
    import os
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".json.tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(doc, fh)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def cmd_eval_ingest(args: argparse.Namespace) -> int:
    from favor.capture.evaluate import default_data_dir, evaluate_ingest

    data = args.data if args.data is not None else default_data_dir()
    summary = evaluate_ingest(data, synthetic=args.synthetic, seed=args.seed, real=not args.no_real, log=progress)
    emit(summary)
    return EXIT_OK if summary["passed"] else EXIT_PROBLEM
