"""One entry point for every export format, and reading a motion file for export."""

from __future__ import annotations

import json
from pathlib import Path

from favor.errors import FavorError
from favor.export import FORMATS
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene
from favor.schemas.validate import motion_from_obj

MAX_MOTION_BYTES = 256 * 1024 * 1024
"""A motion file larger than this is refused (a 600-frame motion is ~2 MB of JSON)."""


def _invalid(detail: str) -> FavorError:
    return FavorError("invalid-motion", detail, 422, "Invalid motion")


def motion_from_bytes(data: bytes) -> Motion:
    """A validated ``favor.motion/v1`` from JSON bytes; anything else is an ``invalid-motion`` problem."""
    if len(data) > MAX_MOTION_BYTES:
        raise _invalid(f"the motion is {len(data)} bytes; the limit is {MAX_MOTION_BYTES} bytes")
    try:
        obj = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise _invalid(f"the motion is not JSON text: {e}") from e
    except RecursionError as e:
        raise _invalid("the motion is nested too deeply") from e
    return motion_from_obj(obj)


def load_motion(path: str | Path) -> Motion:
    """Read and validate a motion file (``favor.motion/v1`` JSON)."""
    path = Path(path)
    try:
        if path.stat().st_size > MAX_MOTION_BYTES:
            raise _invalid(f"{path} is larger than {MAX_MOTION_BYTES} bytes")
        data = path.read_bytes()
    except IsADirectoryError as e:
        raise _invalid(f"{path} is a directory, not a motion file") from e
    except OSError as e:
        raise _invalid(f"cannot read {path}: {e.strerror or e}") from e
    return motion_from_bytes(data)


def export_motion(
    motion: Motion,
    fmt: str,
    scene: Scene | None = None,
    *,
    include_static: bool = False,
    instruction: str = "",
    base_dir: Path | None = None,
) -> bytes:
    """``motion`` in format ``fmt`` (one of :data:`favor.export.FORMATS`), as file bytes.

    ``scene`` gives the GLB and USDZ their object meshes (and static objects with ``include_static``) and is
    stored in the npz; ``instruction`` goes into the GLB's extras and the npz; BVH holds the body only.
    """
    if fmt == "glb":
        from favor.export.glb import export_glb

        return export_glb(motion, scene, include_static=include_static, base_dir=base_dir, instruction=instruction)
    if fmt == "npz":
        from favor.export.npz import export_npz

        return export_npz(motion, scene, instruction)
    if fmt == "bvh":
        from favor.export.bvh import export_bvh

        return export_bvh(motion)
    if fmt == "usdz":
        from favor.export.usdz import export_usdz

        return export_usdz(motion, scene, include_static=include_static)
    raise FavorError("unsupported-format", f"no export format {fmt[:32]!r}; the formats are {', '.join(FORMATS)}", 400)
