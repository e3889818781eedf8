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

Rigid points a joint carries (:class:`Attached`: the carried object's surface samples, bound to the
grasping wrist as eq. 6 binds them) may join the loss with their own wanted gap per frame: the body
(the arm chain and the trunk) then moves so the object clears the scene too.  Their culling is the
same: one test of the object's bounding sphere per frame, then only the points that come near.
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
from favor.motion.kinematics import Posed, PoseKinematics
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
class Attached:
    """Rigid points carried by one joint that eq. 5 keeps ``gap`` off the obstacles (moving the body, not them)."""

    joint: int
    points: torch.Tensor
    """``(K, 3)`` in the joint's frame (its world rotation and position, as :class:`Posed` gives them)."""
    gap: torch.Tensor
    """``(F,)`` wanted gap per frame of ``frames`` (metres); the hinge is ``relu(gap - SDF)`` per point."""

    def world(self, rotations: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        """``(B, K, 3)`` world positions for ``(B, 55, 3, 3)`` joint rotations and ``(B, 55, 3)`` positions."""
        R, p = rotations[:, self.joint], positions[:, self.joint]
        return torch.einsum("bij,kj->bki", R, self.points.to(R)) + p[:, None]


@dataclass(frozen=True)
class AvoidanceReport:
    """What eq. 5 did on one stretch of frames."""

    frames_checked: int
    frames_optimized: int
    vertices_optimized: int
    depth_before_m: float
    """Deepest collision vertex inside an obstacle before, metres."""
    depth_after_m: float
    attached_gap_before_m: float | None = None
    """Smallest SDF value of the attached points (minus their wanted gap) over the frames, before; None
    without attached points.  Negative: some point is closer than wanted (or inside)."""
    attached_gap_after_m: float | None = None


def avoid_obstacles(
    kin: PoseKinematics,
    track: PoseTrack,
    frames: np.ndarray,
    obstacles: PrimitiveSet,
    vertex_ids: np.ndarray,
    wrist_targets: dict[str, torch.Tensor],
    options: MotionOptions,
    attached: Attached | None = None,
    open_end: bool = False,
) -> AvoidanceReport:
    """Push the body out of ``obstacles`` in ``frames`` (edits ``track.local`` in place).

    Args:
        frames: ``(F,)`` frame indices that may change (keyframes excluded by the caller).
        vertex_ids: ``(N,)`` collision vertices.
        wrist_targets: per side, ``(T, 3)`` wrist positions to keep (NaN where free).
        attached: rigid points (the carried object) kept ``attached.gap`` off the obstacles as well.
        open_end: the frame after the last of ``frames`` is not fixed (a rollout's next chunk is predicted from
            these corrected frames), so a correction reaching the last frame need not ease out there.
    """
    frames = np.asarray(frames, dtype=np.int64)
    if len(obstacles) == 0 or len(frames) == 0:
        return AvoidanceReport(len(frames), 0, 0, 0.0, 0.0)
    idx = torch.as_tensor(frames)
    with torch.no_grad():
        posed = kin.pose_rotmats(track.local[idx], track.transl[idx])
        joint_near = obstacles(posed.positions) < options.avoid_coarse_m  # (F, 55)
        frame_near = joint_near.any(dim=1)
        if attached is not None:
            # one test per frame for the carried points: their bounding sphere
            centre_local = (attached.points.amin(dim=0) + attached.points.amax(dim=0)) / 2
            radius = float((attached.points - centre_local).norm(dim=-1).max())
            centre = Attached(attached.joint, centre_local[None], attached.gap).world(posed.rotations, posed.positions)
            frame_near = frame_near | (obstacles(centre[:, 0]) < radius + attached.gap.to(centre) + options.cull_m)
        cand_rows = torch.nonzero(frame_near).flatten()
        cand = idx[cand_rows]
        # a vertex can only be near an obstacle if the joint that carries most of it is
        ids = torch.as_tensor(np.asarray(vertex_ids))
        ids = ids[joint_near.any(dim=0)[kin.skin_joints[ids, 0]]]
        if len(cand) == 0 or (len(ids) == 0 and attached is None):
            return AvoidanceReport(len(frames), 0, 0, 0.0, 0.0)
        vertex_ids = ids.numpy()
        cand_posed = Posed(posed.rotations[cand_rows], posed.positions[cand_rows])
        d = obstacles(kin.skin(cand_posed, vertex_ids)) if len(vertex_ids) else torch.zeros(len(cand), 0)  # (F', N)
        depth_before = float((-d.min()).clamp(min=0.0)) if d.numel() else 0.0
        near = d < options.cull_m
        frame_sel = near.any(dim=1)
        penetrating_body = d < options.avoid_margin_m
        gap_before = None
        if attached is not None:
            da = obstacles(attached.world(cand_posed.rotations, cand_posed.positions)) - attached.gap[cand_rows, None]
            gap_before = float(da.min())
            near_a = da < options.cull_m
            frame_sel = frame_sel | near_a.any(dim=1)
        if not bool(frame_sel.any()):
            return AvoidanceReport(len(frames), 0, 0, depth_before, depth_before, gap_before, gap_before)
        vert_sel = torch.as_tensor(np.asarray(vertex_ids))[near[frame_sel].any(dim=0)]
        penetrating = bool(penetrating_body[frame_sel].any())
        point_sel = torch.zeros(0, dtype=torch.int64)
        if attached is not None:
            point_sel = torch.nonzero(near_a[frame_sel].any(dim=0)).flatten()
            penetrating = penetrating or bool((da[frame_sel] < 0).any())
        # the frames near obstacles, widened so a correction can ease in and out over time
        opt_frames = torch.as_tensor(_dilate(cand[frame_sel].numpy(), frames, options.avoid_ease_frames(options.fps)))
    if not penetrating:
        return AvoidanceReport(len(frames), 0, len(vert_sel), depth_before, depth_before, gap_before, gap_before)

    joints = torch.as_tensor(UPPER_BODY)
    base = track.local[opt_frames].clone()
    transl = track.transl[opt_frames]
    delta = torch.zeros(len(opt_frames), len(UPPER_BODY), 3, dtype=base.dtype, requires_grad=True)
    targets = {side: t[opt_frames] for side, t in wrist_targets.items()}
    wrist_ids = {side: SMPLX_JOINT_NAMES.index(f"{side}_wrist") for side in targets}
    joint_reg = torch.as_tensor([options.avoid_trunk_reg if j in TRUNK else 1.0 for j in UPPER_BODY], dtype=base.dtype)
    carried = None
    if attached is not None and len(point_sel):
        rows = torch.as_tensor(np.searchsorted(frames, opt_frames.numpy()) if _sorted(frames) else
                               [int(np.flatnonzero(frames == f)[0]) for f in opt_frames.numpy()])  # fmt: skip
        carried = Attached(attached.joint, attached.points[point_sel].to(base), attached.gap[rows].to(base))
    adam = Adam([delta], lr=options.avoid_lr)
    runs = _runs(opt_frames.numpy())
    open_run = open_end and int(opt_frames[-1]) == int(frames.max())
    for _ in range(options.avoid_iters):
        local = base.clone()
        local[:, joints] = base[:, joints] @ rotations.rotvec_to_rotmat(delta)
        posed = kin.pose_rotmats(local, transl)
        loss = options.avoid_reg * (delta.abs().sum(dim=-1) * joint_reg).sum()
        if len(vert_sel):
            loss = torch.relu(options.avoid_margin_m - obstacles(kin.skin(posed, vert_sel))).sum() + loss
        if carried is not None:
            pts = carried.world(posed.rotations, posed.positions)
            loss = loss + torch.relu(carried.gap[:, None] - obstacles(pts)).sum()
        loss = loss + options.avoid_smooth * _roughness(delta, runs, open_run)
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
        depth_after = 0.0
        cand_posed = kin.pose_rotmats(track.local[cand], track.transl[cand])
        if len(vertex_ids):
            after = obstacles(kin.skin(cand_posed, vertex_ids))
            depth_after = float((-after.min()).clamp(min=0.0))
        gap_after = None
        if attached is not None:
            pts = attached.world(cand_posed.rotations, cand_posed.positions)
            gap_after = float((obstacles(pts) - attached.gap[cand_rows, None]).min())
    return AvoidanceReport(
        len(frames), len(opt_frames), len(vert_sel), depth_before, depth_after, gap_before, gap_after
    )


def _sorted(a: np.ndarray) -> bool:
    return bool(np.all(np.diff(a) > 0))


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


def _roughness(delta: torch.Tensor, runs: list[tuple[int, int]], open_end: bool = False) -> torch.Tensor:
    """Sum of squared frame-to-frame changes of the corrections, the frames beside each run held at 0.

    A correction that appears from one frame to the next moves vertices at metres per second;
    this term makes it ease in and out instead (the frames beside a run are not corrected).
    ``open_end``: the last run's last frame is not held (nothing after it is fixed).
    """
    total = delta.new_zeros(())
    for k, (a, b) in enumerate(runs):
        seq = delta[a : b + 1]
        tail = [] if open_end and k == len(runs) - 1 else [torch.zeros_like(seq[:1])]
        padded = torch.cat([torch.zeros_like(seq[:1]), seq, *tail])
        total = total + (padded[1:] - padded[:-1]).pow(2).sum()
    return total
