"""Rigid poses: unit quaternions ``[w, x, y, z]`` ↔ rotation matrices, 4×4 homogeneous transforms.

Conventions (docs/contracts.md#scene): world frame right-handed, z up, metres.  Quaternions in
the contract are scalar-first ``[w, x, y, z]``; :mod:`favor.geometry.rotations` works
scalar-last ``[x, y, z, w]`` (roma's layout), so every call into it with contract quaternions
converts explicitly here and nowhere else.  ``T_a_b`` maps points from frame ``b`` into frame ``a``:
``p_a = T_a_b @ p_b`` (homogeneous), so ``T_world_object`` places an object.

Functions accept numpy arrays (returned as float64 numpy) or torch tensors
(returned as torch, same dtype and device, differentiable).  Numpy inputs go
through :class:`scipy.spatial.transform.Rotation` (a few microseconds where a
round trip through torch costs a few hundred: placement, standing spots and
bounds convert thousands of single poses per job); tensors through :mod:`favor.geometry.rotations`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, TypeVar

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from favor.geometry import rotations

if TYPE_CHECKING:
    from favor.schemas.scene import SceneObject

ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)


def quat_wxyz_to_xyzw(quat_wxyz: ArrayT) -> ArrayT:
    """``(..., 4)`` scalar-first → scalar-last (:mod:`favor.geometry.rotations`' layout)."""
    if isinstance(quat_wxyz, torch.Tensor):
        return rotations.quat_wxyz_to_xyzw(quat_wxyz)
    q = np.asarray(quat_wxyz, dtype=np.float64)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def quat_xyzw_to_wxyz(quat_xyzw: ArrayT) -> ArrayT:
    """``(..., 4)`` scalar-last → scalar-first (the contract's layout)."""
    if isinstance(quat_xyzw, torch.Tensor):
        return rotations.quat_xyzw_to_wxyz(quat_xyzw)
    q = np.asarray(quat_xyzw, dtype=np.float64)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def quat_wxyz_to_rotmat(quat_wxyz: np.ndarray | torch.Tensor | Sequence[float]) -> np.ndarray | torch.Tensor:
    """Unit quaternion(s) ``(..., 4)`` ``[w, x, y, z]`` → rotation matrices ``(..., 3, 3)``.

    The quaternion is normalized first (the contract allows a norm of 1 ± 1e-3); a numpy zero
    quaternion raises ``ValueError``.
    """
    if isinstance(quat_wxyz, torch.Tensor):
        return rotations.unitquat_to_rotmat(rotations.quat_normalize(rotations.quat_wxyz_to_xyzw(quat_wxyz)))
    q = np.asarray(quat_wxyz, dtype=np.float64)
    R = Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_matrix()
    return R.reshape(*q.shape[:-1], 3, 3)


def rotmat_to_quat_wxyz(R: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` → unit quaternions ``(..., 4)`` ``[w, x, y, z]`` with ``w >= 0``."""
    if isinstance(R, torch.Tensor):
        q = rotations.quat_xyzw_to_wxyz(rotations.rotmat_to_unitquat(R))
        return torch.where(q[..., :1] < 0, -q, q)  # q and -q are the same rotation; pick one
    Rn = np.asarray(R, dtype=np.float64)
    qn = Rotation.from_matrix(Rn.reshape(-1, 3, 3)).as_quat(scalar_first=True).reshape(*Rn.shape[:-2], 4)
    return np.where(qn[..., :1] < 0, -qn, qn)


def yaw_to_quat_wxyz(yaw: float) -> np.ndarray:
    """Rotation by ``yaw`` radians about world z as ``[w, x, y, z]``, shape ``(4,)``."""
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])


def make_T(R: np.ndarray | torch.Tensor, t: np.ndarray | torch.Tensor | Sequence[float]) -> np.ndarray | torch.Tensor:
    """Homogeneous transforms ``(..., 4, 4)`` from rotations ``(..., 3, 3)`` and translations ``(..., 3)``."""
    if isinstance(R, torch.Tensor):
        tt = torch.as_tensor(t, dtype=R.dtype, device=R.device)
        top = torch.cat([R, tt[..., :, None]], dim=-1)
        bottom = torch.zeros((*top.shape[:-2], 1, 4), dtype=R.dtype, device=R.device)
        bottom[..., 0, 3] = 1.0
        return torch.cat([top, bottom], dim=-2)
    R = np.asarray(R, dtype=np.float64)
    tn = np.asarray(t, dtype=np.float64)
    T = np.zeros((*R.shape[:-2], 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = tn
    T[..., 3, 3] = 1.0
    return T


def T_from_pose(position: Sequence[float] | np.ndarray, quat_wxyz: Sequence[float] | np.ndarray) -> np.ndarray:
    """``(4, 4)`` float64 transform from a position (metres) and a ``[w, x, y, z]`` rotation."""
    R = quat_wxyz_to_rotmat(np.asarray(quat_wxyz, dtype=np.float64))
    return np.asarray(make_T(R, np.asarray(position, dtype=np.float64)))


def pose_from_T(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(4, 4)`` transform → ``(position (3,), quat_wxyz (4,))``, float64."""
    T = np.asarray(T, dtype=np.float64)
    return T[:3, 3].copy(), np.asarray(rotmat_to_quat_wxyz(T[:3, :3]))


def T_world_object(obj: SceneObject) -> np.ndarray:
    """The object's pose: ``(4, 4)`` float64 mapping object-frame points (metres) into the world.

    For box, cylinder, sphere and asset shapes the object frame's origin is the
    centre of the shape's bottom; a mesh keeps its file's frame (docs/contracts.md#scene).
    """
    return T_from_pose(obj.position, obj.rotation)


def invert_T(T: ArrayT) -> ArrayT:
    """Inverse of rigid transforms ``(..., 4, 4)``: ``[Rᵀ, -Rᵀ t]`` (exact, no general matrix inverse)."""
    if isinstance(T, torch.Tensor):
        Rt = T[..., :3, :3].transpose(-1, -2)
        t = -(Rt @ T[..., :3, 3:4])[..., 0]
        return make_T(Rt, t)  # type: ignore[return-value]
    T = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    t = -(Rt @ T[..., :3, 3:4])[..., 0]
    return make_T(Rt, t)  # type: ignore[return-value]


def apply_T(T: np.ndarray | torch.Tensor, points: ArrayT) -> ArrayT:
    """Transform points ``(..., 3)`` by one transform ``(4, 4)`` (or a batch broadcastable as ``(..., 4, 4)``).

    For a batch, ``T`` has shape ``(B, 4, 4)`` and ``points`` ``(B, N, 3)``.
    """
    if isinstance(points, torch.Tensor):
        Tt = torch.as_tensor(T, dtype=points.dtype, device=points.device)
        R, t = Tt[..., :3, :3], Tt[..., :3, 3]
        if Tt.ndim == 2:
            return points @ R.transpose(-1, -2) + t
        return points @ R.transpose(-1, -2) + t[..., None, :]
    Tn = np.asarray(T, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    R, t = Tn[..., :3, :3], Tn[..., :3, 3]
    if Tn.ndim == 2:
        return p @ R.T + t
    return p @ np.swapaxes(R, -1, -2) + t[..., None, :]


def rotate_vectors(T_or_R: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Rotate direction vectors ``(..., 3)`` by the rotation part of a ``(4, 4)`` or ``(3, 3)`` matrix."""
    R = np.asarray(T_or_R, dtype=np.float64)[:3, :3]
    return np.asarray(vectors, dtype=np.float64) @ R.T
