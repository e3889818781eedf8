"""The ``ingest`` pipeline's one stage: a capture file's bytes in, a JSON-able output out.

Registered with :mod:`favor.pipeline` only when this build has the ingest library
(:data:`REQUIRED_MODULES`); the library itself (torch, ezc3d) is imported on the first call, so
loading the pipeline registry stays cheap.  The output (:mod:`favor.schemas.captures`)::

    {"motion": <favor.motion/v1>,             # only when the library made one; first, so the
                                              # gateway serves it by its byte span
     "report": <favor.ingest-report/v1>,
     "sequence": {"media_type": "application/octet-stream", "encoding": "base64",
                  "bytes": <n>, "data": <base64 of the dataset sequence .npz>}}

Limits, checked before any fitting: the capture's frames (a C3D header's count) against the
worker's ``max_frames``; the file's size is the gateway's limit; the library refuses more than
its ``MAX_OUTPUT_FRAMES`` at the output rate (``capture-too-large``).
"""

from __future__ import annotations

import base64
import importlib.util
import struct
import tempfile
from pathlib import Path
from typing import Any

from favor.capture.types import IngestResult
from favor.dataset.sequence import write_sequence
from favor.errors import FavorError
from favor.pipeline import CaptureInput, register
from favor.schemas.captures import SEQUENCE_MEDIA_TYPE

C3D_HEADER_BYTES = 512


def c3d_header_frames(data: bytes) -> int | None:
    """Frames a C3D file's header declares (``last - first + 1``), or ``None`` when ``data`` is
    not a C3D header (too short, or byte 2 is not the format's 0x50 key).

    The header's frame numbers are 16-bit words (little-endian for Intel/DEC files, big-endian
    for MIPS ones, told by the processor type in the parameter section; both are tried and the
    plausible one taken).  Files past 65,535 frames keep the true count in ``POINT:FRAMES``: the
    reader sees those; this cheap check is for the common case.
    """
    if len(data) < C3D_HEADER_BYTES or data[1] != 0x50:
        return None
    counts = []
    for order in ("<", ">"):
        first, last = struct.unpack_from(order + "HH", data, 6)
        if 1 <= first <= last:
            counts.append(last - first + 1)
    return min(counts) if counts else None


def check_frames(inp: CaptureInput) -> None:
    """Refuse a capture longer than the worker allows, before any fitting.

    Raises:
        FavorError: ``capture-too-long`` (422) naming the count and the limit.
    """
    if inp.max_frames is None or not inp.request.filename.lower().endswith(".c3d"):
        return
    frames = c3d_header_frames(inp.data)
    if frames is not None and frames > inp.max_frames:
        raise FavorError(
            "capture-too-long",
            f"{inp.request.filename} has {frames} frames; this service ingests at most {inp.max_frames}",
            422,
            "Capture too long",
            extra={"frames": frames, "max_frames": inp.max_frames},
        )


def check_markers(inp: CaptureInput) -> None:
    """A service never reads a marker map from its own disk: ``options.markers`` must be
    ``auto``, a built-in preset's name or an inline map (the CLI's ``MAP.json`` is a local path).

    Raises:
        FavorError: ``unknown-marker-set`` (422) listing the presets, before anything is read.
    """
    spec = inp.request.options.markers
    if not isinstance(spec, str) or spec.lower() == "auto":
        return
    from favor.capture.markers import presets

    names = sorted(presets())
    if spec.lower() not in {n.lower() for n in names}:
        raise FavorError(
            "unknown-marker-set",
            f"{spec[:80]!r} is neither 'auto' nor a preset ({', '.join(names)}); over HTTP a marker "
            "map is sent inline (options.markers as a favor.marker-map/v1 object), never as a path",
            422,
            "Unknown marker set",
            extra={"presets": names},
        )


def sequence_bytes(result: IngestResult) -> bytes:
    """The result's sequence as the dataset sequence ``.npz`` file's bytes
    (docs/contracts.md#dataset-sequence; written by the dataset's own atomic writer into a private
    temporary folder, then read back)."""
    with tempfile.TemporaryDirectory(prefix="favor-ingest-") as tmp:
        path = write_sequence(Path(tmp) / "sequence.npz", result.sequence)
        return path.read_bytes()


def stage_output(result: IngestResult) -> dict[str, Any]:
    """The stage's JSON-able output for ``result`` (layout in the module docstring)."""
    npz = sequence_bytes(result)
    out: dict[str, Any] = {}
    if result.motion is not None:
        out["motion"] = result.motion
    out["report"] = result.report.model_dump(mode="json", by_alias=True)
    out["sequence"] = {
        "media_type": SEQUENCE_MEDIA_TYPE,
        "encoding": "base64",
        "bytes": len(npz),
        "data": base64.b64encode(npz).decode("ascii"),
    }
    return out


REQUIRED_MODULES = ("favor.capture.ingest", "favor.capture.readers", "favor.capture.markers")
"""What :func:`favor.capture.ingest.ingest_bytes` needs for any capture file: the orchestration,
the readers and the marker maps.  The stage is registered only when all are in the build (a
worker for an absent stage exits 78 instead of failing every job)."""


def ingest_stage(inp: CaptureInput) -> dict[str, Any]:
    """Fit one capture (:func:`favor.capture.ingest.ingest_bytes`, then its favor.motion/v1
    document with :func:`favor.capture.ingest.with_motion`) and encode the result."""
    check_frames(inp)
    check_markers(inp)
    from favor.capture.ingest import ingest_bytes, with_motion

    result = ingest_bytes(inp.data, inp.request.filename, inp.request.options)
    return stage_output(with_motion(result) if result.motion is None else result)


def warm() -> None:
    """Import the ingest library and build the body model once (a worker calls this at start,
    so its first job does not pay ~5 s of imports and model building)."""
    from favor.body.registry import get_body_model
    from favor.capture import ingest, readers  # noqa: F401

    get_body_model()


def library_present() -> bool:
    """Whether every module of :data:`REQUIRED_MODULES` is part of this build (none is imported)."""
    try:
        return all(importlib.util.find_spec(m) is not None for m in REQUIRED_MODULES)
    except ModuleNotFoundError:
        return False


if library_present():
    register("ingest")(ingest_stage)
