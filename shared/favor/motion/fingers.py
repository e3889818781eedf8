"""Finger opening limited by the scene: an opening hand must not sink into the table or a neighbour.

Around a grasp and a release the fingers blend between the grasp keyframe's curl and an open
hand.  Opening next to a lamp or a table top can drive finger tips centimetres into it, and the
obstacle avoidance of eq. 5 cannot help there (it leaves the hand where the grasp put it).  Per
frame the opening is scaled back, ``f = f_grasp + alpha (f_planned - f_grasp)``, to the largest
``alpha`` of a few levels whose hand vertices stay within ``margin`` of the obstacles (or no
deeper than the grasp pose itself is); ``alpha`` over time is then eroded and box-averaged with
the same radius, which smooths it without exceeding any frame's allowed value.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from favor.geometry import rotations
from favor.geometry.sdf import PrimitiveSet
from favor.motion.config import FingerLimit
from favor.motion.interpolate import PoseTrack
from favor.motion.kinematics import PoseKinematics


@dataclass(frozen=True)
class FingerReport:
    """What the limit did on one stretch of frames."""

    frames: int
    frames_limited: int
    depth_before_m: float
    depth_after_m: float


def limit_opening(
    kin: PoseKinematics,
    track: PoseTrack,
    frames: np.ndarray,
    side: str,
    grasp_fingers: torch.Tensor,
    obstacles: PrimitiveSet,
    hand_ids: np.ndarray,
    config: FingerLimit = FingerLimit(),
) -> FingerReport:
    """Scale back the finger opening of ``side`` in ``frames`` where it enters ``obstacles`` (edits ``track``).

    Args:
        frames: ``(F,)`` consecutive frame indices around one grasp or release.
        grasp_fingers: ``(15, 3)`` the grasp keyframe's fingers (offsets from the mean hand).
        hand_ids: vertices of that hand.
        config: the shares tried, the depth allowed, the smoothing (``MotionOptions.fingers``).
    """
    frames = np.asarray(frames, dtype=np.int64)
    if len(frames) == 0 or len(obstacles) == 0:
        return FingerReport(len(frames), 0, 0.0, 0.0)
    idx = torch.as_tensor(frames)
    hand = track.hand(side)
    planned = hand[idx].clone()  # (F, 15, 3)
    g = grasp_fingers.to(planned)[None]
    levels = torch.as_tensor(config.levels, dtype=planned.dtype)
    F, L = len(frames), len(config.levels)
    finger_slice = slice(25, 40) if side == "left" else slice(40, 55)
    mean = kin.hand_mean[:15] if side == "left" else kin.hand_mean[15:]

    def depth_of(rows: torch.Tensor, shares: torch.Tensor) -> torch.Tensor:
        """``(R, S)`` deepest hand vertex inside the obstacles, for ``shares`` ``(S,)`` of the opening."""
        r, k = len(rows), len(shares)
        cand = g[:, None] + shares[None, :, None, None] * (planned[rows] - g)[:, None]  # (R, S, 15, 3)
        local = track.local[idx[rows]][:, None].expand(r, k, 55, 3, 3).clone()
        local[:, :, finger_slice] = rotations.rotvec_to_rotmat(cand + mean.to(cand))
        transl = track.transl[idx[rows]][:, None].expand(r, k, 3)
        with torch.no_grad():
            verts = kin.vertices_local(local.reshape(r * k, 55, 3, 3), transl.reshape(r * k, 3), hand_ids)
            return (-obstacles(verts).min(dim=1).values).clamp(min=0.0).reshape(r, k)

    # the planned opening first: only the frames where it enters something try the other levels
    depth = torch.zeros(F, L, dtype=planned.dtype)
    depth[:, 0] = depth_of(torch.arange(F), levels[:1])[:, 0]
    deep = torch.nonzero(depth[:, 0] > config.margin_m).flatten()
    if len(deep):
        depth[deep, 1:] = depth_of(deep, levels[1:])
    allowed = torch.maximum(depth[:, -1], torch.as_tensor(config.margin_m, dtype=depth.dtype))
    ok = depth <= allowed[:, None] + 1e-6  # the last level (the grasp curl) is always ok
    first_ok = ok.to(torch.int64).argmax(dim=1)
    alpha = levels[first_ok].double().numpy()
    alpha = _smooth_below(alpha, config.smooth_frames)
    limited = int((alpha < 1.0 - 1e-9).sum())
    if limited == 0:
        return FingerReport(F, 0, float(depth[:, 0].max()), float(depth[:, 0].max()))
    a = torch.as_tensor(alpha, dtype=planned.dtype)[:, None, None]
    hand[idx] = g + a * (planned - g)
    track.refresh_hands(kin.hand_mean)
    with torch.no_grad():
        after = kin.vertices_local(track.local[idx], track.transl[idx], hand_ids)
        depth_after = float((-obstacles(after).min()).clamp(min=0.0))
    return FingerReport(F, limited, float(depth[:, 0].max()), depth_after)


def _smooth_below(alpha: np.ndarray, radius: int) -> np.ndarray:
    """Erode then box-average with the same radius: smooth, and nowhere above the input."""
    n = len(alpha)
    pad = np.pad(alpha, radius, mode="edge")
    eroded = np.array([pad[i : i + 2 * radius + 1].min() for i in range(n)])
    pad = np.pad(eroded, radius, mode="edge")
    return np.array([pad[i : i + 2 * radius + 1].mean() for i in range(n)])
