"""Where every moved object is in every frame: at rest, carried (eq. 6), then exactly at its target."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from favor.geometry.sdf import PrimitiveSet
from favor.geometry.transforms import invert_T
from favor.motion.carry import CarryReport, object_frame_sdf, ramp_to, refine_binding
from favor.motion.config import MotionOptions
from favor.motion.interpolate import PoseTrack
from favor.motion.kinematics import PoseKinematics, transform_of_joint
from favor.motion.phases import Timeline
from favor.motion.steps import StepInfo, hand_side, object_points, wrist_joint
from favor.motion.trajectories import minimum_jerk
from favor.schemas.scene import SceneObject


def object_poses(
    tl: Timeline,
    steps: list[StepInfo],
    kin: PoseKinematics,
    track: PoseTrack,
    objects: dict[str, SceneObject],
    regions: Any,
    options: MotionOptions,
) -> tuple[dict[str, np.ndarray], list[CarryReport]]:
    """World pose per frame of every moved object: static, carried (eq. 6), then exactly at its target."""
    n = tl.num_frames
    out: dict[str, np.ndarray] = {}
    reports = []
    for info in steps:
        if info.object_id not in out:
            out[info.object_id] = np.repeat(info.T_start[None], n, axis=0)
        grasp, place = tl.span("grasp", info.index), tl.span("place", info.index)
        frames = np.arange(grasp.last, place.last + 1)  # the grasp frame to the release frame
        idx = torch.as_tensor(frames)
        with torch.no_grad():
            posed = kin.pose_rotmats(track.local[idx], track.transl[idx])
            T_wrist = transform_of_joint(posed, wrist_joint(info.side)).double()
            hand = kin.skin(posed, regions.hand(hand_side(info.side)).vertices[::6]).double()
        T_wo = invert_T(T_wrist[0].numpy()) @ info.T_start
        ramp_in = np.clip(np.arange(len(frames)) / max(1.0, 0.15 * options.fps), 0.0, 1.0)
        window = torch.as_tensor(np.minimum(ramp_in, ramp_in[::-1]))
        sdf = object_frame_sdf(objects[info.object_id])
        D, before, after, refined = refine_binding(
            T_wrist,
            hand,
            T_wo,
            sdf,
            window,
            options.carry_iters if options.carry_refine else 0,
            reg=options.carry_reg,
            cull_m=options.carry_cull_m,
        )
        poses = (T_wrist @ torch.as_tensor(T_wo) @ D).numpy()
        poses[0] = info.T_start
        place_frames = np.arange(place.first, place.last + 1) - frames[0]
        ramp = minimum_jerk(np.linspace(0.0, 1.0, len(place_frames) + 1)[1:])
        residual = float(np.linalg.norm(poses[-1][:3, 3] - info.T_target[:3, 3]))
        poses[place_frames] = ramp_to(poses[place_frames], info.T_target, ramp)
        samples = object_points(objects[info.object_id], 150)
        lift = np.arange(grasp.last, tl.span("lift", info.index).last + 1) - frames[0]
        poses[lift] = above_support(poses[lift], info.obstacles, samples, rest=0)
        poses[place_frames] = above_support(poses[place_frames], info.obstacles, samples, rest=-1)
        track_T = out[info.object_id]
        track_T[frames] = poses
        track_T[place.last :] = info.T_target
        reports.append(CarryReport(len(frames), refined, before, after, residual))
    return out, reports


def above_support(poses: np.ndarray, obstacles: PrimitiveSet, points_local: np.ndarray, rest: int) -> np.ndarray:
    """Raise ``(F, 4, 4)`` object poses so the object sinks no deeper into the obstacles than at rest.

    While it leaves or reaches its support the object follows the wrist, and the wrist may sit a
    few millimetres low where the arm gave way to an obstacle (eq. 5): a hand does not press an
    object into the table, so the object rises by the excess depth instead.  ``rest`` is the
    row resting on the support (the grasp frame, or the release frame); it is left as it is, and
    its own reading (a resting contact, or a mesh's primitive approximation) is the allowance.
    """
    if len(obstacles) == 0:
        return poses
    world = np.einsum("fij,kj->fki", poses[:, :3, :3], points_local) + poses[:, None, :3, 3]
    with torch.no_grad():
        depth = (-obstacles(torch.as_tensor(world, dtype=torch.float32)).min(dim=1).values).clamp(min=0.0)
    excess = (depth - depth[rest]).clamp(min=0.0).double().numpy()
    out = poses.copy()
    out[:, 2, 3] += excess
    return out
