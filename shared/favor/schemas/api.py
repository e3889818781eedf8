"""Request, job and problem models of the HTTP API (docs/contracts.md#http-api)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from favor.schemas.common import StrictModel
from favor.schemas.scene import Scene

JobState = Literal["queued", "running", "succeeded", "failed"]
STAGES = ("grounding", "keyframe", "inbetween")


class Options(StrictModel):
    fps: int = Field(30, ge=1, le=240, description="output frame rate; 120 is FAVOR's capture rate")
    hand: Literal["right", "left", "auto"] = Field("auto", description="auto: the hand nearer the object")
    seed: int = Field(0, ge=0, le=2**31 - 1)
    start_pose: Literal["rest", "t-pose"] = "rest"
    inbetween_engine: Literal["inet", "synth"] | None = Field(
        None,
        description="in-between engine: 'inet' (learned, the synthesizer as fallback) or 'synth'; "
        "None: the service's setting (FAVOR_INBETWEEN_ENGINE)",
    )
    keyframe_engine: Literal["knet", "optimize"] | None = Field(
        None, description="grasp/place keyframe engine; null: the service's default (FAVOR_KEYFRAME_ENGINE)"
    )


class RearrangeRequest(StrictModel):
    scene: Scene
    instruction: str = Field(min_length=1, max_length=2000)
    options: Options = Field(default_factory=Options)


class JobAccepted(StrictModel):
    job_id: str
    status_url: str
    motion_url: str


class Problem(StrictModel):
    """RFC 9457 problem details; ``errors`` names offending fields."""

    type: str
    title: str
    status: int
    detail: str
    instance: str | None = None
    errors: list[dict[str, str]] | None = None

    model_config = StrictModel.model_config | {"extra": "allow"}


class StageStatus(StrictModel):
    status: Literal["pending", "running", "succeeded", "failed"] = "pending"
    started_at: str | None = None
    finished_at: str | None = None
    attempts: int = 0


class JobStatus(StrictModel):
    job_id: str
    status: JobState
    stage: str | None = None
    stages: dict[str, StageStatus]
    error: dict[str, Any] | None = None
    created_at: str
