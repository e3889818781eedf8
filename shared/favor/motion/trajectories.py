"""Timing and paths: minimum-jerk profiles, durations from distance, clearance arcs over obstacles.

A wrist (or carried-object) path between two poses is a straight line lifted by a vertical
arc, ``p(s) = a + (b - a) s + h 4 s (1 - s) z``, travelled with the minimum-jerk profile
``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` (Flash & Hogan 1985), zero velocity and acceleration
at both ends.  The arc height ``h`` is the smallest that keeps the moving points (hand and,
while carrying, object surface samples rigidly attached to the wrist) ``clearance`` away from
the obstacles' SDF.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import roma
import torch

from favor.motion.config import Timing

SdfFn = Callable[[torch.Tensor], torch.Tensor]
UP = np.array([0.0, 0.0, 1.0])


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress ``s`` in [0, 1] for normalized time ``tau`` in [0, 1]."""
    t = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)
    return t**3 * (10.0 - 15.0 * t + 6.0 * t * t)


def phase_taus(num_frames: int) -> np.ndarray:
    """Normalized times ``(1/n, 2/n, ..., 1)`` of a phase's frames (its start is the previous phase's end)."""
    return np.arange(1, num_frames + 1, dtype=np.float64) / num_frames


def frames_for(seconds: float, fps: int) -> int:
    """Frames of a phase lasting ``seconds`` at ``fps`` (at least 2, so every phase moves smoothly)."""
    return max(2, round(seconds * fps))


def move_seconds(distance_m: float, timing: Timing, carrying: bool = False) -> float:
    """Duration of a reach or carry over ``distance_m`` metres (a Fitts-like affine law)."""
    speed = timing.carry_speed_m_s if carrying else timing.hand_speed_m_s
    return max(timing.min_move_s, timing.base_s + distance_m / speed)


def arc_positions(a: np.ndarray, b: np.ndarray, s: np.ndarray, height: float) -> np.ndarray:
    """``(N, 3)`` points of the arc path from ``a`` to ``b`` at progress ``s`` ``(N,)``, peak ``height`` metres."""
    s = np.asarray(s, dtype=np.float64)[:, None]
    return a + (b - a) * s + height * 4.0 * s * (1.0 - s) * UP


def slerp_rotmats(Ra: np.ndarray, Rb: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotations from ``Ra`` to ``Rb`` (``(3, 3)`` each) at progress ``s`` ``(N,)``."""
    R0 = torch.as_tensor(Ra, dtype=torch.float64)[None]
    R1 = torch.as_tensor(Rb, dtype=torch.float64)[None]
    out = roma.rotmat_slerp(R0, R1, torch.as_tensor(np.asarray(s, dtype=np.float64)))
    return out[:, 0].numpy()


def clearance_height(
    sdf: SdfFn | None,
    T_a: np.ndarray,
    T_b: np.ndarray,
    points_local: np.ndarray,
    clearance: float,
    max_height: float,
    samples: int = 24,
    skip_ends: float = 0.15,
) -> float:
    """Smallest arc height (metres, multiples of 2 cm) keeping rigid points ``clearance`` off the obstacles.

    Args:
        sdf: obstacle SDF (positive outside); None means no obstacles.
        T_a, T_b: ``(4, 4)`` start and end poses of the moving frame (the wrist).
        points_local: ``(K, 3)`` points attached to that frame (hand vertices, object samples).
        clearance: wanted gap, metres.
        max_height: the arc never goes higher, metres.
        samples: path samples checked.
        skip_ends: the first and last share of the path are not checked: they start and end at
            poses that touch things on purpose (a grasp, a placement).
    """
    if sdf is None or len(points_local) == 0:
        return 0.0
    s = np.linspace(skip_ends, 1.0 - skip_ends, samples)
    Rs = slerp_rotmats(T_a[:3, :3], T_b[:3, :3], s)
    local = torch.as_tensor(points_local, dtype=torch.float64)
    # the gap the path has at its ends is all one may ask for near them
    end_gap = min(
        _gap(sdf, T_a[:3, :3][None], T_a[:3, 3][None], local), _gap(sdf, T_b[:3, :3][None], T_b[:3, 3][None], local)
    )
    want = min(clearance, max(end_gap, 0.0) + 0.01) if end_gap < clearance else clearance
    height = 0.0
    while height <= max_height + 1e-9:
        pos = arc_positions(T_a[:3, 3], T_b[:3, 3], s, height)
        if _gap(sdf, Rs, pos, local) >= want:
            return height
        height += 0.02
    return max_height


def _gap(sdf: SdfFn, Rs: np.ndarray, pos: np.ndarray, local: torch.Tensor) -> float:
    R = torch.as_tensor(Rs, dtype=torch.float64)
    p = torch.as_tensor(pos, dtype=torch.float64)
    world = torch.einsum("nij,kj->nki", R, local) + p[:, None]
    with torch.no_grad():
        return float(sdf(world.float()).min())


def peak_speed(distance_m: float, seconds: float) -> float:
    """Peak speed of a minimum-jerk move, m/s (``1.875 d / T``)."""
    return 1.875 * distance_m / seconds if seconds > 0 else math.inf
