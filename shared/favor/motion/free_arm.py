"""The free (non-grasping) arm: planned around obstacles instead of only pushed out of them.

Between two keyframes the free arm follows the joint interpolation of the whole body.  When the
trunk bends towards a high target, the arm hanging from it sweeps through whatever is in front
(a sideboard under a wall shelf), and eq. 5 alone then has to shove the hand out within a few
frames -- a fingertip faster than 3 m/s.  So, phase by phase, wherever the free hand comes closer
than ``MotionOptions.free_arm_trigger_m`` to an obstacle, its wrist gets a path of its own: from where it is at the
phase's start to where it is at its end, a straight line bent over and around the obstacles by
the same clearance search as the grasping hand (:func:`favor.motion.trajectories.clearance_path`),
travelled with a minimum-jerk profile, the wrist keeping the orientation the interpolation gives
it.  The collar, shoulder, elbow and wrist of that side follow it by IK (the spine stays: it
carries the grasping arm), branch flips are eased, and the new phase is kept only where it is
clearer of the obstacles than the old one.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from favor.body import SMPLX_JOINT_NAMES, facing_yaw
from favor.geometry import rotations
from favor.geometry.sdf import PrimitiveSet
from favor.motion.config import MotionOptions
from favor.motion.ik import Chain, ease_branch_flips, solve_chain
from favor.motion.interpolate import PoseTrack
from favor.motion.kinematics import PoseKinematics, transform_of_joint
from favor.motion.phases import PhaseSpan, Timeline
from favor.motion.steps import StepInfo, hand_side, towards_body
from favor.motion.trajectories import clearance_path, detour_positions, minimum_jerk, phase_taus

J = SMPLX_JOINT_NAMES.index
FINGERS = ("index", "middle", "pinky", "ring", "thumb")


def _leash(kin: PoseKinematics, before: torch.Tensor, after: torch.Tensor, transl: torch.Tensor, joint: int) -> float:
    """The largest change of a joint's offset from the pelvis (pelvis frame, metres) between two tracks."""
    with torch.no_grad():
        a, b = kin.pose_rotmats(before, transl), kin.pose_rotmats(after, transl)
        offset_a = torch.einsum("fji,fj->fi", a.rotations[:, 0], a.positions[:, joint] - a.positions[:, 0])
        offset_b = torch.einsum("fji,fj->fi", b.rotations[:, 0], b.positions[:, joint] - b.positions[:, 0])
    return float((offset_b - offset_a).norm(dim=-1).max())


def free_arm_chain(side: str) -> Chain:
    """Collar, shoulder, elbow and wrist of one side (no spine: the other arm hangs from it)."""
    names = (f"{side}_collar", f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist")
    return Chain(tuple(J(n) for n in names), (0.3, 1.0, 1.0, 0.6), J(f"{side}_wrist"))


def _arm_joints(side: str) -> list[int]:
    """Elbow, wrist and the finger joints of one side."""
    fingers = [n for n in SMPLX_JOINT_NAMES if n.startswith(f"{side}_") and n[len(side) + 1 :].rstrip("123") in FINGERS]
    return [J(f"{side}_elbow"), J(f"{side}_wrist"), *(J(n) for n in fingers)]


def other_side(side: str) -> str:
    return "left" if side == "right" else "right"


@dataclass(frozen=True)
class FreeArmReport:
    """What the planning did to one phase: its clearance before and after, metres."""

    phase: str
    step: int
    side: str
    gap_before: float
    gap_after: float
    kept: bool


def _gaps(
    kin: PoseKinematics, local: torch.Tensor, transl: torch.Tensor, ids: np.ndarray, sdf: PrimitiveSet
) -> np.ndarray:
    """``(F,)`` per frame, the smallest SDF value of the vertices ``ids``."""
    with torch.no_grad():
        v = kin.vertices_local(local, transl, ids)
        return sdf(v.float()).min(dim=1).values.double().numpy()


def plan_free_arm(
    kin: PoseKinematics,
    track: PoseTrack,
    phases: Sequence[PhaseSpan],
    grasping_side: Callable[[PhaseSpan], str],
    obstacles: Callable[[PhaseSpan], PrimitiveSet],
    hand_ids: Callable[[str], np.ndarray],
    arm_ids: Callable[[str], np.ndarray],
    options: MotionOptions,
) -> list[FreeArmReport]:
    """Re-plan the free wrist of every phase that brings the free hand near an obstacle (edits ``track``).

    Args:
        phases: the timeline's phases (frames ``first .. last``; a phase starts where the
            previous one ended).
        grasping_side: the side whose hand grasps in a phase (the other one is free).
        obstacles: what the free hand must keep away from in a phase.
        hand_ids: per side, hand vertices that move rigidly with the wrist (the path search).
        arm_ids: per side, forearm and hand vertices (whether the new phase is clearer).
    """
    reports: list[FreeArmReport] = []
    trigger = options.free_arm_trigger_m
    with torch.no_grad():
        joints = kin.pose_rotmats(track.local, track.transl).positions  # (T, 55, 3)
    for ph in phases:
        sdf = obstacles(ph)
        if len(sdf) == 0:
            continue
        side = other_side(grasping_side(ph))
        rows = torch.arange(max(ph.first - 1, 0), ph.last + 1)
        with torch.no_grad():  # no forearm or hand vertex can be near if none of its joints is
            coarse = sdf(joints[rows][:, _arm_joints(side)].float())
        if float(coarse.min()) >= trigger + options.free_arm_coarse_m:
            continue
        local, transl = track.local[rows], track.transl[rows]
        check = arm_ids(side)
        before = _gaps(kin, local, transl, check, sdf)
        if float(before.min()) >= trigger or len(rows) < 3:
            continue
        chain = free_arm_chain(side)
        with torch.no_grad():
            posed = kin.pose_rotmats(local, transl)
            T = transform_of_joint(posed, chain.effector).double().numpy()
            hands = kin.skin(posed, hand_ids(side))[0].double().numpy()
        hand_local = (hands - T[0, :3, 3]) @ T[0, :3, :3]
        body_xy = posed.positions[len(rows) // 2, 0, :2].double().numpy()
        a, b = T[0, :3, 3], T[-1, :3, 3]
        detour = clearance_path(
            sdf, T[0], T[-1], hand_local, options.clearance_m, options.max_arc_m,
            back=towards_body(body_xy, a, b), body_xy=body_xy,
            max_offset=options.max_swerve_m, search_margin_m=options.clearance_search_m,
        )  # fmt: skip
        s = np.concatenate([[0.0], minimum_jerk(phase_taus(len(rows) - 1))])
        target = torch.as_tensor(detour_positions(a, b, s, detour), dtype=local.dtype)
        active = torch.ones(len(rows), dtype=torch.bool)
        active[0] = active[-1] = False  # the ends stay where the neighbouring phases put them
        solved = solve_chain(
            kin, local, transl, chain, target, torch.as_tensor(T[:, :3, :3], dtype=local.dtype),
            iters=options.ik_iters, damping=options.ik_damping_m2, active=active,
        )  # fmt: skip
        eased, _ = ease_branch_flips(solved.local, chain, active, options)
        after = _gaps(kin, eased, transl, check, sdf)
        kept = float(after.min()) > float(before.min())
        if kept and ph.name == "walk":  # the body walks (and turns) under the arm: the wrist keeps with it
            kept = _leash(kin, local, eased, transl, chain.effector) <= options.free_arm_leash_m
        if kept:
            track.local[rows] = eased
        reports.append(FreeArmReport(ph.name, ph.step, side, float(before.min()), float(after.min()), kept))
    return reports


def swing_arms(
    kin: PoseKinematics,
    track: PoseTrack,
    frames: np.ndarray,
    lead: np.ndarray,
    sides: Sequence[str],
    amplitude: float,
    obstacles: PrimitiveSet | None = None,
    clearance: float = 0.02,
) -> dict[str, float]:
    """Counter-swing the hanging arms of ``sides`` over the walk ``frames`` (edits ``track``); returns per side
    the share of ``amplitude`` it swings by.

    ``lead`` ``(n,)`` in [0, 1] is how far the right foot is ahead of the left
    (:attr:`favor.motion.walk.WalkPlan.lead`): the right arm turns back by ``amplitude x lead`` and the left
    one forward by as much, about the body's left-right axis at the shoulder (the arm keeps its hang
    otherwise: collar, elbow and wrist as they were).  Zero with the feet together, so a walk starts and
    ends in the pose its keys give.  Near ``obstacles`` (a walk along a table's edge) each arm swings by the
    largest of the full, half and a quarter amplitude that keeps its forearm and hand ``clearance`` off them,
    and not at all when even a quarter comes closer or the hanging arm already comes that close somewhere on
    the walk (that arm is left to the free-arm planning and eq. 5: a swing there had them push it 1 cm into
    a table's edge); the arm on the side away from the table still swings.
    """
    out = dict.fromkeys(sides, 0.0)
    if amplitude == 0.0 or len(frames) == 0 or not sides:
        return out
    idx = torch.as_tensor(np.asarray(frames, dtype=np.int64))
    transl = track.transl[idx]
    with torch.no_grad():
        posed = kin.pose_rotmats(track.local[idx], transl)
        yaw = facing_yaw(posed.positions)
        right = torch.stack([torch.sin(yaw), -torch.cos(yaw), torch.zeros_like(yaw)], dim=-1)  # the body's right
    sdf = obstacles if obstacles is not None and len(obstacles) > 0 else None
    swinging = np.asarray(lead) > 1e-3
    for side in sides:
        local0 = track.local[idx].clone()
        ids = arm_vertex_ids(kin, side)
        if sdf is not None and float(_gaps(kin, local0, transl, ids, sdf).min()) < clearance:
            continue
        sign = -1.0 if side == "right" else 1.0  # positive turns about the right axis swing the hand forward
        collar = posed.rotations[:, J(f"{side}_collar")]
        shoulder = J(f"{side}_shoulder")
        for share in (1.0, 0.5, 0.25):
            local = local0.clone()
            with torch.no_grad():
                angle = sign * share * amplitude * torch.as_tensor(lead, dtype=posed.rotations.dtype)
                turn = rotations.rotvec_to_rotmat(right * angle[:, None])
                local[:, shoulder] = collar.transpose(1, 2) @ turn @ collar @ local0[:, shoulder]
            if sdf is not None and bool(np.any(_gaps(kin, local, transl, ids, sdf)[swinging] < clearance)):
                continue  # the swinging arm comes closer to an obstacle than the clearance
            track.local[idx] = local
            out[side] = share
            break
    return out


def arm_vertex_ids(kin: PoseKinematics, side: str) -> np.ndarray:
    """The collision vertices of one side's forearm and a quarter of its hand's vertices."""
    regions = kin.model.regions
    collision = np.asarray(regions.collision_vertices)
    dominant = kin.skin_joints[torch.as_tensor(collision), 0].numpy()
    forearm = np.isin(dominant, [J(f"{side}_elbow"), J(f"{side}_wrist")])
    return np.unique(np.concatenate([collision[forearm], regions.hand(hand_side(side)).vertices[::4]]))


def plan_free_arms(
    kin: PoseKinematics,
    track: PoseTrack,
    tl: Timeline,
    steps: list[StepInfo],
    around: dict[int, tuple[PrimitiveSet, PrimitiveSet]],
    options: MotionOptions,
) -> list[FreeArmReport]:
    """:func:`plan_free_arm` over the timeline: the object is an obstacle where it rests, not while carried."""
    regions = kin.model.regions
    sides = tl.side

    def obstacles(ph: PhaseSpan) -> PrimitiveSet:
        reach, back = around[ph.step]
        if ph.first <= tl.span("grasp", ph.step).last:
            return reach
        if ph.first <= tl.span("release", ph.step).last:
            return steps[ph.step].obstacles
        return back

    arm_ids = {s: arm_vertex_ids(kin, s) for s in ("left", "right")}
    return plan_free_arm(
        kin, track, tl.phases, lambda ph: sides[ph.first], obstacles,
        lambda s: regions.hand(hand_side(s)).vertices[::8], arm_ids.__getitem__, options,
    )  # fmt: skip
