"""``favor export MOTION.json --format glb|npz|bvh|usdz -o FILE [--scene SCENE.json]``."""

from __future__ import annotations

import argparse
import importlib
import os
import tempfile
import time
from pathlib import Path

from favor.cli import emit, progress
from favor.errors import FavorError


def register(sub: argparse._SubParsersAction, evaluations: argparse._SubParsersAction) -> None:
    from favor.export import FORMATS

    p = sub.add_parser(
        "export",
        help="a motion as glTF (GLB), AMASS npz, BVH or USDZ for AR apps and animation tools",
        description=(
            "Write MOTION.json (favor.motion/v1) as a skinned, animated GLB (glTF 2.0, y up), an "
            "AMASS / SMPL-X npz, a BVH or a USDZ (UsdSkel; needs usd-core); prints a JSON summary. "
            "With --scene the GLB and USDZ get the moved objects' meshes and the static scene. "
            "See docs/export.md."
        ),
    )
    p.add_argument("motion", type=Path, help="motion JSON file (favor.motion/v1)")
    p.add_argument("--format", choices=FORMATS, default=None, help="default: the extension of -o")
    p.add_argument("-o", "--out", type=Path, required=True, help="output file")
    p.add_argument("--scene", type=Path, default=None, help="the motion's scene JSON (object meshes, static scene)")
    p.add_argument("--no-static", action="store_true", help="GLB/USDZ: only the moved objects of --scene")
    p.add_argument("--instruction", default="", help="npz: the instruction to store with the sequence")
    p.set_defaults(handler=cmd_export)


def _format(args: argparse.Namespace) -> str:
    from favor.export import FORMATS

    if args.format:
        return str(args.format)
    suffix = args.out.suffix.lower().lstrip(".")
    if suffix not in FORMATS:
        raise FavorError(
            "unsupported-format",
            f"cannot tell the format from {args.out.name!r}; pass --format ({', '.join(FORMATS)})",
            400,
        )
    return suffix


def _write_atomically(path: Path, data: bytes) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except OSError as e:
        raise FavorError("output-not-writable", f"cannot write {path}: {e.strerror or e}", 500) from e


def cmd_export(args: argparse.Namespace) -> int:
    from favor.export.formats import export_motion, load_motion
    from favor.schemas.validate import load_scene

    fmt = _format(args)
    importlib.import_module(f"favor.export.{fmt}")  # its imports are not the export's time
    motion = load_motion(args.motion)
    scene = load_scene(args.scene) if args.scene is not None else None
    started = time.perf_counter()
    data = export_motion(
        motion,
        fmt,
        scene,
        include_static=scene is not None and not args.no_static,
        instruction=args.instruction,
        base_dir=args.scene.resolve().parent if args.scene is not None else None,
    )
    elapsed = time.perf_counter() - started
    _write_atomically(args.out, data)
    progress(f"export: {fmt} of {motion.num_frames} frames in {elapsed * 1000:.0f} ms")
    emit(
        {
            "format": fmt,
            "out": str(args.out),
            "bytes": len(data),
            "num_frames": motion.num_frames,
            "duration_s": motion.num_frames / motion.fps,
            "events": [e.model_dump() for e in motion.events],
        }
    )
    return 0
