"""Walking between standing spots: footsteps, a pelvis that follows them, legs solved onto them.

The avatar starts where the scene puts it (``scene.human``) but may have to grasp or place from
another spot, and a later step may stand elsewhere again.  Between two standing poses ``A`` and
``B`` (both on the floor, pelvis at a spot, facing a yaw) the feet step alternately:

- each foot takes ``n_f`` steps from its ankle pose in ``A`` to the one in ``B``, its footholds
  evenly spaced on that line (rotation slerped), a stride of at most ``2 * step_m``;
- a step lifts the foot by ``lift_m (1 - cos 2 pi tau) / 2`` over the swing (``tau`` in [0, 1])
  and moves it along the ground with minimum-jerk progress over the middle 60 % only, while it
  is at least a third of its lift clear of the floor; then both feet stand for ``double_support_s``;
  the other foot is planted throughout;
- the pelvis progress ``u(t)`` is the mean of both feet's progress, so the body moves over the
  feet, and the pelvis dips just enough that neither leg over-stretches;
- the legs are solved with the damped least-squares leg IK onto the ankle targets (position and
  rotation), a swinging knee started slightly flexed so it bends forwards; the toes keep their
  rest rotation, so a planted foot does not slide.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from favor.body import SMPLX_JOINT_NAMES
from favor.geometry import rotations
from favor.geometry.sdf import PrimitiveSet
from favor.motion.config import Gait, MotionOptions
from favor.motion.ik import leg_chain, solve_chain
from favor.motion.interpolate import PoseTrack
from favor.motion.kinematics import Posed, PoseKinematics, transform_of_joint
from favor.motion.phases import Timeline
from favor.motion.trajectories import minimum_jerk, slerp_rotmats

SIDES = ("right", "left")
"""The right foot steps first."""
ANKLE = {s: SMPLX_JOINT_NAMES.index(f"{s}_ankle") for s in SIDES}
HIP = {s: SMPLX_JOINT_NAMES.index(f"{s}_hip") for s in SIDES}
KNEE = {s: SMPLX_JOINT_NAMES.index(f"{s}_knee") for s in SIDES}
TOES = {s: SMPLX_JOINT_NAMES.index(f"{s}_foot") for s in SIDES}


@dataclass(frozen=True)
class WalkPlan:
    """Per frame of a walk: where both ankles are and how far the pelvis has come."""

    ankles: dict[str, np.ndarray]
    """Per side, ``(n, 4, 4)`` world ankle transforms (rotation of the joint's bind frame)."""
    progress: np.ndarray
    """``(n,)`` pelvis progress from ``A`` to ``B`` in [0, 1] (the last frame is 1)."""
    steps: int
    swing: dict[str, np.ndarray]
    """Per side, ``(n,)`` in [0, 1]: how far into its swing the foot is (0 while planted, 1 mid-swing)."""
    pelvis_offset: np.ndarray
    """``(n, 3)`` the pelvis's share of a detour (metres, added to the straight line)."""
    advance: dict[str, np.ndarray] = field(default_factory=dict)
    """Per side, ``(n,)`` in [0, 1]: how far along its line from ``A`` to ``B`` the foot is."""

    @property
    def lead(self) -> np.ndarray:
        """``(n,)`` in [0, 1]: how far the right foot is ahead of the left, in steps (it steps first, the left
        catches up): 0 with the feet together, 1 a full step ahead."""
        if not self.advance:
            return np.zeros(self.num_frames)
        return np.clip(self.steps * (self.advance["right"] - self.advance["left"]), 0.0, 1.0)

    @property
    def num_frames(self) -> int:
        return len(self.progress)


def needs_walk(T_a: np.ndarray, T_b: np.ndarray, gait: Gait) -> bool:
    """Whether two pelvis transforms stand at different spots (or face different ways)."""
    moved = float(np.linalg.norm(T_b[:2, 3] - T_a[:2, 3]))
    turned = float(rotations.rotmat_geodesic_distance(torch.as_tensor(T_a[:3, :3]), torch.as_tensor(T_b[:3, :3])))
    return moved > gait.min_move_m or turned > math.radians(3.0)


def plan_walk(
    ankles_a: dict[str, np.ndarray],
    ankles_b: dict[str, np.ndarray],
    fps: int,
    gait: Gait,
    detour: np.ndarray | None = None,
) -> WalkPlan:
    """Footsteps from the ankle poses of ``A`` to those of ``B`` (``(4, 4)`` per side), at ``fps``.

    ``detour`` ``(3,)``: the walk bows out by this much at its middle (``4 u (1 - u)`` of it at
    progress ``u``), footholds and pelvis alike, e.g. to keep the hips off a table edge.  A foot's
    offset follows its own progress, so it does not change while the foot is planted.
    """
    steps = 1  # both feet step as often (the foot with farther to go sets how often): even strides
    for side in SIDES:
        a, b = ankles_a[side], ankles_b[side]
        dist = float(np.linalg.norm(b[:2, 3] - a[:2, 3]))
        turn = float(rotations.rotmat_geodesic_distance(torch.as_tensor(a[:3, :3]), torch.as_tensor(b[:3, :3])))
        steps = max(steps, math.ceil(dist / (2.0 * gait.step_m) - 1e-9), math.ceil(turn / gait.turn_rad - 1e-9))
    swing = max(2, round(gait.swing_s * fps))
    rest = max(1, round(gait.double_support_s * fps))
    order = [side for _ in range(steps) for side in SIDES]
    n = len(order) * (swing + rest)
    done = dict.fromkeys(SIDES, 0)
    frac = {side: np.zeros(n) for side in SIDES}  # each foot's progress along its own line
    lift = {side: np.zeros(n) for side in SIDES}
    t = 0
    for side in order:
        other = "left" if side == "right" else "right"
        tau = np.arange(1, swing + 1) / swing
        # the foot rises first and travels only while it is clear of the floor (a third of its lift)
        s = minimum_jerk((tau - 0.2) / 0.6)
        k = done[side]
        frac[side][t : t + swing] = (k + s) / steps
        lift[side][t : t + swing] = gait.lift_m * 0.5 * (1.0 - np.cos(2.0 * np.pi * tau))
        frac[other][t : t + swing] = done[other] / steps
        done[side] += 1
        frac[side][t + swing : t + swing + rest] = done[side] / steps
        frac[other][t + swing : t + swing + rest] = done[other] / steps
        t += swing + rest
    ankles = {}
    for side in SIDES:
        a, b, f = ankles_a[side], ankles_b[side], frac[side]
        T = np.tile(np.eye(4), (n, 1, 1))
        T[:, :3, :3] = slerp_rotmats(a[:3, :3], b[:3, :3], f)
        T[:, :3, 3] = a[:3, 3] + (b[:3, 3] - a[:3, 3]) * f[:, None] + _bow(f, detour)
        T[:, 2, 3] += lift[side]
        ankles[side] = T
    progress = (frac["right"] + frac["left"]) / 2.0
    swing_share = {side: lift[side] / gait.lift_m for side in SIDES}
    pelvis = (_bow(frac["right"], detour) + _bow(frac["left"], detour)) / 2.0
    return WalkPlan(ankles, progress, steps, swing_share, pelvis, frac)


def _bow(progress: np.ndarray, detour: np.ndarray | None) -> np.ndarray:
    if detour is None:
        return np.zeros((len(progress), 3))
    return 4.0 * progress[:, None] * (1.0 - progress[:, None]) * np.asarray(detour, dtype=np.float64)[None]


def solve_legs(
    kin: PoseKinematics,
    track: PoseTrack,
    frames: np.ndarray,
    plan: WalkPlan,
    toes_local: torch.Tensor,
    knee_hint_rad: float,
    *,
    iters: int = 10,
    damping: float = 1e-4,
) -> None:
    """Put both ankles of ``frames`` on the plan's targets (edits ``track``).

    The pelvis first drops by however much the longer leg would otherwise have to over-stretch
    (a walking body is a little lower than a standing one).  Each leg is one hip-knee-ankle
    chain; a swinging leg starts from a knee flexed by up to ``knee_hint_rad`` (``Gait.knee_hint_rad``; with the
    swing, so nothing jumps as the foot leaves the floor), so the solution bends it forwards.

    Args:
        plan: the walk, one row per frame of ``frames``.
        toes_local: ``(55, 3, 3)`` local rotations whose toe joints the feet keep.
    """
    idx = torch.as_tensor(np.asarray(frames, dtype=np.int64))
    if len(idx) == 0:
        return
    local, transl = track.local[idx], track.transl[idx].clone()
    transl += torch.as_tensor(plan.pelvis_offset, dtype=transl.dtype)
    with torch.no_grad():
        posed = kin.pose_rotmats(local, transl)
        drop = torch.zeros(len(idx), dtype=transl.dtype)
        for side in SIDES:
            leg = (posed.positions[:, ANKLE[side]] - posed.positions[:, HIP[side]]).norm(dim=-1)  # as posed
            target = torch.as_tensor(plan.ankles[side][:, :3, 3], dtype=transl.dtype)
            need = (target - posed.positions[:, HIP[side]]).norm(dim=-1)
            # lowering the hip by dz shortens the need by about dz * (vertical share of the leg)
            vertical = ((posed.positions[:, HIP[side], 2] - target[:, 2]) / need).clamp(min=0.5)
            drop = torch.maximum(drop, (need - 0.995 * leg).clamp(min=0.0) / vertical)
        transl[:, 2] -= (drop - drop[0]).clamp(min=0.0)  # the walk starts (and ends) at standing height
    for side in SIDES:
        target = torch.as_tensor(plan.ankles[side], dtype=local.dtype)
        # a straight knee is a singular start: the least-squares step would shorten the leg by
        # swinging the hip out; a slight flexion, growing with the swing, makes it bend forwards
        bend = torch.zeros(len(idx), 3, dtype=local.dtype)
        bend[:, 0] = knee_hint_rad * torch.as_tensor(plan.swing[side], dtype=local.dtype)
        local[:, KNEE[side]] = local[:, KNEE[side]] @ rotations.rotvec_to_rotmat(bend)
        local = solve_chain(
            kin, local, transl, leg_chain(side), target[:, :3, 3], target[:, :3, :3], iters=iters, damping=damping,
            rot_scale=0.2,
        ).local  # fmt: skip
        local[:, TOES[side]] = toes_local[TOES[side]].to(local)
    track.local[idx] = local
    track.transl[idx] = transl


def clearance_detour(
    kin: PoseKinematics,
    track: PoseTrack,
    frames: np.ndarray,
    obstacles: PrimitiveSet,
    vertex_ids: np.ndarray,
    gait: Gait,
) -> np.ndarray | None:
    """The horizontal detour that keeps the walking body ``gait.detour_clearance_m`` off ``obstacles``, or None
    (none needed: no collision vertex deeper than ``gait.penetration_ok_m``).

    Measured on the straight walk (``track`` with its legs solved): the deepest collision vertex
    inside an obstacle sets the size, the obstacle's outward normal there the direction.
    """
    if len(obstacles) == 0 or len(frames) == 0:
        return None
    idx = torch.as_tensor(np.asarray(frames, dtype=np.int64))
    with torch.no_grad():
        verts = kin.vertices_local(track.local[idx], track.transl[idx], vertex_ids).reshape(-1, 3)
        d = obstacles(verts)
    worst = int(torch.argmin(d))
    depth = -float(d[worst])
    if depth <= gait.penetration_ok_m:
        return None
    p = verts[worst].detach().clone().requires_grad_(True)
    obstacles(p[None]).sum().backward()
    assert p.grad is not None
    out = p.grad.double().numpy().copy()
    out[2] = 0.0
    norm = float(np.linalg.norm(out))
    if norm < 1e-6:
        return None
    return out / norm * (depth + gait.detour_clearance_m)


@dataclass(frozen=True)
class Walk:
    """A walk phase of the timeline: its frames, its footsteps, the key it starts from."""

    frames: np.ndarray
    plan: WalkPlan
    key_from: int
    start: dict[str, np.ndarray]
    end: dict[str, np.ndarray]
    """Ankle transforms per side at the walk's two ends."""
    obstacles: PrimitiveSet


def add_walk(
    tl: Timeline,
    step: int,
    key_a: int,
    key_b: int,
    key_posed: Posed,
    side: str,
    fingers: np.ndarray,
    obstacles: PrimitiveSet,
    options: MotionOptions,
) -> Walk:
    """Append a walk from key ``key_a``'s spot to ``key_b``'s (:mod:`favor.motion.walk`)."""
    ankles = {s: transform_of_joint(key_posed, ANKLE[s]).double().numpy() for s in SIDES}
    start, end = {s: ankles[s][key_a] for s in SIDES}, {s: ankles[s][key_b] for s in SIDES}
    plan = plan_walk(start, end, options.fps, options.gait)
    n = plan.num_frames
    span = tl.add(
        "walk", step, key_a, key_b, plan.progress, fingers=np.repeat(fingers[None], n, axis=0), side=side, pinned=False
    )
    return Walk(np.arange(span.first, span.last + 1), plan, key_a, start, end, obstacles)
