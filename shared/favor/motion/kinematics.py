"""Fast posing for the motion optimizers: forward kinematics and skinning of vertex subsets.

The body model's ``forward`` skins all of its vertices (24,256 for the mannequin), about a
millisecond per frame on one core.  The in-betweening optimizers need far less: IK needs a
few joints, obstacle avoidance a few hundred collision vertices near obstacles, eq. 6 the hand.
:class:`PoseKinematics` is calibrated once per body shape from the public
:class:`~favor.body.BodyModel` interface (one forward at the zero pose with flat hands gives
the bind joints and the rest skin) and then poses joints with the shared
:class:`~favor.body.kinematics.Skeleton` and skins any vertex subset with the model's
4 strongest skin weights per vertex.

It reproduces the model's joints exactly and its vertices to within a few millimetres (the
mannequin binds its skin to slightly different joint positions, SMPL-X adds pose blend
shapes); the final motion and its metrics always come from the model itself.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import torch

from favor.body import SMPLX_PARENTS, BodyModel, BodyParams
from favor.body.kinematics import Skeleton
from favor.geometry import rotations

INFLUENCES = 4
"""Skin weights kept per vertex (the mannequin uses 4; SMPL-X's fifth and later are tiny)."""

_STRONGEST: weakref.WeakKeyDictionary[BodyModel, tuple[np.ndarray, np.ndarray]] = weakref.WeakKeyDictionary()
"""Per body model: its ``INFLUENCES`` strongest skin joints and their renormalized weights (the
dense ``(V, 55)`` weights and their sort cost tens of milliseconds; they never change)."""


def _strongest_weights(model: BodyModel) -> tuple[np.ndarray, np.ndarray]:
    if model not in _STRONGEST:
        weights = np.asarray(model.skin_weights, dtype=np.float64)
        top = np.argsort(-weights, axis=1)[:, :INFLUENCES]
        w = np.take_along_axis(weights, top, axis=1)
        _STRONGEST[model] = top, w / w.sum(axis=1, keepdims=True)
    return _STRONGEST[model]


@dataclass(frozen=True)
class Posed:
    """Joint frames of ``B`` bodies in the params' frame (z-up world for motion), metres.

    Attributes:
        rotations: ``(B, 55, 3, 3)`` world rotation of each joint's bind frame.
        positions: ``(B, 55, 3)`` world joint positions.
    """

    rotations: torch.Tensor
    positions: torch.Tensor


class PoseKinematics:
    """Forward kinematics and subset skinning of one body shape.

    Args:
        model: the body model.
        betas: ``(10,)`` shape; the model's default when None.
        dtype: float dtype of every tensor it returns.
    """

    def __init__(self, model: BodyModel, betas: torch.Tensor | None = None, dtype: torch.dtype = torch.float32) -> None:
        self.model = model
        self.dtype = dtype
        shape = (model.betas if betas is None else torch.as_tensor(betas)).to(dtype).reshape(1, -1)
        hand_mean = torch.as_tensor(model.hand_mean, dtype=dtype)
        zero = BodyParams.zeros(1, dtype)
        zero.betas = shape.clone()
        zero.left_hand_pose = -hand_mean[None, :15]
        zero.right_hand_pose = -hand_mean[None, 15:]
        with torch.no_grad():
            bind = model(zero)
        self.hand_mean = hand_mean  # (30, 3): left 15, right 15
        self.bind_joints = bind.joints[0].detach()  # (55, 3)
        self.rest_vertices = bind.vertices[0].detach()  # (V, 3)
        parents = torch.as_tensor(SMPLX_PARENTS[1:])
        offsets = self.bind_joints.clone()
        offsets[1:] = self.bind_joints[1:] - self.bind_joints[parents]
        self.offsets = offsets
        self.skeleton = Skeleton(SMPLX_PARENTS)
        top, w = _strongest_weights(model)
        self.skin_joints = torch.as_tensor(top, dtype=torch.long)  # (V, K)
        self.skin_weights = torch.as_tensor(w, dtype=dtype)  # (V, K)

    def local_rotmats(self, params: BodyParams) -> torch.Tensor:
        """``(B, 55, 3, 3)`` local joint rotations (hands include the model's mean hand)."""
        pose = params.full_pose().to(self.dtype)
        hands = pose[:, 25:] + self.hand_mean
        return rotations.rotvec_to_rotmat(torch.cat([pose[:, :25], hands], dim=1))

    def pose(self, params: BodyParams) -> Posed:
        """Joint frames of ``params`` (differentiable in every pose field and ``transl``)."""
        return self.pose_rotmats(self.local_rotmats(params), params.transl.to(self.dtype))

    def pose_rotmats(self, local: torch.Tensor, transl: torch.Tensor) -> Posed:
        """Joint frames from ``(B, 55, 3, 3)`` local rotations and ``(B, 3)`` translations."""
        rotations, positions = self.skeleton.forward(local, self.offsets.to(local))
        return Posed(rotations, positions + transl[:, None])

    def skin(self, posed: Posed, vertex_ids: torch.Tensor | np.ndarray) -> torch.Tensor:
        """``(B, N, 3)`` positions of the vertices ``vertex_ids`` ``(N,)`` for posed joints.

        Linear blend skinning as one wide matrix product: each vertex's weights times its
        homogeneous rest position form an ``(N, 55 * 4)`` matrix, and every frame's transposed
        joint affines ``[R_k | p_k - R_k j_k]^T`` stacked side by side an ``(55 * 4, B * 3)`` one.
        A single product over all frames is several times faster than one per frame.
        """
        ids = torch.as_tensor(vertex_ids, dtype=torch.long)
        R, p = posed.rotations, posed.positions
        batch = R.shape[0]
        shift = p - (R @ self.bind_joints.to(p)[..., None])[..., 0]
        affines = torch.cat([R.transpose(-1, -2), shift[:, :, None, :]], dim=2)  # (B, 55, 4, 3)
        wide = affines.reshape(batch, 55 * 4, 3).permute(1, 0, 2).reshape(55 * 4, batch * 3)
        rest = self.rest_vertices[ids].to(p)
        homogeneous = torch.cat([rest, torch.ones_like(rest[:, :1])], dim=1)  # (N, 4)
        dense = torch.zeros(len(ids), 55, dtype=p.dtype, device=p.device)
        dense.scatter_(1, self.skin_joints[ids], self.skin_weights[ids].to(p))
        features = (dense[:, :, None] * homogeneous[:, None, :]).reshape(len(ids), 55 * 4)
        return (features @ wide).reshape(len(ids), batch, 3).transpose(0, 1).contiguous()

    def vertices_local(
        self, local: torch.Tensor, transl: torch.Tensor, vertex_ids: torch.Tensor | np.ndarray
    ) -> torch.Tensor:
        """``(B, N, 3)`` subset of the skin for ``(B, 55, 3, 3)`` local rotations and ``(B, 3)`` translations."""
        return self.skin(self.pose_rotmats(local, transl), vertex_ids)

    def vertices(self, params: BodyParams, vertex_ids: torch.Tensor | np.ndarray) -> torch.Tensor:
        """``(B, N, 3)`` subset of the posed skin."""
        return self.skin(self.pose(params), vertex_ids)


def transform_of_joint(posed: Posed, joint: int) -> torch.Tensor:
    """``(B, 4, 4)`` world transform of one joint's frame (rotation of its bind frame, its position)."""
    batch = posed.positions.shape[0]
    T = torch.zeros(batch, 4, 4, dtype=posed.positions.dtype, device=posed.positions.device)
    T[:, :3, :3] = posed.rotations[:, joint]
    T[:, :3, 3] = posed.positions[:, joint]
    T[:, 3, 3] = 1.0
    return T
