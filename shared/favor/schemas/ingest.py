"""Capture-ingest contracts: the options of ``favor ingest`` / ``POST /captures`` and the report."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from favor.schemas.common import StrictModel
from favor.schemas.scene import Scene

ID_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"


class IngestOptions(StrictModel):
    """How to read and fit one capture (the JSON part of ``POST /captures``; the CLI's flags)."""

    markers: str | dict[str, Any] = Field(
        "auto",
        description="'auto' (the preset whose labels match best), a preset name, or an inline "
        "favor.marker-map/v1 document",
    )
    objects: dict[str, str] = Field(
        default_factory=dict,
        description="marker group -> shape: 'box', 'cylinder', 'sphere' (sized from the markers' extent) "
        "or the id of an object in `scene`; the group is the markers whose prefix or label starts with the name",
        max_length=16,
    )
    scene: Scene | None = Field(None, description="the scene the capture was recorded in (optional)")
    instruction: str | None = Field(None, min_length=1, max_length=2000, description="what the subject was asked")
    fps: int = Field(30, ge=1, le=240, description="output frame rate")
    up: Literal["auto", "y", "z"] = Field("auto", description="the file's up axis; auto reads it from the file")
    name: str | None = Field(None, pattern=ID_PATTERN, description="sequence name (default: the file's stem)")


class IngestEvent(StrictModel):
    frame: int = Field(ge=0)
    type: Literal["grasp", "release"]
    object: str
    hand: Literal["right", "left"]


class IngestObject(StrictModel):
    id: str
    shape: dict[str, Any]
    markers: list[str]
    visible_fraction: float


class IngestReport(StrictModel):
    """``favor.ingest-report/v1``: what ingest made of one capture."""

    schema_: Literal["favor.ingest-report/v1"] = Field("favor.ingest-report/v1", alias="schema")
    sequence: str
    frames: int = Field(ge=0, description="frames of the fitted sequence, at `fps`")
    fps: float
    preset: str | None = Field(description="the marker map used (None for body-parameter files)")
    markers_used: list[str]
    missing_fraction: float = Field(ge=0, le=1, description="share of (frame, used marker) samples not seen")
    marker_rms_mm: float | None
    marker_max_mm: float | None
    events: list[IngestEvent]
    objects: list[IngestObject]
    warnings: list[str]

    model_config = StrictModel.model_config | {"populate_by_name": True}
