"""Measures of one step's keyframes (docs/contracts.md#quality-measures), in the original (unmirrored) scene.

Contact (5 mm, hand vertices), hand-object distance, solid intersection volume (object voxels
inside the body), hand penetration depth into the object, body penetration depth into the
static objects, and the soles' height above the floor.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from favor.body import BodyModel, BodyParams
from favor.geometry.primitives import shape_mesh, world_mesh
from favor.geometry.sdf import MeshSDF, PrimitiveSet
from favor.geometry.transforms import T_from_pose, pose_from_T
from favor.geometry.voxels import voxelize
from favor.metrics import hand_object_distance, in_contact, solid_intersection_volume
from favor.schemas.scene import Scene, SceneObject


@dataclass(frozen=True)
class KeyframeMetrics:
    """Quality of one step's grasp and place keyframes (units in the names)."""

    contact: bool
    """Grasp keyframe: a hand vertex within 5 mm of the object (or inside it)."""
    hand_object_distance_mm: float
    """Grasp keyframe: nearest hand vertex to the object surface, 0 when touching."""
    siv_cm3: float
    """Grasp keyframe: object volume inside the body."""
    hand_penetration_mm: float
    """Grasp keyframe: deepest hand vertex inside the object."""
    static_penetration_mm: float
    """Deepest body vertex inside a static object, grasp and place keyframes."""
    feet_offset_mm: float
    """Largest displacement of a sole vertex from the rest pose at the spot (flat on the floor), grasp and place."""
    place_contact: bool
    """Place keyframe: the hand still touches the object at its target pose."""
    place_hand_object_distance_mm: float

    def as_dict(self) -> dict[str, float | bool]:
        return asdict(self)


def _vertices(model: BodyModel, params: BodyParams) -> np.ndarray:
    with torch.no_grad():
        return model(params).vertices[0].double().numpy()


def measure(
    model: BodyModel,
    scene: Scene,
    obj: SceneObject,
    T_target: np.ndarray,
    start: BodyParams,
    grasp: BodyParams,
    place: BodyParams,
    hand: str,
    place_start: BodyParams | None = None,
) -> KeyframeMetrics:
    """Measure the grasp (object at its pose in ``scene``) and the place (object at ``T_target``).

    ``place_start``: the rest pose at the place's own standing spot when the avatar carries the object
    there (its feet are the place's reference); ``start`` otherwise."""
    regions = model.regions
    hand_ids = regions.hand(hand).vertices  # type: ignore[arg-type]
    Vg, Vp = _vertices(model, grasp), _vertices(model, place)
    mesh = world_mesh(obj)
    pos, quat = pose_from_T(T_target)
    placed = world_mesh(obj.model_copy(update={"position": pos.tolist(), "rotation": quat.tolist()}))
    voxels = voxelize(shape_mesh(obj.shape))
    centres = voxels.world_centres(T_from_pose(obj.position, obj.rotation))
    siv = solid_intersection_volume(Vg, model.faces, centres, voxels.pitch)
    # only a vertex inside the mesh (so inside its box) can be deeper than 0: the rest skip the exact query
    depth = MeshSDF(mesh, exact_within=0.0).query(Vg[hand_ids]).sdf
    obstacles = PrimitiveSet.from_scene(scene, exclude=[obj.id], dtype=torch.float64)
    static = min(float(obstacles(torch.as_tensor(V)).min()) for V in (Vg, Vp)) if len(obstacles) else np.inf
    soles = regions.soles
    rest = _vertices(model, start)[soles]
    rest_p = rest if place_start is None else _vertices(model, place_start)[soles]
    feet = max(float(np.linalg.norm(V[soles] - r, axis=1).max()) for V, r in ((Vg, rest), (Vp, rest_p)))
    return KeyframeMetrics(
        contact=in_contact(Vg[hand_ids], mesh),
        hand_object_distance_mm=1e3 * hand_object_distance(Vg[hand_ids], mesh),
        siv_cm3=float(siv),
        hand_penetration_mm=1e3 * max(0.0, -float(depth.min())),
        static_penetration_mm=1e3 * max(0.0, -static),
        feet_offset_mm=1e3 * feet,
        place_contact=in_contact(Vp[hand_ids], placed),
        place_hand_object_distance_mm=1e3 * hand_object_distance(Vp[hand_ids], placed),
    )
