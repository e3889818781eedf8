"""Pydantic v2 models of the fixed JSON contracts (docs/contracts.md: scene, HTTP API, motion)."""

from favor.schemas.api import JobAccepted, JobStatus, Options, Problem, RearrangeRequest, StageStatus
from favor.schemas.common import Pose, StrictModel
from favor.schemas.motion import MOTION_SCHEMA, RELATIONS, Event, Frames, Grounding, GroundingStep, Motion, ObjectTrack
from favor.schemas.scene import (
    SCENE_SCHEMA,
    AssetShape,
    BoxShape,
    CylinderShape,
    Human,
    MeshShape,
    Scene,
    SceneObject,
    SphereShape,
)

__all__ = [
    "MOTION_SCHEMA",
    "RELATIONS",
    "SCENE_SCHEMA",
    "AssetShape",
    "BoxShape",
    "CylinderShape",
    "Event",
    "Frames",
    "Grounding",
    "GroundingStep",
    "Human",
    "JobAccepted",
    "JobStatus",
    "MeshShape",
    "Motion",
    "ObjectTrack",
    "Options",
    "Pose",
    "Problem",
    "RearrangeRequest",
    "Scene",
    "SceneObject",
    "SphereShape",
    "StageStatus",
    "StrictModel",
]
