"""The body of a motion as a rig: a rest skeleton, a bound skin and per-frame joint rotations.

Every exporter (glTF, BVH, npz) starts here.  The rig is the body model's own rest pose for
the motion's shape (``motion.body.betas``), taken through the public :class:`BodyModel`
interface: all joint rotations zero *including the hands* (the mean hand is folded into the
animation instead), so each joint's bind frame is the identity and its inverse bind matrix is a
pure translation.  That is exactly SMPL-X's linear blend skinning without pose correctives
(the mannequin has none), so a glTF viewer reproduces :meth:`BodyModel.forward` to float
precision.

Frames: the rig is in the body's canonical frame (y up, metres).  The animation keeps the
motion's world parameters: the pelvis rotation is ``global_orient`` (which folds SMPL-X's y-up
into the z-up world) and its translation ``rest_pelvis + transl`` — the exporters put the
z-up world under one node that turns it to their own up axis.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from favor.body import SMPLX_JOINT_NAMES, SMPLX_PARENTS, BodyModel, BodyParams, get_body_model
from favor.body.base import FRAME_COLUMNS
from favor.errors import FavorError
from favor.geometry import rotations
from favor.schemas.motion import Motion

MAX_INFLUENCES = 4
"""glTF's ``JOINTS_0``/``WEIGHTS_0`` hold four influences per vertex."""

Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""``(3, 3)`` rotation taking z-up world coordinates to y-up ones: ``(x, y, z) -> (x, z, -y)``."""


@dataclass(frozen=True)
class Rig:
    """A body's rest skeleton and skin (canonical frame, metres, float64 unless noted).

    Attributes:
        names: the 55 SMPL-X joint names; ``parents[j]`` is the parent index (-1 for the pelvis).
        rest_joints: ``(55, 3)`` joint positions at zero pose (flat hands).
        offsets: ``(55, 3)`` rest offset of each joint from its parent; row 0 is the pelvis position.
        vertices: ``(V, 3)`` rest skin.
        normals: ``(V, 3)`` unit vertex normals of the rest skin (float32).
        faces: ``(F, 3)`` int64 triangles.
        joint_ids: ``(V, 4)`` int64 influencing joints per vertex (unused slots point at joint 0).
        weights: ``(V, 4)`` their weights, rows summing to 1 (unused slots 0).
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    rest_joints: np.ndarray
    offsets: np.ndarray
    vertices: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    joint_ids: np.ndarray
    weights: np.ndarray


@dataclass(frozen=True)
class Animation:
    """The motion's body as per-frame joint transforms in the world frame of the motion (z up).

    Attributes:
        fps: frames per second.
        rotvecs: ``(T, 55, 3)`` absolute local axis-angle per joint, radians (the mean hand added);
            row 0 of each frame is ``global_orient``.
        quats_xyzw: ``(T, 55, 4)`` the same as unit quaternions, ``[x, y, z, w]``, float64.
        root_translation: ``(T, 3)`` pelvis position in the world, metres (``rest_pelvis + transl``).
    """

    fps: int
    rotvecs: np.ndarray
    quats_xyzw: np.ndarray
    root_translation: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.rotvecs.shape[0])

    @property
    def times(self) -> np.ndarray:
        """``(T,)`` seconds of each frame: ``t_i = i / fps``."""
        return np.arange(self.num_frames, dtype=np.float64) / self.fps


def top_influences(weights: np.ndarray, k: int = MAX_INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest weights per row of ``(V, J)`` skin weights, renormalized to sum to 1.

    Returns:
        ``(V, k)`` int64 joint indices, ascending by weight rank (largest first), and ``(V, k)`` float64
        weights; slots beyond a vertex's non-zero influences get weight 0 and joint 0.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] < k:
        raise ValueError(f"skin weights must be (V, J>={k}), got {w.shape}")
    ids = np.argsort(-w, axis=1, kind="stable")[:, :k]
    top = np.take_along_axis(w, ids, axis=1)
    top[top < 1e-6] = 0.0
    total = top.sum(axis=1, keepdims=True)
    if np.any(total <= 0):
        raise ValueError("a vertex has no skin weight")
    ids = np.where(top > 0, ids, 0)
    return ids.astype(np.int64), top / total


STAND_IN = "mannequin"
"""The body an ``smplx`` motion is exported on when no SMPL-X model file is configured."""


def motion_body(motion: Motion) -> BodyModel:
    """The body model the motion names (``motion.body``), bound to its shape.

    An ``smplx`` motion uses the configured SMPL-X model file (``FAVOR_SMPLX_MODEL_PATH``); without
    one it is shown on the mannequin, which takes the same SMPL-X parameters and joint hierarchy
    (calibrated to SMPL-X's skeleton): :func:`exported_body_name` tells which one an export used.
    """
    body = motion.body
    return get_body_model(exported_body_name(motion), betas=body.betas, flat_hand_mean=body.flat_hand_mean)


def exported_body_name(motion: Motion) -> str:
    """The backend an export of ``motion`` uses: its own, or :data:`STAND_IN` for an unconfigured ``smplx``."""
    from favor.body.registry import available_body_models

    name = motion.body.model
    return STAND_IN if name == "smplx" and name not in available_body_models() else name


def unit_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(V, 3)`` float32 unit vertex normals (area-weighted; +y where a vertex has no face area)."""
    normals = trimesh.Trimesh(vertices=vertices, faces=faces, process=False).vertex_normals.astype(np.float64)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.where(length > 1e-8, normals / np.maximum(length, 1e-12), [0.0, 1.0, 0.0]).astype(np.float32)


_RIGS: OrderedDict[tuple[str, str, tuple[float, ...]], Rig] = OrderedDict()
_RIGS_LOCK = threading.Lock()
_RIG_CACHE_SIZE = 8


def build_rig(model: BodyModel, betas: np.ndarray | list[float]) -> Rig:
    """The rig of ``model`` at shape ``(10,)`` ``betas``: its own forward pass at the all-zero pose.

    Built once per backend, topology and shape (the last few are kept; treat the arrays as read-only).
    """
    key = (model.name, model.cache_key, tuple(float(b) for b in np.asarray(betas, dtype=np.float64)))
    with _RIGS_LOCK:
        if key in _RIGS:
            _RIGS.move_to_end(key)
            return _RIGS[key]
    rig = _build_rig(model, betas)
    with _RIGS_LOCK:
        _RIGS[key] = rig
        while len(_RIGS) > _RIG_CACHE_SIZE:
            _RIGS.popitem(last=False)
    return rig


def _build_rig(model: BodyModel, betas: np.ndarray | list[float]) -> Rig:
    params = BodyParams.zeros(1, dtype=torch.float64)
    params.betas = torch.as_tensor(np.asarray(betas, dtype=np.float64))[None].clone()
    mean = torch.as_tensor(model.hand_mean, dtype=torch.float64)
    # cancel the mean hand: the rest skin then has every joint at the identity, flat hands included
    params.left_hand_pose = -mean[None, :15].clone()
    params.right_hand_pose = -mean[None, 15:].clone()
    with torch.no_grad():
        out = model(params)
    joints = out.joints[0].double().numpy()
    parents = tuple(model.parents)
    if parents != SMPLX_PARENTS or tuple(model.joint_names) != SMPLX_JOINT_NAMES:
        raise FavorError("export-unsupported-body", f"the {model.name} body does not use the SMPL-X hierarchy", 422)
    offsets = joints.copy()
    offsets[1:] = joints[1:] - joints[list(parents[1:])]
    ids, weights = top_influences(model.skin_weights)
    vertices = out.vertices[0].double().numpy()
    faces = np.asarray(model.faces, dtype=np.int64)
    return Rig(
        names=SMPLX_JOINT_NAMES,
        parents=parents,
        rest_joints=joints,
        offsets=offsets,
        vertices=vertices,
        normals=unit_normals(vertices, faces),
        faces=faces,
        joint_ids=ids,
        weights=weights,
    )


def animation_of(motion: Motion, rig: Rig, hand_mean: np.ndarray) -> Animation:
    """Per-frame joint rotations and the pelvis path of ``motion`` on ``rig``.

    Args:
        hand_mean: ``(30, 3)`` the body model's mean hand (zeros with ``flat_hand_mean``), added to the
            motion's relative hand poses so the rig's flat-hand rest is rotated to the pose the model shows.
    """
    frames = motion.frames
    # the columns as they are (a Frames model_dump would copy every list first)
    columns = {name: getattr(frames, name) for name in FRAME_COLUMNS}
    params = BodyParams.from_frames(columns, motion.body.betas, dtype=torch.float64)
    pose = params.full_pose().numpy().copy()  # (T, 55, 3)
    pose[:, 25:55] += np.asarray(hand_mean, dtype=np.float64)[None]
    quats = rotations.rotvec_to_unitquat(torch.as_tensor(pose)).numpy()
    # one hemisphere frame to frame: players interpolate (n)lerp/slerp between neighbours
    flip = np.sum(quats[1:] * quats[:-1], axis=-1) < 0
    sign = np.concatenate([np.ones((1, quats.shape[1])), np.cumprod(np.where(flip, -1.0, 1.0), axis=0)], axis=0)
    quats = quats * sign[..., None]
    root = rig.rest_joints[0][None] + np.asarray(frames.transl, dtype=np.float64)
    return Animation(fps=motion.fps, rotvecs=pose, quats_xyzw=quats, root_translation=root)


def world_joints(rig: Rig, anim: Animation, frame: int) -> np.ndarray:
    """``(55, 3)`` world (z-up) joint positions of the rig at ``frame`` by forward kinematics, metres."""
    R_local = rotations.rotvec_to_rotmat(torch.as_tensor(anim.rotvecs[frame])).numpy()
    R = np.zeros_like(R_local)
    p = np.zeros((len(rig.names), 3))
    for j, parent in enumerate(rig.parents):
        if parent < 0:
            R[j], p[j] = R_local[j], anim.root_translation[frame]
        else:
            R[j] = R[parent] @ R_local[j]
            p[j] = p[parent] + R[parent] @ rig.offsets[j]
    return p
