"""The ``export`` pipeline's request: what the gateway asks an export worker to convert.

The gateway's export routes (``GET /jobs/{id}/motion.{glb,npz,bvh,usdz}``, ``Accept:
model/gltf-binary`` on ``/motion``, ``POST /exports/glb``; docs/export.md) do not convert a motion
themselves — the conversion skins the body model (torch), which the gateway image does not carry.
Each conversion is a job of the ``export`` pipeline (:data:`favor.pipeline.PIPELINES`): this model
is its stored request, the motion's JSON bytes travel beside it as the job's payload, and the
``export`` stage (:mod:`favor.export.stage`) answers :class:`EncodedExport`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from favor.schemas.common import StrictModel
from favor.schemas.scene import Scene

ExportFormat = Literal["glb", "npz", "bvh", "usdz"]
""":data:`favor.export.FORMATS` as a type."""


class ExportRequest(StrictModel):
    """One conversion of a ``favor.motion/v1`` (the job's payload) to a file format."""

    format: ExportFormat = Field(description="the file format (favor.export.FORMATS)")
    include_static: bool = Field(False, description="add the scene's static objects (glb, usdz: ?scene=true)")
    instruction: str = Field("", max_length=4096, description="the job's instruction (GLB extras, npz)")
    scene: Scene | None = Field(None, description="the job's scene (object meshes; stored in the npz)")


class EncodedExport(StrictModel):
    """The ``export`` stage's output: the file's bytes, base64 in the JSON output."""

    media_type: str
    encoding: Literal["base64"] = "base64"
    bytes: int = Field(ge=0, description="length of the decoded file")
    data: str = Field(description="the file, base64 (RFC 4648 §4)")
