"""What the body fit starts from: the marker rig on the body, the root's Kabsch initialisation and the
calibration window.

A marker ``m`` sits on skin vertex ``vertex_ids[m]`` plus an offset ``offsets[m]`` expressed in the bind
frame of the vertex's dominant skinning joint (every bind frame is the canonical frame), so the posed
marker is ``v + R_joint @ offset``: the offset turns with the segment it is stuck on.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from favor.body.base import SMPLX_JOINT_NAMES, SMPLX_PARENTS, BodyModel, BodyOutput, BodyParams
from favor.body.poses import rest_pose
from favor.capture.resample import lerp, slerp_rotvecs
from favor.geometry import rotations

TRUNK = tuple(SMPLX_JOINT_NAMES.index(n) for n in ("pelvis", "spine1", "spine2", "spine3"))
_TRUNK_WIDE = (
    *TRUNK,
    *(SMPLX_JOINT_NAMES.index(n) for n in ("neck", "left_hip", "right_hip", "left_collar", "right_collar")),
)
LEG_JOINTS = tuple(
    SMPLX_JOINT_NAMES.index(n)
    for n in ("left_knee", "right_knee", "left_ankle", "right_ankle", "left_foot", "right_foot")
)


@dataclass(frozen=True)
class MarkerRig:
    """The markers on the body.

    Attributes:
        vertex_ids: ``(M,)`` int64 skin vertex of each marker.
        joints: ``(M,)`` int64 SMPL-X joint that carries each marker (its vertex's largest skin weight).
        base_offsets: ``(M, 3)`` float64 the preset offset: the template's outward vertex normal times the
            marker's skin offset, canonical frame, metres.
        subtree_observers: ``(22, M)`` bool: marker ``m`` moves with joint ``j``'s rotation (its carrying
            joint is ``j`` or a descendant) — what "joint ``j`` is observed" means for the pose prior.
    """

    vertex_ids: np.ndarray
    joints: np.ndarray
    base_offsets: np.ndarray
    subtree_observers: np.ndarray

    @property
    def num_markers(self) -> int:
        return int(self.vertex_ids.shape[0])


@lru_cache(maxsize=4)
def _normals_and_owner(body: BodyModel) -> tuple[np.ndarray, np.ndarray]:
    v, f = body.template_vertices, body.faces
    tri = v[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = np.zeros_like(v)
    for k in range(3):
        for c in range(3):
            normals[:, c] += np.bincount(f[:, k], weights=fn[:, c], minlength=len(v))
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return normals, np.argmax(body.skin_weights, axis=1).astype(np.int64)


def _descends(joint: int, ancestor: int) -> bool:
    while joint >= 0:
        if joint == ancestor:
            return True
        joint = SMPLX_PARENTS[joint]
    return False


def build_rig(body: BodyModel, vertex_ids: np.ndarray, skin_offsets_m: np.ndarray) -> MarkerRig:
    """The rig of markers on ``vertex_ids`` ``(M,)`` at ``skin_offsets_m`` ``(M,)`` metres off the skin."""
    ids = np.asarray(vertex_ids, dtype=np.int64)
    normals, owner = _normals_and_owner(body)
    joints = owner[ids]
    observers = np.array([[_descends(int(j), k) for j in joints] for k in range(22)], dtype=bool).reshape(22, len(ids))
    return MarkerRig(ids, joints, normals[ids] * np.asarray(skin_offsets_m, float)[:, None], observers)


def marker_points(out: BodyOutput, rig: MarkerRig, offsets: torch.Tensor) -> torch.Tensor:
    """``(B, M, 3)`` posed marker positions from ``out`` (skinned at ``rig.vertex_ids``) and ``(M, 3)`` offsets."""
    R = out.joint_rotmats[:, torch.as_tensor(rig.joints)]
    return out.vertices + (R @ offsets.to(out.vertices.dtype)[None, :, :, None])[..., 0]


def standing_template(body: BodyModel, rig: MarkerRig, betas: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(M, 3)`` markers and ``(3,)`` pelvis joint of the standing pose in the canonical frame (no root turn)."""
    params = rest_pose(1, yaw=None, dtype=torch.float64)
    params.betas = betas.to(torch.float64).reshape(1, -1).clone()
    with torch.no_grad():
        out = body.forward_vertices(params, rig.vertex_ids)
        points = marker_points(out, rig, torch.as_tensor(rig.base_offsets))
    return points[0], out.joints[0, 0]


def _root_markers(rig: MarkerRig) -> np.ndarray:
    for group in (TRUNK, _TRUNK_WIDE):
        chosen = np.flatnonzero(np.isin(rig.joints, group))
        if len(chosen) >= 3:
            return chosen
    return np.arange(rig.num_markers)


def kabsch_root(
    positions: np.ndarray, body: BodyModel, rig: MarkerRig, betas: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """Per-frame ``global_orient (T, 3)`` and ``transl (T, 3)`` (float64) from the trunk markers, and
    ``(T,)`` bool: whether the frame had 3 visible trunk markers.

    The standing template's trunk markers are registered (Kabsch, no scale) onto the visible ones;
    frames with fewer than 3 are interpolated (slerp) between the nearest solved frames, held at the
    ends, and a capture with no solvable frame stands at the origin facing +x.
    """
    template, pelvis = standing_template(body, rig, betas)
    root = _root_markers(rig)
    T = positions.shape[0]
    R, tr, solved = kabsch_batch(template[root].numpy(), positions[:, root])
    rotvecs = rotations.rotmat_to_rotvec(torch.as_tensor(R))
    p = pelvis.numpy()
    # world = R (x - p) + p + transl  =>  transl = t + R p - p
    trans = torch.as_tensor(tr + R @ p - p)
    if not solved.any():
        standing = rest_pose(1, yaw=0.0, dtype=torch.float64)
        return standing.global_orient.expand(T, 3).clone(), trans, solved
    good = np.flatnonzero(solved)
    times = np.interp(np.arange(T), good, np.arange(len(good)))
    return slerp_rotvecs(rotvecs[good], times), torch.as_tensor(lerp(trans[good], times)), solved


def kabsch_batch(template: np.ndarray, observed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame rigid registration of ``(K, 3)`` template points onto ``(T, K, 3)`` observations (NaN unseen).

    Returns ``R (T, 3, 3)``, ``t (T, 3)`` with ``observed ~ R @ template + t`` on the visible points, and
    ``(T,)`` bool: the frame had at least 3 visible points (identity elsewhere).
    """
    w = np.isfinite(observed).all(axis=-1).astype(np.float64)  # (T, K)
    n = w.sum(axis=1)
    solved = n >= 3
    y = np.nan_to_num(observed)
    cx = (w @ template) / np.maximum(n, 1)[:, None]
    cy = (w[..., None] * y).sum(axis=1) / np.maximum(n, 1)[:, None]
    xc = template[None] - cx[:, None]
    yc = (y - cy[:, None]) * w[..., None]
    H = np.einsum("tki,tkj->tij", xc * w[..., None], yc)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("tji,tkj->tik", Vt, U)))
    D = np.tile(np.eye(3), (len(H), 1, 1))
    D[:, 2, 2] = np.where(d == 0, 1.0, d)
    R = np.einsum("tji,tjk,tlk->til", Vt, D, U)
    R[~solved] = np.eye(3)
    t = cy - np.einsum("tij,tj->ti", R, cx)
    return R, t, solved


def standing_pose(batch: int) -> BodyParams:
    """The pose prior's target: :func:`favor.body.poses.rest_pose` (arms relaxed), float64."""
    return rest_pose(batch, yaw=None, dtype=torch.float64)
