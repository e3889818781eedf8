"""``favor.scene/v1``: the scene contract of docs/contracts.md#scene.

World frame: right-handed, z up, metres, floor at z = 0.  For box, cylinder,
sphere and asset shapes the local origin is the centre of the bottom.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator
from pydantic_core import PydanticCustomError

from favor.schemas.common import (
    Betas,
    Color,
    FiniteFloat,
    PositiveFloat,
    PositiveVec3,
    QuatWXYZ,
    StrictModel,
    Vec2,
    Vec3,
)

SCENE_SCHEMA = "favor.scene/v1"
MAX_OBJECTS = 64


class BoxShape(StrictModel):
    type: Literal["box"]
    size: PositiveVec3 = Field(description="x, y, z extents in metres")


class CylinderShape(StrictModel):
    type: Literal["cylinder"]
    radius: PositiveFloat
    height: PositiveFloat = Field(description="along the local z axis, metres")


class SphereShape(StrictModel):
    type: Literal["sphere"]
    radius: PositiveFloat


class MeshShape(StrictModel):
    type: Literal["mesh"]
    uri: str = Field(min_length=1, max_length=16_000_000, description="data: URI or a path relative to the scene file")
    format: Literal["glb", "gltf", "obj", "ply", "stl"]
    scale: PositiveFloat | PositiveVec3 = 1.0


class AssetShape(StrictModel):
    type: Literal["asset"]
    name: str = Field(min_length=1, max_length=64, description="a name from the built-in asset library")
    scale: PositiveFloat | PositiveVec3 = 1.0


Shape = Annotated[
    BoxShape | CylinderShape | SphereShape | MeshShape | AssetShape,
    Field(discriminator="type"),
]


class Human(StrictModel):
    position: Vec2 = Field(description="x, y on the floor, metres")
    yaw: FiniteFloat = Field(0.0, description="radians about z; 0 faces +x")
    betas: Betas = Field(default_factory=lambda: [0.0] * 10)


class ObjectPart(StrictModel):
    """A named part of an object (second version, optional): a box region in the object's own frame
    that supports ``in`` or ``on`` ("back compartment", "top shelf", "second drawer").

    The box is given like a ``box`` shape: ``center`` of its bottom and ``size`` (x, y, z extents), in
    the object's frame (metres, before the object's ``scale``).  Placing ``in`` / ``on`` the part puts
    the object on the object's surface inside that box (for ``on`` it must also fit under the box's top:
    the board above a shelf)."""

    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9 _-]*$")
    relation: Literal["in", "on"]
    center: Vec3 = Field(description="bottom centre of the part's box in the object frame, metres")
    size: PositiveVec3 = Field(description="x, y, z extents of the part's box in the object frame, metres")


MAX_PARTS = 16


class SceneObject(StrictModel):
    id: str = Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")
    category: str = Field(min_length=1, max_length=128)
    description: str | None = Field(None, max_length=512)
    color: Color | None = None
    static: bool = False
    shape: Shape
    position: Vec3
    rotation: QuatWXYZ = Field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    parts: list[ObjectPart] | None = Field(
        None,
        max_length=MAX_PARTS,
        description="named parts (second version): regions of the object that support in / on; "
        "library assets with compartments or shelves declare theirs when this is absent",
    )

    @model_validator(mode="after")
    def _check_parts(self) -> SceneObject:
        seen: set[str] = set()
        for i, part in enumerate(self.parts or []):
            key = " ".join(part.name.lower().replace("_", " ").replace("-", " ").split())
            if key in seen:
                raise PydanticCustomError(
                    "duplicate_part",
                    "duplicate part name '{name}' of object '{id}'",
                    {"name": part.name, "id": self.id, "loc": f"parts.{i}.name"},
                )
            seen.add(key)
        return self


class Scene(StrictModel):
    schema_: Literal["favor.scene/v1"] = Field(alias="schema")
    name: str | None = Field(None, max_length=128)
    human: Human | None = None
    objects: list[SceneObject] = Field(min_length=1, max_length=MAX_OBJECTS)

    model_config = StrictModel.model_config | {"populate_by_name": True}

    @model_validator(mode="after")
    def _check_scene(self) -> Scene:
        seen: dict[str, int] = {}
        for i, obj in enumerate(self.objects):
            if obj.id in seen:
                raise PydanticCustomError(
                    "duplicate_id",
                    "duplicate object id '{id}': objects.{first}.id already uses it",
                    {"id": obj.id, "first": seen[obj.id], "loc": f"objects.{i}.id"},
                )
            seen[obj.id] = i
        if not any(o.static and o.shape.type != "sphere" for o in self.objects):
            raise PydanticCustomError(
                "no_support_surface",
                "the scene has no support surface: at least one object must be static "
                "furniture (box, cylinder, mesh or asset) for things to rest on",
                {"loc": "objects"},
            )
        return self

    def object(self, object_id: str) -> SceneObject:
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise KeyError(object_id)

    def dump(self) -> dict:
        """The scene as contract JSON (``schema`` key, no aliases leaked)."""
        return self.model_dump(mode="json", by_alias=True, exclude_none=True)
