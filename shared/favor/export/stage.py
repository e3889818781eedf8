"""The ``export`` pipeline's one stage: a motion's JSON bytes in, one file format out.

The conversions of :mod:`favor.export` skin the body model (torch, the body model's files), so the
gateway does not run them: each export the gateway answers is a job of the ``export`` pipeline
(:mod:`favor.schemas.exports`), converted here by the export worker (``services/export/app.py``)
with exactly the call the gateway made before (:func:`favor.export.formats.export_motion`), so the
files are byte for byte what they were.  The output::

    {"media_type": <the format's media type>, "encoding": "base64", "bytes": <n>, "data": <base64>}

Registered with :mod:`favor.pipeline` only when this build has the export writers (pygltflib,
bvhio: the ``export`` extra); the writers and the body model are imported on the first call.
"""

from __future__ import annotations

import base64
import importlib.util
from typing import Any

from favor.export import MEDIA_TYPES
from favor.pipeline import ExportInput, register
from favor.schemas.exports import EncodedExport

REQUIRED_MODULES = ("pygltflib", "bvhio")
"""The writers the stage cannot run without (the ``export`` extra); USDZ's usd-core is optional
(without it a USDZ request is the library's 503 ``export-format-unavailable``)."""


def export_stage(inp: ExportInput) -> dict[str, Any]:
    """Convert the input's motion to its requested format.

    Raises:
        FavorError: ``invalid-motion`` (422) for a payload that is not a ``favor.motion/v1``, and
            the exporters' own problems (``export-unsupported-body``, ``export-format-unavailable``).
    """
    from favor.export.formats import export_motion, motion_from_bytes

    req = inp.request
    motion = motion_from_bytes(inp.motion)
    data = export_motion(motion, req.format, req.scene, include_static=req.include_static, instruction=req.instruction)
    out = EncodedExport(media_type=MEDIA_TYPES[req.format], bytes=len(data), data=base64.b64encode(data).decode())
    return out.model_dump()


def warm() -> None:
    """The first export's start-up work (the writers, torch and the configured body model), once."""
    import favor.export.bvh
    import favor.export.glb
    import favor.export.npz  # noqa: F401
    from favor.body import get_body_model

    get_body_model()


if all(importlib.util.find_spec(m) is not None for m in REQUIRED_MODULES):
    register("export")(export_stage)
