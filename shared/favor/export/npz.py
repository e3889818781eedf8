"""AMASS / SMPL-X npz of a ``favor.motion/v1``, in the dataset's sequence layout (docs/contracts.md#dataset-sequence).

``poses (T, 165)`` are the 55 SMPL-X joints' axis-angle in AMASS order with *absolute* hand poses
(AMASS's convention, a flat-hand SMPL-X model reads them as they are): the motion's hand columns
are offsets from the body model's mean hand unless ``motion.body.flat_hand_mean``, so the mean is
added here.  ``trans (T, 3)`` metres and ``global_orient`` stay in the z-up world, as AMASS stores
them.  ``mocap_framerate``, ``betas``, ``gender``, the moved objects' ``(T, 4, 4)`` poses, the events
and, when given, the scene JSON and the instruction follow :mod:`favor.dataset.sequence`.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import torch

from favor.body import BodyParams
from favor.body.base import FRAME_COLUMNS
from favor.dataset.sequence import SequenceRecord, write_sequence
from favor.export.rig import motion_body
from favor.geometry import rotations
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene


def _object_poses(motion: Motion, oid: str) -> np.ndarray:
    """``(T, 4, 4)`` ``T_world_object`` of one moved object, every frame at once."""
    track = motion.objects[oid]
    wxyz = torch.as_tensor(np.asarray(track.rotation, dtype=np.float64))
    xyzw = wxyz[:, [1, 2, 3, 0]]
    poses = np.tile(np.eye(4), (motion.num_frames, 1, 1))
    poses[:, :3, :3] = rotations.unitquat_to_rotmat(xyzw / xyzw.norm(dim=-1, keepdim=True)).numpy()
    poses[:, :3, 3] = np.asarray(track.position, dtype=np.float64)
    return poses


def sequence_record(motion: Motion, scene: Scene | None = None, instruction: str = "") -> SequenceRecord:
    """The motion as a :class:`SequenceRecord` (float64 arrays; absolute hand poses, see the module doc)."""
    columns = {name: getattr(motion.frames, name) for name in FRAME_COLUMNS}
    params = BodyParams.from_frames(columns, motion.body.betas, dtype=torch.float64)
    poses = params.full_pose().numpy().copy()
    if not motion.body.flat_hand_mean:
        poses[:, 25:55] += motion_body(motion).hand_mean[None]
    ids = tuple(motion.objects)
    first = {t: next((e.frame for e in motion.events if e.type == t), -1) for t in ("grasp", "release")}
    return SequenceRecord(
        name=motion.job_id or "motion",
        poses=poses.reshape(motion.num_frames, 165),
        trans=np.asarray(motion.frames.transl, dtype=np.float64),
        betas=np.asarray(motion.body.betas, dtype=np.float64),
        fps=float(motion.fps),
        gender=motion.body.gender,
        object_id=ids[0] if ids else "",
        object_poses=_object_poses(motion, ids[0]) if ids else None,
        grasp_frame=first["grasp"],
        release_frame=first["release"],
        scene=scene.model_dump_json(by_alias=True, exclude_none=True) if scene is not None else "",
        instruction=instruction,
        events=[e.model_dump() for e in motion.events],
        source="synthetic",
        body_model=motion.body.model,
        object_ids=ids if len(ids) > 1 else (),
        objects_poses=np.stack([_object_poses(motion, o) for o in ids]) if len(ids) > 1 else None,
    )


def export_npz(motion: Motion, scene: Scene | None = None, instruction: str = "") -> bytes:
    """The npz file's bytes (float32 arrays, compressed), written through :func:`write_sequence`."""
    record = sequence_record(motion, scene, instruction)
    with tempfile.TemporaryDirectory(prefix="favor-npz-") as tmp:
        path = write_sequence(Path(tmp) / "motion.npz", record, dtype=np.float32)
        return path.read_bytes()
