"""Carrying while walking: a step grasped from one standing spot and placed from another.

When no single spot reaches both the object and its target, the keyframes grasp from one spot and
place from another (:func:`favor.keyframes.solve.carry_spots`): the place keyframe stands elsewhere.
The synthesizer then adds a rest key standing at the place spot (:func:`place_stands`, read from the
place keyframe's feet, so the document's layout stays three keys a step), and the step becomes
reach -> approach -> grasp -> lift -> **stow** (the object brought in to a hold in front of the body,
on the grasping side) -> **walk** (the route from the grasp spot to the place spot, the object held
fixed in the body's heading frame: the wrist follows the pelvis, eq. 6 binds the object to the hand
as in every carried frame) -> carry (from the hold to above the target) -> place -> release ->
retreat -> return, the feet pinned on the place spot after the walk.

The hold (:func:`hold_pose`, :class:`favor.motion.config.Hold`): the object's centre ``ahead_m`` ahead of
the pelvis and ``side_m`` out to the grasping side, upright as it was grasped, its bottom at least as high
as it was lifted over its support and over the target's, and raised in 5 cm steps (up to ``top_m``) until
the object and the hand stay ``clear_m`` off everything along the route (sampled every ``route_sample_m``).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyModel, BodyParams, facing_yaw, standing_at
from favor.geometry.sdf import PrimitiveSet
from favor.motion.config import Gait, Hold
from favor.motion.kinematics import PoseKinematics

ANKLES = (SMPLX_JOINT_NAMES.index("left_ankle"), SMPLX_JOINT_NAMES.index("right_ankle"))


def heading(xy: np.ndarray, yaw: float) -> np.ndarray:
    """``(4, 4)`` floor frame at ``xy`` (z = 0) turned by ``yaw`` about the vertical."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = xy
    return T


def key_headings(kin: PoseKinematics, keys: BodyParams) -> np.ndarray:
    """``(K, 4, 4)`` heading frame of every key: the pelvis's floor point, facing its yaw."""
    with torch.no_grad():
        joints = kin.pose(keys).positions
    yaws = facing_yaw(joints).double().numpy()
    xy = joints[:, 0, :2].double().numpy()
    return np.stack([heading(p, float(y)) for p, y in zip(xy, yaws, strict=True)])


def interpolate_heading(H_a: np.ndarray, H_b: np.ndarray, s: float) -> np.ndarray:
    """The heading frame ``s`` of the way from ``H_a`` to ``H_b`` (position lerped, yaw the short way)."""
    ya, yb = math.atan2(H_a[1, 0], H_a[0, 0]), math.atan2(H_b[1, 0], H_b[0, 0])
    turn = math.remainder(yb - ya, math.tau)
    return heading(H_a[:2, 3] + (H_b[:2, 3] - H_a[:2, 3]) * s, ya + turn * s)


def route_headings(headings: list[np.ndarray], sample_m: float) -> np.ndarray:
    """``(K, 4, 4)`` heading frames every ``sample_m`` (metres) along the polyline of ``headings``."""
    out = [headings[0]]
    for a, b in itertools.pairwise(headings):
        n = max(1, math.ceil(float(np.linalg.norm(b[:2, 3] - a[:2, 3])) / sample_m))
        out += [interpolate_heading(a, b, k / n) for k in range(1, n + 1)]
    return np.stack(out)


def _feet_frame(joints: torch.Tensor) -> tuple[np.ndarray, float]:
    """The feet's floor midpoint and facing (from the left-right ankle line) of one key's ``(55, 3)`` joints."""
    left, right = (joints[j, :2].double().numpy() for j in ANKLES)
    across = left - right
    return (left + right) / 2, math.atan2(-across[0], across[1])


def place_stands(
    model: BodyModel, kin: PoseKinematics, keys: BodyParams, starts: list[int], places: list[int], gait: Gait
) -> tuple[BodyParams, dict[int, int]]:
    """``keys`` plus a rest key standing where each place keyframe's feet stand, for the places the avatar
    walks to from its start key (the step carries its object there).

    The rest key is the step's start key moved on the floor as its feet moved: the start key's pelvis
    offset from its feet and its facing carried over to the place keyframe's feet.  Returns the keys and,
    per place key that stands elsewhere, the index of its rest key.
    """
    with torch.no_grad():
        joints = kin.pose(keys).positions
    yaws = facing_yaw(joints).double().numpy()
    extra: list[BodyParams] = []
    out: dict[int, int] = {}
    for a, p in zip(starts, places, strict=True):
        mid_a, yaw_a = _feet_frame(joints[a])
        mid_p, yaw_p = _feet_frame(joints[p])
        turn = math.remainder(yaw_p - yaw_a, math.tau)
        if float(np.linalg.norm(mid_p - mid_a)) <= max(gait.min_move_m, 0.1) and abs(turn) <= math.radians(10.0):
            continue  # placed where it was grasped (the keyframes' feet shift a few millimetres)
        offset = joints[a, 0, :2].double().numpy() - mid_a
        c, s = math.cos(turn), math.sin(turn)
        pelvis = mid_p + np.array([[c, -s], [s, c]]) @ offset
        extra.append(
            standing_at(model, keys.betas[a], float(pelvis[0]), float(pelvis[1]), float(yaws[a]) + turn, keys.index(a))
        )
        out[p] = keys.batch_size + len(extra) - 1
    return (BodyParams.cat([keys, *extra]) if extra else keys), out


def hold_pose(
    T_grasped: np.ndarray,
    lowest: float,
    H: np.ndarray,
    side: str,
    points_local: np.ndarray,
    T_object_wrist: np.ndarray,
    hand_local: np.ndarray,
    route: np.ndarray,
    obstacles: PrimitiveSet,
    config: Hold,
) -> np.ndarray:
    """The object's world pose held in front of the body in heading frame ``H`` (see the module docstring).

    Args:
        T_grasped: the object's pose as grasped (its rotation is kept).
        lowest: the lowest height its bottom may have (metres, as lifted over its support and the target's).
        side: the grasping hand.
        points_local: ``(N, 3)`` the object's surface samples, own frame.
        T_object_wrist: the wrist in the object's frame (the grasp binding).
        hand_local: ``(M, 3)`` hand points, wrist frame.
        route: ``(K, 4, 4)`` heading frames along the walk; the hold moves rigidly with them.
        obstacles: what the object and hand keep ``config.clear_m`` off.
        config: where the hold goes (:class:`~favor.motion.config.Hold`).
    """
    R = T_grasped[:3, :3]
    pts = points_local @ R.T
    centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
    bottom = float(pts[:, 2].min())
    hand_obj = (T_object_wrist[:3, :3] @ hand_local.T).T + T_object_wrist[:3, 3]
    moving = np.concatenate([points_local, hand_obj])
    sign = 1.0 if side == "right" else -1.0
    forward, right = H[:3, 0], -H[:3, 1]
    ahead = H[:3, 3] + config.ahead_m * forward + sign * config.side_m * right
    z0 = max(config.centre_m, lowest - bottom + centre[2])
    inv_H = np.linalg.inv(H)
    best, best_gap = None, -np.inf
    for z in np.arange(z0, max(z0, config.top_m) + 1e-9, 0.05):
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = np.array([ahead[0], ahead[1], z]) - centre
        if len(obstacles) == 0:
            return T
        poses = route @ inv_H @ T
        world = np.einsum("kij,nj->kni", poses[:, :3, :3], moving) + poses[:, None, :3, 3]
        with torch.no_grad():
            gap = float(obstacles(torch.as_tensor(world.reshape(-1, 3), dtype=torch.float32)).min())
        if gap >= config.clear_m:
            return T
        if gap > best_gap:
            best, best_gap = T, gap
    assert best is not None
    return best
