"""Joint interpolation between key poses on SO(3).

Every body joint (and ``global_orient``) moves along the geodesic between its two key
rotations, ``R(s) = R_a exp(s log(R_a^T R_b))``; ``transl`` and the finger axis-angles are
blended linearly (fingers move little and their axis-angles are small).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from favor.body import BodyParams
from favor.geometry import rotations
from favor.motion.kinematics import PoseKinematics

BODY_JOINTS = 25
"""Pelvis, the 21 body joints, the jaw and the eyes: the joints interpolated on SO(3)."""


@dataclass
class PoseTrack:
    """A motion as the optimizers edit it (``T`` frames, float32, world frame).

    Attributes:
        local: ``(T, 55, 3, 3)`` local joint rotations; hand joints include the mean hand.
        transl: ``(T, 3)`` metres.
        left_hand, right_hand: ``(T, 15, 3)`` axis-angle offsets from the mean hand.
        betas: ``(10,)``.
    """

    local: torch.Tensor
    transl: torch.Tensor
    left_hand: torch.Tensor
    right_hand: torch.Tensor
    betas: torch.Tensor

    @property
    def num_frames(self) -> int:
        return int(self.transl.shape[0])

    def hand(self, side: str) -> torch.Tensor:
        return self.right_hand if side == "right" else self.left_hand

    def refresh_hands(self, hand_mean: torch.Tensor) -> None:
        """Write the finger axis-angles into :attr:`local` (after editing ``left_hand``/``right_hand``)."""
        self.local[:, 25:] = rotations.rotvec_to_rotmat(torch.cat([self.left_hand, self.right_hand], dim=1) + hand_mean)

    def to_params(self) -> BodyParams:
        """SMPL-X parameters of every frame."""
        rv = rotations.rotmat_to_rotvec(self.local[:, :BODY_JOINTS])
        n = self.num_frames
        return BodyParams(
            global_orient=rv[:, 0].contiguous(),
            body_pose=rv[:, 1:22].contiguous(),
            jaw_pose=rv[:, 22].contiguous(),
            leye_pose=rv[:, 23].contiguous(),
            reye_pose=rv[:, 24].contiguous(),
            left_hand_pose=self.left_hand.contiguous(),
            right_hand_pose=self.right_hand.contiguous(),
            transl=self.transl.contiguous(),
            betas=self.betas.to(rv)[None].expand(n, -1).contiguous(),
        )


def geodesic(Ra: torch.Tensor, Rb: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotations a share ``s`` ``(...)`` of the way from ``Ra`` to ``Rb`` (same shapes)."""
    rel = rotations.rotmat_to_rotvec(Ra.transpose(-1, -2) @ Rb)
    return Ra @ rotations.rotvec_to_rotmat(rel * s[..., None])


def interpolate_keys(
    kin: PoseKinematics,
    keys: BodyParams,
    key_a: np.ndarray,
    key_b: np.ndarray,
    s: np.ndarray,
) -> PoseTrack:
    """Per-frame poses between key poses.

    Args:
        kin: posing of the body shape (its mean hand).
        keys: ``K`` key poses.
        key_a, key_b: ``(T,)`` key indices per frame.
        s: ``(T,)`` progress from ``key_a`` to ``key_b``.
    """
    a = torch.as_tensor(key_a, dtype=torch.long)
    b = torch.as_tensor(key_b, dtype=torch.long)
    w = torch.as_tensor(s, dtype=kin.dtype)
    local = kin.local_rotmats(keys)  # (K, 55, 3, 3)
    body = geodesic(local[a, :BODY_JOINTS], local[b, :BODY_JOINTS], w[:, None].expand(-1, BODY_JOINTS))
    transl = keys.transl[a].to(kin.dtype) * (1 - w[:, None]) + keys.transl[b].to(kin.dtype) * w[:, None]
    left = keys.left_hand_pose[a] * (1 - w[:, None, None]) + keys.left_hand_pose[b] * w[:, None, None]
    right = keys.right_hand_pose[a] * (1 - w[:, None, None]) + keys.right_hand_pose[b] * w[:, None, None]
    track = PoseTrack(
        local=torch.cat([body, local[a, BODY_JOINTS:]], dim=1),
        transl=transl,
        left_hand=left.to(kin.dtype),
        right_hand=right.to(kin.dtype),
        betas=keys.betas[0].to(kin.dtype),
    )
    track.refresh_hands(kin.hand_mean)
    return track
