"""The terms of the keyframe objective, each a scalar torch function of one posed body.

Paper eq. 1 (:func:`penetration`), eq. 2 (:func:`contact`) and eq. 4's L_reg
(:func:`pose_regularizer`), plus what a full body standing at a table needs: palm-to-target
(to get from the rest pose to the object), joint limits, soles on the floor, no body vertex
inside static objects, balance and gaze.  Points are world frame, metres, z up.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from favor.body import SMPLX_JOINT_NAMES

SdfFn = Callable[[torch.Tensor], torch.Tensor]
"""``(..., 3)`` world points -> ``(...)`` signed distance, metres, positive outside."""

HEAD = SMPLX_JOINT_NAMES.index("head")
_CANONICAL_FORWARD = torch.tensor([0.0, 0.0, 1.0])


def penetration(hand_sdf: torch.Tensor) -> torch.Tensor:
    """eq. 1: ``sum_i -min(SDF(v_i), 0)`` from the ``(N,)`` object SDF at the hand vertices, metres."""
    return torch.relu(-hand_sdf).sum()


def touch(hand_sdf: torch.Tensor) -> torch.Tensor:
    """Squared gap (m^2) between the object and the hand vertex nearest it (0 once touching)."""
    return torch.relu(hand_sdf.min()).square()


def contact(anchors: torch.Tensor, object_points: torch.Tensor, radius: float) -> torch.Tensor:
    """eq. 2: mean squared distance of the anchor/object-point pairs closer than ``radius``.

    Args:
        anchors: ``(17, 3)`` hand anchor positions.
        object_points: ``(K, 3)`` points on the object surface.
        radius: the indicator's threshold, metres (3 cm in the paper).

    Returns:
        m^2; zero when no pair is within ``radius``.
    """
    d2 = torch.cdist(anchors, object_points).square()
    mask = (d2 < radius**2).to(d2.dtype)
    return (d2 * mask).sum() / mask.sum().clamp(min=1.0)


def anchor_attraction(anchors: torch.Tensor, sdf: SdfFn, radius: float) -> torch.Tensor:
    """Mean squared surface distance of the anchors within ``radius`` outside the object, m^2.

    eq. 2 with the nearest surface point instead of a sampled vertex: it closes the last
    millimetres that a finite surface sample cannot resolve.
    """
    d = sdf(anchors)
    near = ((d > 0) & (d < radius)).to(d.dtype)
    return (d.square() * near).sum() / near.sum().clamp(min=1.0)


def palm_target(
    centre: torch.Tensor,
    normal: torch.Tensor,
    axis: torch.Tensor,
    target_centre: torch.Tensor,
    target_normal: torch.Tensor,
    target_axis: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Palm centre squared distance (m^2) and orientation misfit ``(1 - cos n) + (1 - cos a)``."""
    pos = (centre - target_centre).square().sum()
    rot = (1.0 - (normal * target_normal).sum()) + (1.0 - (axis * target_axis).sum())
    return pos, rot


def pose_regularizer(pose: torch.Tensor, reference: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """eq. 4's L_reg: per-joint weighted L1 of ``(J, 3)`` axis-angles to a reference, radians."""
    return ((pose - reference).abs().sum(dim=-1) * weights).sum()


def feet_on_floor(soles: torch.Tensor, soles_ref: torch.Tensor) -> torch.Tensor:
    """Soles where they stood flat at the standing spot: summed squared offset of ``(S, 3)`` soles, m^2.

    ``soles_ref`` is the rest pose's soles (lowest at z = 0; the sole set spans the foot's
    arch, so not every sole vertex is at 0).  A sum, not a mean: one lifted heel must cost
    as much as it looks.
    """
    return (soles - soles_ref).square().sum()


def static_collision(points: torch.Tensor, obstacles: SdfFn, margin: float = 0.0) -> torch.Tensor:
    """Summed depth (metres) of ``(N, 3)`` body points inside the static obstacles (plus ``margin``)."""
    return torch.relu(margin - obstacles(points)).sum()


def balance(joints: torch.Tensor, feet_centre_xy: torch.Tensor, radius: float) -> torch.Tensor:
    """Centre of mass (mean of the 22 body joints) beyond ``radius`` of the feet centre, squared, m^2."""
    com = joints[:22, :2].mean(dim=0)
    return torch.relu((com - feet_centre_xy).norm() - radius).square()


def gaze(joints: torch.Tensor, rotmats: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``1 - cos`` between the head's forward axis and the direction to ``target``."""
    forward = rotmats[HEAD] @ _CANONICAL_FORWARD.to(rotmats)
    to_target = target - joints[HEAD]
    return 1.0 - (forward * to_target).sum() / to_target.norm().clamp(min=1e-6)


def rotation_misfit(R: torch.Tensor, R_target: torch.Tensor) -> torch.Tensor:
    """Squared Frobenius norm of ``R - R_target`` (``(3, 3)``); 8 sin^2(angle/2) for rotations."""
    return (R - R_target).square().sum()
