"""Shared field types for the JSON contracts: finite vectors, unit quaternions."""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

QUAT_TOLERANCE = 1e-3
"""A quaternion whose norm is within this of 1 is normalized; beyond it is refused."""


class StrictModel(BaseModel):
    """Base of every contract model: unknown fields and NaN/inf are errors."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=False, str_strip_whitespace=False)


def _unit_quaternion(q: list[float]) -> list[float]:
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > QUAT_TOLERANCE:
        raise ValueError(
            f"rotation must be a unit quaternion [w, x, y, z]; its norm is {norm:.6g} (allowed 1 ± {QUAT_TOLERANCE:g})"
        )
    return [c / norm for c in q]


def _positive(v: float) -> float:
    if v <= 0:
        raise ValueError(f"must be greater than 0, got {v:g}")
    return v


def _positive_vec(v: list[float]) -> list[float]:
    for c in v:
        if c <= 0:
            raise ValueError(f"every extent must be greater than 0, got {v}")
    return v


FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vec2 = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]
PositiveFloat = Annotated[FiniteFloat, AfterValidator(_positive)]
PositiveVec3 = Annotated[Vec3, AfterValidator(_positive_vec)]
QuatWXYZ = Annotated[
    list[FiniteFloat],
    Field(min_length=4, max_length=4, description="unit quaternion [w, x, y, z]"),
    AfterValidator(_unit_quaternion),
]
Color = Annotated[list[Annotated[float, Field(ge=0.0, le=1.0)]], Field(min_length=3, max_length=4)]
Betas = Annotated[list[FiniteFloat], Field(min_length=10, max_length=10)]


class Pose(StrictModel):
    """A rigid pose in the world frame: metres, z-up, quaternion [w, x, y, z]."""

    position: Vec3
    rotation: QuatWXYZ = Field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
