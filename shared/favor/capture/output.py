"""What ingest hands out: the dataset sequence, the ``favor.motion/v1`` document, the scene it implies.

The sequence (docs/contracts.md#dataset-sequence) and the motion document carry the same frames;
a sequence read back can be turned into a motion document again (:func:`record_motion`), which
is how ``favor render-motion`` shows an ingested ``.npz``.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import torch

from favor.body.base import BodyParams
from favor.dataset.sequence import SequenceRecord
from favor.errors import FavorError
from favor.geometry.transforms import pose_from_T
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

MOTION_BODY_MODELS = ("smplx", "mannequin")


def _objects_track(object_poses: dict[str, np.ndarray]) -> dict[str, dict[str, list[list[float]]]]:
    tracks: dict[str, dict[str, list[list[float]]]] = {}
    for oid, poses in object_poses.items():
        position, rotation = [], []
        for T in poses:
            p, q = pose_from_T(T)
            position.append([float(v) for v in p])
            rotation.append([float(v) for v in q])
        tracks[oid] = {"position": position, "rotation": rotation}
    return tracks


def motion_document(
    params: BodyParams,
    fps: float,
    body_model: str,
    object_poses: dict[str, np.ndarray],
    events: list[dict[str, Any]],
    gender: str = "neutral",
) -> dict[str, Any]:
    """A validated ``favor.motion/v1`` document (a dict) of ``params`` at ``fps`` (rounded to an int).

    Raises:
        FavorError: ``invalid-motion`` when the frames cannot make one (an fps outside 1..240, a body
            model the motion contract does not name).
    """
    if body_model not in MOTION_BODY_MODELS:
        raise FavorError("invalid-motion", f"favor.motion/v1 names only {MOTION_BODY_MODELS}, not {body_model!r}")
    doc = {
        "schema": "favor.motion/v1",
        "fps": round(fps),
        "num_frames": params.batch_size,
        "body": {"model": body_model, "gender": gender, "betas": params.betas[0].double().tolist()},
        "frames": params.to_frames(),
        "objects": _objects_track(object_poses),
        "events": events,
    }
    try:
        return Motion.model_validate(doc).model_dump(mode="json", by_alias=True, exclude_none=True)
    except ValueError as e:
        raise FavorError("invalid-motion", f"the ingested frames do not make a favor.motion/v1 document: {e}") from e


def params_of_record(record: SequenceRecord) -> BodyParams:
    """The record's frames as :class:`BodyParams` (float32)."""
    return BodyParams.from_full_pose(
        torch.as_tensor(record.poses, dtype=torch.float32),
        transl=torch.as_tensor(record.trans, dtype=torch.float32),
        betas=torch.as_tensor(record.betas, dtype=torch.float32),
    )


def record_poses(record: SequenceRecord) -> dict[str, np.ndarray]:
    """Every moved object's ``(T, 4, 4)`` poses by id."""
    if record.objects_poses is not None and record.object_ids:
        return {oid: np.asarray(record.objects_poses[k], np.float64) for k, oid in enumerate(record.object_ids)}
    if record.object_id and record.object_poses is not None:
        return {record.object_id: np.asarray(record.object_poses, np.float64)}
    return {}


def record_motion(record: SequenceRecord) -> Motion:
    """A sequence read back as a ``favor.motion/v1`` document (the body model it was fitted with)."""
    model = record.body_model if record.body_model in MOTION_BODY_MODELS else "smplx"
    doc = motion_document(params_of_record(record), record.fps, model, record_poses(record), record.events)
    return Motion.model_validate(doc)


def scene_of(objects: dict[str, dict[str, Any]], object_poses: dict[str, np.ndarray]) -> Scene | None:
    """A ``favor.scene/v1`` of the tracked objects at their first pose, on what they stand on.

    The capture does not say what holds an object up, and a scene needs static furniture: each object
    standing more than 5 cm above the floor gets a static ``<id>-support`` box under it (its footprint
    plus 10 cm each way, up to its base), one on the floor a thin floor slab.  None when there are no
    objects or the result is not a valid scene (overlapping objects, say).
    """
    items: list[dict[str, Any]] = []
    on_floor = False
    for oid, shape in objects.items():
        position, rotation = pose_from_T(object_poses[oid][0])
        items.append({"id": oid, "category": oid, "shape": shape,
                      "position": position.tolist(), "rotation": rotation.tolist()})  # fmt: skip
        base = float(position[2])
        if base > 0.05:
            extent = 2 * float(shape.get("radius", 0.0)) or max(float(v) for v in shape.get("size", [0.3])[:2])
            items.append({"id": f"{oid}-support"[:64], "category": "table", "static": True,
                          "shape": {"type": "box", "size": [extent + 0.2, extent + 0.2, base]},
                          "position": [float(position[0]), float(position[1]), 0.0]})  # fmt: skip
        else:
            on_floor = True
    if not items:
        return None
    if on_floor:
        items.append({"id": "floor", "category": "floor", "static": True,
                      "shape": {"type": "box", "size": [6.0, 6.0, 0.02]}, "position": [0.0, 0.0, -0.02]})  # fmt: skip
    try:
        return Scene.model_validate({"schema": "favor.scene/v1", "name": "capture", "objects": items})
    except ValueError:
        return None


def floor_scene(centre_xy: tuple[float, float] = (0.0, 0.0), size_m: float = 2.0) -> Scene:
    """A scene of nothing but a floor slab ``size_m`` wide around ``centre_xy`` (a sequence without objects)."""
    x, y = float(centre_xy[0]), float(centre_xy[1])
    return Scene.model_validate({"schema": "favor.scene/v1", "name": "floor", "objects": [
        {"id": "floor", "category": "floor", "static": True,
         "shape": {"type": "box", "size": [size_m, size_m, 0.02]}, "position": [x, y, -0.02]}]})  # fmt: skip


def record_scene(record: SequenceRecord) -> Scene | None:
    """The scene stored with the record, or None when it has none."""
    if not record.scene:
        return None
    try:
        return Scene.model_validate(json.loads(record.scene))
    except ValueError as e:
        raise FavorError("invalid-sequence", f"{record.name}: its scene is not a favor.scene/v1 document: {e}") from e
