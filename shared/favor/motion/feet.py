"""Planted feet: while the avatar stands at a spot its feet do not move (walks: :mod:`favor.motion.walk`).

The pelvis may shift and turn between the key poses (weight shift, a lean into a reach); the
legs are then re-solved with IK so each ankle keeps the world pose it has in the step's start
pose, and the toe joints keep their start rotations, so every sole vertex stays exactly put.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from favor.body import SMPLX_JOINT_NAMES
from favor.motion.ik import leg_chain, solve_chain
from favor.motion.interpolate import PoseTrack
from favor.motion.kinematics import Posed, PoseKinematics

TOES = {side: SMPLX_JOINT_NAMES.index(f"{side}_foot") for side in ("left", "right")}


@dataclass(frozen=True)
class FeetReport:
    frames: int
    max_ankle_error_m: float
    """Largest remaining ankle position error after the leg IK, metres."""


def pin_feet(
    kin: PoseKinematics,
    track: PoseTrack,
    frames: np.ndarray,
    anchor: Posed,
    anchor_local: torch.Tensor,
    *,
    iters: int = 8,
    damping: float = 1e-4,
) -> FeetReport:
    """Keep both feet of ``frames`` where they are in the anchor pose (edits ``track.local``).

    Args:
        frames: ``(F,)`` frame indices.
        anchor: the posed start pose of the step (batch 1).
        anchor_local: ``(1, 55, 3, 3)`` its local rotations.
    """
    idx = torch.as_tensor(np.asarray(frames, dtype=np.int64))
    if len(idx) == 0:
        return FeetReport(0, 0.0)
    local = track.local[idx]
    worst = 0.0
    for side in ("left", "right"):
        chain = leg_chain(side)
        n = len(idx)
        target_pos = anchor.positions[:, chain.effector].expand(n, 3)
        target_rot = anchor.rotations[:, chain.effector].expand(n, 3, 3)
        result = solve_chain(
            kin, local, track.transl[idx], chain, target_pos, target_rot, iters=iters, damping=damping, rot_scale=0.2
        )
        local = result.local
        local[:, TOES[side]] = anchor_local[0, TOES[side]]
        worst = max(worst, float(result.position_error.max()))
    track.local[idx] = local
    return FeetReport(len(idx), worst)
