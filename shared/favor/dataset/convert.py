"""A ``favor.motion/v1`` document -> a dataset sequence (docs/contracts.md#motion -> #dataset-sequence).

The motion's per-frame columns become AMASS ``poses`` in the SMPL-X joint order of
:meth:`favor.body.base.BodyParams.full_pose` (global_orient, 21 body joints, jaw, left eye, right
eye, 15 left-hand joints, 15 right-hand joints: 165 floats a frame), ``transl`` becomes ``trans``
(metres, z-up world), every moved object's position + quaternion ``[w, x, y, z]`` becomes a
``T_world_object`` ``(4, 4)`` per frame, and the grasp/release frames come from the events.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from favor.dataset.sequence import SequenceRecord
from favor.errors import FavorError
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

POSE_COLUMNS = (
    ("global_orient", 1),
    ("body_pose", 21),
    ("jaw_pose", 1),
    ("leye_pose", 1),
    ("reye_pose", 1),
    ("left_hand_pose", 15),
    ("right_hand_pose", 15),
)
"""The motion's frame columns in AMASS ``poses`` order, with their joint counts (3 floats each)."""


def quat_wxyz_to_rotmats(quat_wxyz: np.ndarray) -> np.ndarray:
    """``(N, 4)`` unit quaternions ``[w, x, y, z]`` -> ``(N, 3, 3)`` rotation matrices (normalized first)."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def track_transforms(position: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """``(T, 3)`` positions (metres) and ``(T, 4)`` quaternions -> ``(T, 4, 4)`` ``T_world_object``."""
    out = np.tile(np.eye(4), (len(position), 1, 1))
    out[:, :3, :3] = quat_wxyz_to_rotmats(quat_wxyz)
    out[:, :3, 3] = np.asarray(position, dtype=np.float64)
    return out


def motion_poses(motion: Motion) -> np.ndarray:
    """``(T, 165)`` float64 AMASS ``poses`` of a motion (see :data:`POSE_COLUMNS`)."""
    frames = motion.frames
    cols = [
        np.asarray(getattr(frames, name), dtype=np.float64).reshape(motion.num_frames, 3 * n)
        for name, n in POSE_COLUMNS
    ]
    return np.concatenate(cols, axis=1)


def _scene_json(scene: Scene | dict[str, Any] | str | None) -> str:
    if scene is None:
        return ""
    if isinstance(scene, str):
        return scene
    if isinstance(scene, Scene):
        return json.dumps(scene.dump())
    return json.dumps(scene)


def record_from_motion(
    motion: Motion | dict[str, Any],
    scene: Scene | dict[str, Any] | str | None,
    instruction: str,
    name: str,
    *,
    source: str = "synthetic",
    generator: dict[str, Any] | None = None,
) -> SequenceRecord:
    """The dataset sequence of one motion.

    Args:
        motion: a ``favor.motion/v1`` document (validated here when a dict).
        scene: the scene the motion was made in (a :class:`Scene`, its dict or its JSON text).
        instruction: the instruction text.
        name: the sequence name (the file stem).
        source: ``"synthetic"`` or ``"capture"``.
        generator: what made it (stored as the sequence's ``generator`` JSON).

    ``object_id`` is the object of the first grasp (else the first moved object), and every moved
    object is in ``object_ids`` / ``objects_poses`` ``(K, T, 4, 4)``.  Raises ``invalid-motion``
    for a document that does not validate.
    """
    if not isinstance(motion, Motion):
        try:
            motion = Motion.model_validate(motion)
        except ValueError as e:
            raise FavorError("invalid-motion", f"not a favor.motion/v1 document: {e}") from e
    n = motion.num_frames
    ids = tuple(motion.objects)
    tracks = [
        track_transforms(np.asarray(motion.objects[k].position), np.asarray(motion.objects[k].rotation)) for k in ids
    ]
    events = [e.model_dump() for e in motion.events]
    grasps = [e for e in motion.events if e.type == "grasp"]
    releases = [e for e in motion.events if e.type == "release"]
    first = grasps[0].object if grasps else (ids[0] if ids else "")
    object_poses = tracks[ids.index(first)] if first in ids else None
    return SequenceRecord(
        name=name,
        poses=motion_poses(motion),
        trans=np.asarray(motion.frames.transl, dtype=np.float64).reshape(n, 3),
        betas=np.asarray(motion.body.betas, dtype=np.float64),
        fps=float(motion.fps),
        gender=motion.body.gender,
        object_id=first,
        object_poses=object_poses,
        grasp_frame=grasps[0].frame if grasps else -1,
        release_frame=releases[0].frame if releases else -1,
        scene=_scene_json(scene),
        instruction=instruction,
        events=events,
        source=source,
        body_model=motion.body.model,
        object_ids=ids,
        objects_poses=np.stack(tracks) if tracks else None,
        grounding=motion.grounding.model_dump(mode="json") if motion.grounding is not None else None,
        generator=dict(generator or {}),
    )
