"""Obstacle avoidance (paper eq. 5) with spatial culling.

    argmin_Theta  sum_ij -min(SDF_Qi(V_j) - margin, 0)  +  reg ||Theta - Theta_pred||_1

``Q_i`` are the scene's analytic primitives (static objects and every object not being
carried, :class:`~favor.geometry.sdf.PrimitiveSet`), ``V_j`` the body's collision vertices
(a farthest-point sample of the skin).  Only frames in which some vertex comes within
``cull_m`` of an obstacle are optimized, and only the vertices that do; a coarse test on the
joints first skips frames whose whole body is far from everything.  The unknowns are
rotations of the upper body (spine, neck, collars, arms) applied on the right of each joint's
predicted rotation; the legs are left alone so the planted feet stay where they are.  Where
the wrist has a target (it follows its path, or holds an object) a quadratic term keeps it
there, so the elbow and shoulder give way rather than the hand.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from favor.body import SMPLX_JOINT_NAMES
from favor.geometry import rotations
from favor.geometry.sdf import PrimitiveSet
from favor.motion.config import MotionOptions
from favor.motion.interpolate import PoseTrack
from favor.motion.kinematics import PoseKinematics
from favor.optim import Adam

UPPER_BODY = tuple(
    SMPLX_JOINT_NAMES.index(n)
    for n in (
        "spine1", "spine2", "spine3", "neck", "head", "left_collar", "right_collar", "left_shoulder",
        "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    )
)  # fmt: skip
TRUNK = frozenset(SMPLX_JOINT_NAMES.index(n) for n in ("spine1", "spine2", "spine3", "neck", "head"))


@dataclass(frozen=True)
class AvoidanceReport:
    """What eq. 5 did on one stretch of frames."""

    frames_checked: int
    frames_optimized: int
    vertices_optimized: int
    depth_before_m: float
    """Deepest collision vertex inside an obstacle before, metres."""
    depth_after_m: float


def avoid_obstacles(
    kin: PoseKinematics,
    track: PoseTrack,
    frames: np.ndarray,
    obstacles: PrimitiveSet,
    vertex_ids: np.ndarray,
    wrist_targets: dict[str, torch.Tensor],
    options: MotionOptions,
) -> AvoidanceReport:
    """Push the body out of ``obstacles`` in ``frames`` (edits ``track.local`` in place).

    Args:
        frames: ``(F,)`` frame indices that may change (keyframes excluded by the caller).
        vertex_ids: ``(N,)`` collision vertices.
        wrist_targets: per side, ``(T, 3)`` wrist positions to keep (NaN where free).
    """
    frames = np.asarray(frames, dtype=np.int64)
    if len(obstacles) == 0 or len(frames) == 0:
        return AvoidanceReport(len(frames), 0, 0, 0.0, 0.0)
    idx = torch.as_tensor(frames)
    with torch.no_grad():
        posed = kin.pose_rotmats(track.local[idx], track.transl[idx])
        joint_near = obstacles(posed.positions) < options.avoid_coarse_m  # (F, 55)
        cand = idx[joint_near.any(dim=1)]
        # a vertex can only be near an obstacle if the joint that carries most of it is
        ids = torch.as_tensor(np.asarray(vertex_ids))
        ids = ids[joint_near.any(dim=0)[kin.skin_joints[ids, 0]]]
        if len(cand) == 0 or len(ids) == 0:
            return AvoidanceReport(len(frames), 0, 0, 0.0, 0.0)
        vertex_ids = ids.numpy()
        verts = kin.vertices_local(track.local[cand], track.transl[cand], vertex_ids)
        d = obstacles(verts)  # (F', N)
        depth_before = float((-d.min()).clamp(min=0.0))
        near = d < options.cull_m
        frame_sel = near.any(dim=1)
        if not bool(frame_sel.any()):
            return AvoidanceReport(len(frames), 0, 0, depth_before, depth_before)
        vert_sel = torch.as_tensor(np.asarray(vertex_ids))[near[frame_sel].any(dim=0)]
        penetrating = bool((d[frame_sel] < options.avoid_margin_m).any())
        # the frames near obstacles, widened so a correction can ease in and out over time
        opt_frames = torch.as_tensor(_dilate(cand[frame_sel].numpy(), frames, options.avoid_ease_frames(options.fps)))
    if not penetrating:
        return AvoidanceReport(len(frames), 0, len(vert_sel), depth_before, depth_before)

    joints = torch.as_tensor(UPPER_BODY)
    base = track.local[opt_frames].clone()
    transl = track.transl[opt_frames]
    delta = torch.zeros(len(opt_frames), len(UPPER_BODY), 3, dtype=base.dtype, requires_grad=True)
    targets = {side: t[opt_frames] for side, t in wrist_targets.items()}
    wrist_ids = {side: SMPLX_JOINT_NAMES.index(f"{side}_wrist") for side in targets}
    joint_reg = torch.as_tensor([options.avoid_trunk_reg if j in TRUNK else 1.0 for j in UPPER_BODY], dtype=base.dtype)
    adam = Adam([delta], lr=options.avoid_lr)
    runs = _runs(opt_frames.numpy())
    for _ in range(options.avoid_iters):
        local = base.clone()
        local[:, joints] = base[:, joints] @ rotations.rotvec_to_rotmat(delta)
        posed = kin.pose_rotmats(local, transl)
        v = kin.skin(posed, vert_sel)
        reg = options.avoid_reg * (delta.abs().sum(dim=-1) * joint_reg).sum()
        loss = torch.relu(options.avoid_margin_m - obstacles(v)).sum() + reg
        loss = loss + options.avoid_smooth * _roughness(delta, runs)
        for side, target in targets.items():
            keep = ~torch.isnan(target[:, 0])
            if bool(keep.any()):
                err = posed.positions[keep, wrist_ids[side]] - target[keep]
                loss = loss + options.avoid_wrist_weight * (err * err).sum()
        adam.zero_grad()
        loss.backward()
        adam.step()
    with torch.no_grad():
        local = base.clone()
        local[:, joints] = base[:, joints] @ rotations.rotvec_to_rotmat(delta)
        track.local[opt_frames] = local
        after = obstacles(kin.vertices_local(track.local[cand], track.transl[cand], vertex_ids))
        depth_after = float((-after.min()).clamp(min=0.0))
    return AvoidanceReport(len(frames), len(opt_frames), len(vert_sel), depth_before, depth_after)


def _dilate(selected: np.ndarray, allowed: np.ndarray, radius: int) -> np.ndarray:
    """``selected`` frames widened by ``radius`` frames on each side, within ``allowed``, sorted."""
    if radius <= 0 or len(selected) == 0:
        return np.sort(selected)
    near = (np.abs(allowed[:, None] - selected[None, :]) <= radius).any(axis=1)
    return np.sort(allowed[near])


def _runs(frames: np.ndarray) -> list[tuple[int, int]]:
    """``[first, last]`` row ranges of consecutive frame numbers in sorted ``frames``."""
    if len(frames) == 0:
        return []
    breaks = np.flatnonzero(np.diff(frames) != 1)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [len(frames) - 1]])
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True)]


def _roughness(delta: torch.Tensor, runs: list[tuple[int, int]]) -> torch.Tensor:
    """Sum of squared frame-to-frame changes of the corrections, the frames beside each run held at 0.

    A correction that appears from one frame to the next moves vertices at metres per second;
    this term makes it ease in and out instead (the frames beside a run are not corrected).
    """
    total = delta.new_zeros(())
    for a, b in runs:
        seq = delta[a : b + 1]
        padded = torch.cat([torch.zeros_like(seq[:1]), seq, torch.zeros_like(seq[:1])])
        total = total + (padded[1:] - padded[:-1]).pow(2).sum()
    return total
