"""``favor.motion/v1``: the motion contract of docs/contracts.md#motion.

Per-frame arrays are columns (one list per channel, one entry per frame), in
SMPL-X axis-angle layout expressed in the z-up world frame.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, model_validator
from pydantic_core import PydanticCustomError

from favor.schemas.common import Betas, FiniteFloat, Pose, QuatWXYZ, StrictModel, Vec3

MOTION_SCHEMA = "favor.motion/v1"

RELATIONS = ("on", "in", "next_to", "left_of", "right_of", "in_front_of", "behind", "at", "between")
Relation = Literal["on", "in", "next_to", "left_of", "right_of", "in_front_of", "behind", "at", "between"]
SINGLE_REFERENCE_RELATIONS = RELATIONS[:-1]
"""The first version's relations: one reference (or a region) each; ``between`` takes two."""


V3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]
V45 = Annotated[list[FiniteFloat], Field(min_length=45, max_length=45)]
V63 = Annotated[list[FiniteFloat], Field(min_length=63, max_length=63)]


class BodyInfo(StrictModel):
    model: Literal["smplx", "mannequin"] = "smplx"
    gender: Literal["neutral", "male", "female"] = "neutral"
    betas: Betas = Field(default_factory=lambda: [0.0] * 10)
    flat_hand_mean: bool = False


class Frames(StrictModel):
    transl: list[V3]
    global_orient: list[V3]
    body_pose: list[V63]
    left_hand_pose: list[V45]
    right_hand_pose: list[V45]
    jaw_pose: list[V3]
    leye_pose: list[V3]
    reye_pose: list[V3]

    def lengths(self) -> dict[str, int]:
        return {name: len(getattr(self, name)) for name in type(self).model_fields}


class ObjectTrack(StrictModel):
    position: list[Vec3]
    rotation: list[QuatWXYZ]


class Event(StrictModel):
    frame: int = Field(ge=0)
    type: Literal["grasp", "release"]
    object: str
    hand: Literal["right", "left"]


class GroundingStep(StrictModel):
    object: str
    relation: Relation
    reference: str | None = None
    region: str | None = None
    references: list[str] | None = Field(
        None,
        min_length=2,
        max_length=2,
        description="second version: both references of 'between', in the order named ('reference' is the first)",
    )
    part: str | None = Field(
        None, max_length=64, description="second version: the reference's named part the relation targets"
    )
    start_pose: Pose
    target_pose: Pose
    confidence: float | None = Field(
        None, ge=0.0, le=1.0, description="multi-view detection agreement for the moved object (visual locate)"
    )
    lifting_error_cm: float | None = Field(
        None, ge=0.0, description="distance between the lifted 3D box and the object's scene box, cm"
    )


class Grounding(StrictModel):
    program: str
    steps: list[GroundingStep] = Field(min_length=1)


class KeyframeProvenance(StrictModel):
    """What produced one keyframe."""

    step: int = Field(ge=0)
    kind: Literal["grasp", "place"]
    engine: str = Field(description="the keyframe engine, e.g. 'optimize' or 'knet'")
    fallback: bool = Field(False, description="the engine's result failed its gates and another engine made it")
    iterations: int | None = Field(None, ge=0)
    ms: float | None = Field(None, ge=0)


class InbetweenProvenance(StrictModel):
    """What produced the in-between motion."""

    engine: str = Field(description="the in-betweening engine, e.g. 'synth' or 'inet'")
    fallback: bool = Field(False, description="the first plan broke a bound and a later one made the motion")
    plan: str | None = Field(None, description="which of the engine's plans passed the bounds gate")
    chunks: int | None = Field(None, ge=0)
    ms: float | None = Field(None, ge=0)
    reason: str | None = Field(None, description="why the engine fell back (the bounds its motion broke)")


class Generator(StrictModel):
    """Provenance (optional, second version): what produced each part of the motion."""

    keyframes: list[KeyframeProvenance] = Field(default_factory=list)
    inbetween: InbetweenProvenance | None = None


class Motion(StrictModel):
    schema_: Literal["favor.motion/v1"] = Field("favor.motion/v1", alias="schema")
    job_id: str | None = None
    fps: int = Field(ge=1, le=240)
    num_frames: int = Field(ge=1)
    body: BodyInfo = Field(default_factory=BodyInfo)
    frames: Frames
    objects: dict[str, ObjectTrack] = Field(default_factory=dict)
    events: list[Event] = Field(default_factory=list)
    grounding: Grounding | None = None
    metrics: dict[str, float | int | None] = Field(default_factory=dict)
    generator: Generator | None = None

    model_config = StrictModel.model_config | {"populate_by_name": True}

    @model_validator(mode="after")
    def _check_lengths(self) -> Motion:
        for name, n in self.frames.lengths().items():
            if n != self.num_frames:
                raise PydanticCustomError(
                    "frame_count",
                    "frames.{name} has {n} entries, num_frames is {num}",
                    {"name": name, "n": n, "num": self.num_frames, "loc": f"frames.{name}"},
                )
        for oid, track in self.objects.items():
            for col in ("position", "rotation"):
                n = len(getattr(track, col))
                if n != self.num_frames:
                    raise PydanticCustomError(
                        "frame_count",
                        "objects.{oid}.{col} has {n} entries, num_frames is {num}",
                        {"oid": oid, "col": col, "n": n, "num": self.num_frames, "loc": f"objects.{oid}.{col}"},
                    )
        for i, ev in enumerate(self.events):
            if ev.frame >= self.num_frames:
                raise PydanticCustomError(
                    "event_frame",
                    "events.{i}.frame is {f}, beyond the last frame {last}",
                    {"i": i, "f": ev.frame, "last": self.num_frames - 1, "loc": f"events.{i}.frame"},
                )
        return self

    def dump(self) -> dict[str, Any]:
        return self.model_dump(mode="json", by_alias=True)
