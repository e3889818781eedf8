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

    P = len(obstacles)

    def depth_of(rows: torch.Tensor, shares: torch.Tensor) -> torch.Tensor:
        """``(R, S, P)`` deepest hand vertex inside each obstacle primitive, for ``shares`` ``(S,)`` of the opening
        (or ``(R, S)``: each row its own)."""
        r, k = len(rows), shares.shape[-1]
        per_row = shares if shares.ndim == 2 else shares[None].expand(r, k)
        cand = g[:, None] + per_row[:, :, None, None] * (planned[rows] - g)[:, None]  # (R, S, 15, 3)
        local = track.local[idx[rows]][:, None].expand(r, k, 55, 3, 3).clone()
        local[:, :, finger_slice] = rotations.rotvec_to_rotmat(cand + mean.to(cand))
        transl = track.transl[idx[rows]][:, None].expand(r, k, 3)
        with torch.no_grad():
            verts = kin.vertices_local(local.reshape(r * k, 55, 3, 3), transl.reshape(r * k, 3), hand_ids)
            per = obstacles.per_primitive(verts)  # (R * S, N, P)
            return (-per.min(dim=1).values).clamp(min=0.0).reshape(r, k, P).to(planned.dtype)

    # the planned opening first: only the frames where it enters something try the other levels.  Each
    # primitive allows what the grasp curl itself reaches into it (or the margin): fingers wrapped 17 mm into
    # a pen's box do not license an opening 17 mm into the table under it (g2-069)
    depth = torch.zeros(F, L, P, dtype=planned.dtype)
    depth[:, 0] = depth_of(torch.arange(F), levels[:1])[:, 0]
    deep = torch.nonzero(depth[:, 0].amax(dim=1) > config.margin_m).flatten()
    if len(deep):
        # the frames beside the deep ones too: the smoothing lowers them, and a lower share can be deeper
        near = np.flatnonzero(
            np.abs(np.arange(F)[:, None] - deep.numpy()[None]).min(axis=1) <= 2 * config.smooth_frames
        )
        rows = torch.as_tensor(near)
        depth[rows, 1:] = depth_of(rows, levels[1:])
    allowed = torch.maximum(depth[:, -1], torch.as_tensor(config.margin_m, dtype=depth.dtype))  # (F, P)
    ok = (depth <= allowed[:, None] + 1e-6).all(dim=2)  # the last level (the grasp curl) is always ok
    # a frame's share is the largest level from which every smaller level down to the curl is ok too, so
    # whatever the smoothing lowers it to stays ok (at the levels; a finer share is checked below)
    tail_ok = torch.flip(torch.cumprod(torch.flip(ok.to(torch.int64), dims=[1]), dim=1), dims=[1]).bool()
    first_ok = tail_ok.to(torch.int64).argmax(dim=1)
    depth = depth.amax(dim=2)
    alpha = levels[first_ok].double().numpy()
    alpha = _smooth_below(alpha, config.smooth_frames)
    # the smoothing puts shares between the levels (and lowers frames whose planned opening was clear): the
    # fingers sweep through a table as they close, so a share between two clear ones can be inside it.  Every
    # lowered frame is checked at its own share and stepped down to the next level until it keeps the allowance
    # (the grasp curl, share 0, always does).
    order = torch.sort(levels, descending=True).values.double().numpy()
    for _ in range(len(order)):
        lowered = np.flatnonzero(alpha < 1.0 - 1e-9)
        if len(lowered) == 0:
            break
        at = depth_of(torch.as_tensor(lowered), torch.as_tensor(alpha[lowered], dtype=planned.dtype)[:, None])[:, 0]
        bad = lowered[(at > allowed[torch.as_tensor(lowered)] + 1e-6).any(dim=1).numpy()]
        if len(bad) == 0:
            break
        alpha[bad] = [float(order[order < a - 1e-9].max()) if (order < a - 1e-9).any() else 0.0 for a in alpha[bad]]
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
