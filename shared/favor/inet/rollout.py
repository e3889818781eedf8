"""The autoregressive rollout: chunks of :data:`~favor.inet.features.HORIZON` frames until the keyframe.

Each step encodes the last frames (:func:`favor.inet.features.encode`), asks the model for the
next chunk, decodes it, and -- before it is fed back as history -- pushes the body out of the
scene's primitives with eq. 5 (:func:`favor.motion.avoidance.avoid_obstacles`, spatially culled:
a chunk far from everything costs one coarse joint test).  The rollout stops at the first frame
whose grasping-hand vertices are within ``tolerance_m`` (mean) of the keyframe's and whose pelvis
is within ``pelvis_tolerance_m``, or when, near the keyframe, a chunk barely brings the hand closer
(``stall_m``); the last ``blend`` frames are then eased onto the exact keyframe
(geodesic per joint, minimum-jerk weights), so the segment ends on it.  A rollout that runs out of
``max_s`` first appends a blend whose length follows the remaining hand distance, and says
it did not arrive (``reached``); the motion gate decides whether that is acceptable.

A G:P rollout carries its object (:class:`Carried`): the network does not see the scene, so eq. 5
also takes the object's surface samples, bound to the grasping wrist as eq. 6 binds them (the
wrist->object transform of the grasp frame), and moves the body so the object keeps the
synthesizer's carry clearance (``MotionOptions.clearance_m``) off the scene and the other objects.
The object starts on its support and ends on its target, touching them on purpose, so the wanted
gap grows from the reading at the start pose (and at the target pose) to the clearance over the
first ``MotionOptions.lift_m`` of the object's travel from it (the synthesizer lifts that much before
it travels), as the synthesizer's clearance search ramps its wanted gap at a path's ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from favor.errors import FavorError
from favor.geometry.sdf import PrimitiveSet
from favor.geometry.transforms import invert_T
from favor.inet import features as F
from favor.inet.runtime import InetRuntime
from favor.motion.avoidance import Attached, avoid_obstacles
from favor.motion.config import MotionOptions
from favor.motion.interpolate import PoseTrack, geodesic
from favor.motion.kinematics import PoseKinematics, transform_of_joint
from favor.motion.trajectories import minimum_jerk
from favor.units import Metres, MetresPerSecond, Seconds


@dataclass(frozen=True)
class RolloutConfig:
    """When the rollout has arrived, and how it lands."""

    tolerance_m: Metres = 0.06
    """Mean distance of the grasping hand's vertices from the keyframe's.  The network slows down as
    it arrives (the data's approaches end slowly), so the last few centimetres are the blend's."""
    pelvis_tolerance_m: Metres = 0.08
    """Pelvis distance from the keyframe's that counts as arrived (with the hand's)."""
    max_s: Seconds = 6.0
    """Longest rollout before the closing blend."""
    stall_radius_m: Metres = 0.15
    stall_m: Metres = 0.015
    """Within ``stall_radius_m`` of the keyframe, a chunk that brings the hand less than ``stall_m`` closer ends
    the rollout too: the network is creeping in, and the blend covers the rest at a walking hand's speed."""
    blend_frames: int = 10
    """Frames eased onto the exact keyframe at the end of an arrived rollout."""
    blend_speed_m_s: MetresPerSecond = 0.35
    """Hand speed that sizes the blend of a rollout that did not arrive."""
    avoid: bool = True
    """Eq. 5 after every chunk."""
    diverge_m: Metres = 1.0
    """A rollout whose pelvis ends a chunk this much farther from the goal than it started is abandoned."""
    plan_factor: float = 2.5
    """A rollout may take this many times the synthesizer's planned frames for the phases it replaces ..."""
    min_frames: int = 30
    """... and at least this many frames."""
    approach_share: float = 0.25
    """Share of a 0:G rollout named ``approach`` (the rest is ``reach``)."""
    gp_shares: tuple[float, float] = (0.15, 0.15)
    """Shares of a G:P rollout named ``lift`` and ``place`` (the rest is ``carry``)."""
    avoid_iters: int | None = 12
    """Eq. 5's Adam iterations per chunk (None: ``MotionOptions.avoid_iters``, 25).  A chunk is 10 frames that
    were just predicted from corrected ones, so its corrections start small: 12 clear the 19 test sequences'
    carries as 25 do (object penetration <= 1 mm, no vertex over 3 m/s) at about half the cost; each iteration
    is a forward and backward pass of the whole skeleton (~6 ms a chunk, one thread)."""
    avoid_carried: bool = True
    """Eq. 5 keeps the carried object (:class:`Carried`) clear too."""
    avoid_smooth: float = 100.0
    """Eq. 5's weight of the frame-to-frame change of its corrections in a chunk (per radian^2; the synthesizer's
    pass over the whole motion uses ``MotionOptions.avoid_smooth``).  A chunk's wrist is free (the network chose
    it), so without a firm tie the corrections of neighbouring frames pick different joints and the hand
    jitters at 3-7 m/s."""


@dataclass(frozen=True)
class Carried:
    """The object a G:P rollout carries from where it stands to its target."""

    points: np.ndarray
    """``(K, 3)`` surface samples in the object's own frame."""
    T_start: np.ndarray
    """``(4, 4)`` its pose as grasped (the rollout's last context frame grasps it there)."""
    T_target: np.ndarray
    """``(4, 4)`` its pose at the place keyframe."""


class _CarriedGap:
    """Eq. 5's attached points and wanted gap per frame for the carried object (see the module docstring)."""

    def __init__(
        self, kin: PoseKinematics, carried: Carried, joint: int, grasp_local: torch.Tensor, grasp_transl: torch.Tensor,
        obstacles: PrimitiveSet, options: MotionOptions,
    ) -> None:  # fmt: skip
        with torch.no_grad():
            T_wrist = transform_of_joint(kin.pose_rotmats(grasp_local[None], grasp_transl[None]), joint)[0]
        T_wo = invert_T(T_wrist.double().numpy()) @ carried.T_start
        self.T_wo = torch.as_tensor(T_wo, dtype=kin.dtype)
        self.joint = joint
        self.points = torch.as_tensor(carried.points @ T_wo[:3, :3].T + T_wo[:3, 3], dtype=kin.dtype)
        self.ends = torch.as_tensor(np.stack([carried.T_start[:3, 3], carried.T_target[:3, 3]]), dtype=kin.dtype)
        with torch.no_grad():
            gaps = [
                float(obstacles(torch.as_tensor(carried.points @ T[:3, :3].T + T[:3, 3], dtype=torch.float32)).min())
                for T in (carried.T_start, carried.T_target)
            ]
        self.end_gaps = torch.as_tensor(gaps, dtype=kin.dtype)
        self.clearance = options.clearance_m
        self.rate = options.clearance_m / max(options.lift_m, 1e-3)

    def attached(self, kin: PoseKinematics, local: torch.Tensor, transl: torch.Tensor) -> Attached:
        """The attached points and their wanted gap in ``(B, 55, 3, 3)`` / ``(B, 3)`` frames."""
        with torch.no_grad():
            posed = kin.pose_rotmats(local, transl)
            origin = posed.rotations[:, self.joint] @ self.T_wo[:3, 3] + posed.positions[:, self.joint]  # (B, 3)
            travel = (origin[:, None] - self.ends[None]).norm(dim=-1)  # (B, 2) from the start and to the target
            gap = (self.end_gaps[None] + self.rate * travel).min(dim=1).values.clamp(max=self.clearance)
        return Attached(self.joint, self.points, gap)


@dataclass
class Rollout:
    """The generated frames (not the context), the last one the keyframe."""

    local: torch.Tensor
    """``(N, 55, 3, 3)``."""
    transl: torch.Tensor
    """``(N, 3)``."""
    chunks: int
    reached: bool
    avoided_frames: int


def _blend(
    local: torch.Tensor, transl: torch.Tensor, goal_local: torch.Tensor, goal_transl: torch.Tensor, w: torch.Tensor
):
    gl = goal_local[None].expand_as(local)
    out_l = geodesic(local, gl, w[:, None].expand(-1, local.shape[1]))
    out_t = transl * (1 - w[:, None]) + goal_transl[None] * w[:, None]
    return out_l, out_t


def rollout(
    runtime: InetRuntime,
    kind: str,
    kin: PoseKinematics,
    sets: F.VertexSets,
    context_local: torch.Tensor,
    context_transl: torch.Tensor,
    goal_local: torch.Tensor,
    goal_transl: torch.Tensor,
    side: str,
    betas: torch.Tensor,
    obstacles: PrimitiveSet,
    collision_ids: np.ndarray,
    options: MotionOptions,
    config: RolloutConfig | None = None,
    max_frames: int | None = None,
    carried: Carried | None = None,
) -> Rollout:
    """Frames from the end of the context to the goal keyframe (see the module docstring).

    Args:
        context_local, context_transl: ``(C, 55, 3, 3)`` / ``(C, 3)`` the frames before, oldest first (C >= 1).
        goal_local, goal_transl: ``(55, 3, 3)`` / ``(3,)`` the keyframe.
        side: the grasping hand.
        betas: ``(10,)`` the body shape.
        obstacles: eq. 5's primitives (the carried or grasped object excluded).
        max_frames: the most frames to generate before the closing blend (default ``config.max_s``).
        carried: the object a G:P rollout carries (eq. 5 keeps it clear; the last context frame grasps it).

    Raises:
        FavorError: ``motion-infeasible`` when the rollout diverges (see ``RolloutConfig.diverge_m``),
            ``model-failed`` when the model returns non-finite values.
    """
    cfg = config or RolloutConfig()
    fps = float(options.fps)
    dtype = kin.dtype
    L = context_local[-F.HISTORY :].to(dtype).clone()
    T = context_transl[-F.HISTORY :].to(dtype).clone()
    goal_local, goal_transl = goal_local.to(dtype), goal_transl.to(dtype)
    s = 1 if side == "right" else 0
    side_t = torch.tensor([1.0 if side == "right" else -1.0])
    betas = torch.as_tensor(betas, dtype=dtype).reshape(-1)
    with torch.no_grad():
        goal = F.pose_frames(kin, sets, goal_local[None], goal_transl[None])
        posed = F.pose_frames(kin, sets, L, T)
    root = kin.bind_joints[0].to(dtype)
    max_frames = max(F.HORIZON, int(cfg.max_s * fps) if max_frames is None else max_frames)
    start_d = float((posed.pelvis[-1] - goal.pelvis[0]).norm())
    avoid_options = replace(
        options,
        avoid_smooth=cfg.avoid_smooth,
        avoid_iters=options.avoid_iters if cfg.avoid_iters is None else cfg.avoid_iters,
    )
    object_gap = None
    if carried is not None and cfg.avoid and cfg.avoid_carried and len(obstacles):
        object_gap = _CarriedGap(kin, carried, F.WRISTS[side], L[-1], T[-1], obstacles, options)
    out_l: list[torch.Tensor] = []
    out_t: list[torch.Tensor] = []
    generated, chunks, avoided, reached = 0, 0, 0, False
    prev_d = float("inf")
    while generated < max_frames and not reached:
        n = posed.pelvis.shape[0]
        hist_idx = torch.arange(n - F.HISTORY, n).clamp(min=0)
        cur = posed.index(slice(n - 1, n))
        frame = F.Frame.at(cur)
        with torch.no_grad():
            x = F.encode(posed.index(hist_idx), posed.index(slice(max(n - 2, 0), max(n - 2, 0) + 1)), goal, side_t,
                         betas[None], frame, fps)  # fmt: skip
        y = runtime.predict(kind, x.numpy())
        if not np.isfinite(y).all():
            raise FavorError("model-failed", f"INET {kind} predicted non-finite changes", 500)
        with torch.no_grad():
            loc22, pel = F.decode(cur, torch.as_tensor(y), frame)
        new_l = L[-1:].repeat(F.HORIZON, 1, 1, 1)
        new_l[:, : F.BODY_JOINTS] = loc22[0]
        new_t = pel[0] - root
        if cfg.avoid and len(obstacles):
            zeros = torch.zeros(F.HORIZON, 15, 3, dtype=dtype)
            track = PoseTrack(new_l, new_t, zeros, zeros.clone(), betas)
            att = None if object_gap is None else object_gap.attached(kin, new_l, new_t)
            rep = avoid_obstacles(
                kin, track, np.arange(F.HORIZON), obstacles, collision_ids, {}, avoid_options, att, open_end=True
            )
            new_l = track.local
            avoided += rep.frames_optimized
        with torch.no_grad():
            new_p = F.pose_frames(kin, sets, new_l, new_t)
        if float((new_p.pelvis[-1] - goal.pelvis[0]).norm()) > start_d + cfg.diverge_m:
            raise FavorError(
                "motion-infeasible", f"the INET {kind} rollout diverged (chunk {chunks + 1})", 422,
                extra={"chunks": chunks + 1},
            )  # fmt: skip
        hand_d = (new_p.hands[:, s] - goal.hands[:, s]).norm(dim=-1).mean(dim=-1)
        pel_d = (new_p.pelvis - goal.pelvis).norm(dim=-1)
        ok = torch.nonzero((hand_d <= cfg.tolerance_m) & (pel_d <= cfg.pelvis_tolerance_m)).flatten()
        keep = F.HORIZON if len(ok) == 0 else int(ok[0]) + 1
        keep = min(keep, max_frames - generated)
        reached = len(ok) > 0 and int(ok[0]) + 1 <= keep
        end_d = float(hand_d[keep - 1])
        if not reached and end_d < cfg.stall_radius_m and prev_d - end_d < cfg.stall_m:
            reached = True
        prev_d = end_d
        new_l, new_t, new_p = new_l[:keep], new_t[:keep], new_p.index(slice(0, keep))
        out_l.append(new_l)
        out_t.append(new_t)
        generated += keep
        chunks += 1
        L = torch.cat([L, new_l])[-F.HISTORY :]
        T = torch.cat([T, new_t])[-F.HISTORY :]
        posed = F.Posed(*(torch.cat([getattr(posed, f), getattr(new_p, f)])[-F.HISTORY :] for f in F._POSED_FIELDS))
    local = torch.cat(out_l)
    transl = torch.cat(out_t)
    if reached:
        b = min(cfg.blend_frames, len(local))
        w = torch.as_tensor(minimum_jerk(np.arange(1, b + 1) / b), dtype=dtype)
        local[-b:], transl[-b:] = _blend(local[-b:], transl[-b:], goal_local, goal_transl, w)
    else:
        hand_left = float((posed.hands[-1, s] - goal.hands[0, s]).norm(dim=-1).mean())
        b = max(cfg.blend_frames, math.ceil(hand_left / cfg.blend_speed_m_s * fps))
        w = torch.as_tensor(minimum_jerk(np.arange(1, b + 1) / b), dtype=dtype)
        bl, bt = _blend(local[-1:].expand(b, -1, -1, -1), transl[-1:].expand(b, -1), goal_local, goal_transl, w)
        local, transl = torch.cat([local, bl]), torch.cat([transl, bt])
    local[-1], transl[-1] = goal_local, goal_transl
    return Rollout(local, transl, chunks, reached, avoided)
