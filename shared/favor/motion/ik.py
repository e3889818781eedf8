"""Batched damped least-squares IK on a joint chain (arm: the wrist follows its path; legs: feet stay).

Each frame of the batch is solved independently and all frames at once.  The unknowns are
small world-frame rotations ``w_j`` at the chain's joints; the effector's position moves by
``w_j x (p_e - p_j)`` and its rotation by ``w_j``, the classic geometric Jacobian.  A step is
the weighted damped least-squares solution
``dw = D J^T (J D J^T + lambda I)^-1 e`` (``D``: per-joint weights, so a spine joint moves
less than a shoulder), written back as ``R_local_j <- exp(R_parent^T w_j) R_local_j``.  A few
iterations bring a starting pose interpolated on SO(3) onto the target within a millimetre.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from favor.body import SMPLX_JOINT_NAMES, SMPLX_PARENTS
from favor.geometry import rotations
from favor.motion.config import MotionOptions
from favor.motion.kinematics import PoseKinematics

J = SMPLX_JOINT_NAMES.index


@dataclass(frozen=True)
class Chain:
    """Joints moved by the IK (SMPL-X indices, root side first), their weights and the effector."""

    joints: tuple[int, ...]
    weights: tuple[float, ...]
    effector: int


def arm_chain(side: str) -> Chain:
    """Spine (a little), collar, shoulder, elbow and wrist of one side; the wrist is the effector."""
    names = ("spine1", "spine2", "spine3", f"{side}_collar", f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist")
    return Chain(tuple(J(n) for n in names), (0.05, 0.05, 0.08, 0.3, 1.0, 1.0, 0.6), J(f"{side}_wrist"))


def leg_chain(side: str) -> Chain:
    """Hip, knee and ankle of one leg; the ankle is the effector."""
    names = (f"{side}_hip", f"{side}_knee", f"{side}_ankle")
    return Chain(tuple(J(n) for n in names), (1.0, 1.0, 1.0), J(f"{side}_ankle"))


@dataclass(frozen=True)
class IKResult:
    """The solved local rotations and the remaining error per frame."""

    local: torch.Tensor
    """``(B, 55, 3, 3)`` local rotations (hands include the mean hand, as :meth:`PoseKinematics.local_rotmats`)."""
    position_error: torch.Tensor
    """``(B,)`` effector position error, metres."""
    rotation_error: torch.Tensor
    """``(B,)`` effector rotation error, radians."""


def _skew(v: torch.Tensor) -> torch.Tensor:
    z = torch.zeros_like(v[..., 0])
    return torch.stack(
        [
            torch.stack([z, -v[..., 2], v[..., 1]], -1),
            torch.stack([v[..., 2], z, -v[..., 0]], -1),
            torch.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


@torch.no_grad()
def solve_chain(
    kin: PoseKinematics,
    local: torch.Tensor,
    transl: torch.Tensor,
    chain: Chain,
    target_pos: torch.Tensor,
    target_rot: torch.Tensor | None,
    *,
    iters: int = 8,
    damping: float = 1e-3,
    rot_scale: float = 0.1,
    active: torch.Tensor | None = None,
    tol: float = 1e-4,
    rot_tol: float = 1e-3,
) -> IKResult:
    """Move ``chain`` so its effector reaches ``target_pos`` (and ``target_rot``) in every frame.

    Args:
        kin: posing of the body shape.
        local: ``(B, 55, 3, 3)`` starting local rotations (not modified).
        transl: ``(B, 3)`` body translations, metres.
        chain: the joints to move and the effector.
        target_pos: ``(B, 3)`` effector positions, world, metres.
        target_rot: ``(B, 3, 3)`` effector world rotations (of its bind frame), or None for position only.
        iters: least-squares iterations.
        damping: lambda^2, metres^2.
        rot_scale: metres per radian when rotation and position errors are weighed together.
        active: ``(B,)`` bool, frames to solve (the others keep ``local``); all when None.
        tol, rot_tol: stop early once every frame is this close (metres, radians).
    """
    local = local.clone()
    rows = torch.arange(local.shape[0]) if active is None else torch.nonzero(active).flatten()
    joints = torch.as_tensor(chain.joints)
    parents = torch.as_tensor([SMPLX_PARENTS[j] for j in chain.joints])
    weight = torch.as_tensor(chain.weights, dtype=local.dtype).repeat_interleave(3)
    use_rot = target_rot is not None
    pos_err = torch.zeros(local.shape[0], dtype=local.dtype)
    rot_err = torch.zeros_like(pos_err)
    if len(rows) == 0:
        return IKResult(local, pos_err, rot_err)
    sub, tr, tp = local[rows], transl[rows], target_pos[rows].to(local)
    trot = target_rot[rows].to(local) if target_rot is not None else None
    eye = torch.eye(6 if use_rot else 3, dtype=local.dtype)
    for it in range(iters + 1):
        posed = kin.pose_rotmats(sub, tr)
        p_e = posed.positions[:, chain.effector]
        e_pos = tp - p_e
        if trot is not None:
            e_rot = rotations.rotmat_to_rotvec(trot @ posed.rotations[:, chain.effector].transpose(-1, -2))
            error = torch.cat([e_pos, rot_scale * e_rot], dim=-1)
        else:
            error = e_pos
        converged = float(e_pos.norm(dim=-1).max()) < tol and (not use_rot or float(e_rot.norm(dim=-1).max()) < rot_tol)
        if it == iters or converged:
            pos_err[rows] = e_pos.norm(dim=-1)
            if use_rot:
                rot_err[rows] = e_rot.norm(dim=-1)
            break
        lever = p_e[:, None] - posed.positions[:, joints]  # (b, n, 3)
        jac_pos = -_skew(lever)  # dp = w x lever = -[lever]x w
        blocks = [jac_pos]
        if use_rot:
            blocks.append(rot_scale * torch.eye(3, dtype=local.dtype).expand_as(jac_pos))
        jac = torch.cat(blocks, dim=-2)  # (b, n, m, 3)
        jac = jac.permute(0, 2, 1, 3).reshape(len(rows), eye.shape[0], -1)  # (b, m, 3n)
        jd = jac * weight
        step = jd.transpose(1, 2) @ torch.linalg.solve(jd @ jac.transpose(1, 2) + damping * eye, error[..., None])
        w = step[..., 0].reshape(len(rows), len(chain.joints), 3)
        parent_rot = posed.rotations[:, parents]
        w_local = (parent_rot.transpose(-1, -2) @ w[..., None])[..., 0]
        sub[:, joints] = rotations.rotvec_to_rotmat(w_local) @ sub[:, joints]
    local[rows] = sub
    return IKResult(local, pos_err, rot_err)


@torch.no_grad()
def ease_jumps(
    local: torch.Tensor,
    joints: Sequence[int],
    active: torch.Tensor,
    *,
    max_step_rad: float,
    radius: int,
    windows: list[tuple[int, int]] | None = None,
) -> tuple[torch.Tensor, int]:
    """Spread any sudden change of ``joints`` between consecutive ``active`` frames over a few frames.

    Each frame's IK starts from its own interpolated pose, and near a singular arm two
    neighbouring frames can land on different branches (the elbow flips).  Where a joint turns by
    more than ``max_step_rad`` from one frame to the next, the chain's rotations over the frames
    ``radius`` either side (within the run of active frames) are replaced by the geodesic
    between the rotations just outside that window: the branch change takes ``2 radius + 1``
    frames instead of one, and the effector leaves its path only there.

    A jump larger than ``2 radius`` steps of ``max_step_rad`` gets a window wide enough to keep every
    joint's turn per frame within ``max_step_rad`` (where the run of active frames allows).
    ``windows``: when given, each eased ``(first, last)`` frame range is appended to it.

    Returns:
        The eased ``(B, 55, 3, 3)`` rotations and the number of jumps eased.
    """
    out = local.clone()
    idx = torch.as_tensor(list(joints))
    act = active.numpy().astype(bool)
    count = 0
    t = 1
    while t < len(out):
        if not (act[t] and act[t - 1]):
            t += 1
            continue
        step = rotations.rotmat_geodesic_distance(out[t, idx], out[t - 1, idx]).max()
        if float(step) <= max_step_rad:
            t += 1
            continue
        first, last = t - 1, t
        wide = max(radius, math.ceil(0.5 * float(step) / max_step_rad))
        while first > 0 and act[first - 1] and t - first <= wide:
            first -= 1
        while last < len(out) - 1 and act[last + 1] and last - t < wide:
            last += 1
        a, b = out[first, idx], out[last, idx]
        w = torch.linspace(0.0, 1.0, last - first + 1, dtype=out.dtype)[:, None].expand(-1, len(idx))
        rel = rotations.rotmat_to_rotvec(a.transpose(-1, -2) @ b)  # (J, 3)
        out[first : last + 1, idx] = a[None] @ rotations.rotvec_to_rotmat(rel[None] * w[..., None])
        if windows is not None:
            windows.append((first, last))
        count += 1
        t = last + 1
    return out, count


def ease_branch_flips(
    local: torch.Tensor,
    chain: Chain,
    active: torch.Tensor,
    options: MotionOptions,
    *,
    kin: PoseKinematics | None = None,
    transl: torch.Tensor | None = None,
    target_rot: torch.Tensor | None = None,
) -> tuple[torch.Tensor, int]:
    """:func:`ease_jumps` on an IK'd chain at ``options.fps`` with the arm's branch-flip limits
    (``options.ik_max_joint_step_rad_s``, ``options.ik_ease_s``).

    With ``kin``, ``transl`` ``(B, 3)`` and the effector's world rotations ``target_rot`` ``(B, 3, 3)``, the
    effector keeps its target rotation through each eased window: easing every joint on its own geodesic
    turns the effector by the composition of all of them, and a shoulder, elbow and wrist flipping
    together (the arm swapping branch under a hand that turns with its object) make a whole turn of
    the hand in a few frames — the held object spun with it.  Its local rotation is then the one that
    gives the target under its eased parent; the wrist position leaves its path in the window only.
    """
    fps = options.fps
    step = options.ik_max_joint_step_rad_s / fps
    windows: list[tuple[int, int]] = []
    out, count = ease_jumps(
        local, chain.joints, active, max_step_rad=step, radius=round(options.ik_ease_s * fps), windows=windows
    )
    if kin is None or transl is None or target_rot is None or not windows:
        return out, count
    parent = SMPLX_PARENTS[chain.effector]
    with torch.no_grad():
        for first, last in windows:
            rows = slice(first, last + 1)
            R_parent = kin.pose_rotmats(out[rows], transl[rows]).rotations[:, parent]
            out[rows, chain.effector] = R_parent.transpose(-1, -2) @ target_rot[rows].to(out)
    return out, count


def rotmats_to_pose(local: torch.Tensor, hand_mean: torch.Tensor) -> dict[str, torch.Tensor]:
    """Axis-angle pose fields of ``(B, 55, 3, 3)`` local rotations (hands back to offsets from the mean)."""
    rv = rotations.rotmat_to_rotvec(local)
    hands = rv[:, 25:] - hand_mean.to(rv)
    return {
        "global_orient": rv[:, 0],
        "body_pose": rv[:, 1:22],
        "jaw_pose": rv[:, 22],
        "leye_pose": rv[:, 23],
        "reye_pose": rv[:, 24],
        "left_hand_pose": hands[:, :15],
        "right_hand_pose": hands[:, 15:],
    }
