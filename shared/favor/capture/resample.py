"""Time resampling of fitted parameters, marker trajectories and object poses.

Rotations (axis-angle parameters, object rotation matrices) are interpolated by quaternion slerp
(:mod:`favor.geometry.rotations`), translations, shape and marker positions linearly; a marker
sample next to a missing one stays missing (NaN never becomes a made-up position).
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import torch

from favor.body.base import BodyParams
from favor.geometry import rotations

_ROTATION_FIELDS = (
    "global_orient",
    "body_pose",
    "left_hand_pose",
    "right_hand_pose",
    "jaw_pose",
    "leye_pose",
    "reye_pose",
)


def frame_times(num_frames: int, rate_hz: float, out_hz: float) -> np.ndarray:
    """``(T_out,)`` positions, in input frames, of the output frames covering the same duration.

    The first output frame is input frame 0 and the last one lies at or before the last input frame:
    ``T_out = floor((T - 1) * out_hz / rate_hz) + 1``.
    """
    if num_frames <= 0:
        return np.zeros(0)
    count = int(np.floor((num_frames - 1) * out_hz / rate_hz + 1e-9)) + 1
    return np.minimum(np.arange(count) * (rate_hz / out_hz), num_frames - 1)


def _brackets(times: np.ndarray, num_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lo = np.clip(np.floor(times).astype(np.int64), 0, max(num_frames - 1, 0))
    hi = np.minimum(lo + 1, num_frames - 1)
    return lo, hi, times - lo


def slerp_rotvecs(rotvecs: torch.Tensor, times: np.ndarray) -> torch.Tensor:
    """Sample ``(T, ..., 3)`` axis-angles at fractional frames ``times`` ``(N,)`` -> ``(N, ..., 3)``."""
    lo, hi, w = _brackets(np.asarray(times, dtype=np.float64), rotvecs.shape[0])
    q0 = rotations.rotvec_to_unitquat(rotvecs[lo])
    q1 = rotations.rotvec_to_unitquat(rotvecs[hi])
    rel = rotations.quat_product(rotations.quat_conjugation(q0), q1)
    rel = torch.where(rel[..., 3:4] < 0, -rel, rel)  # shortest arc (quaternions are xyzw)
    weight = torch.as_tensor(w, dtype=rotvecs.dtype).reshape(-1, *([1] * (rotvecs.ndim - 1)))
    step = rotations.rotvec_to_unitquat(rotations.unitquat_to_rotvec(rel) * weight)
    return rotations.unitquat_to_rotvec(rotations.quat_product(q0, step))


def lerp(values: np.ndarray | torch.Tensor, times: np.ndarray) -> np.ndarray | torch.Tensor:
    """Linear interpolation of ``(T, ...)`` values at fractional frames ``times`` (numpy or torch)."""
    lo, hi, w = _brackets(np.asarray(times, dtype=np.float64), values.shape[0])
    shape = (-1, *([1] * (values.ndim - 1)))
    if isinstance(values, torch.Tensor):
        wt = torch.as_tensor(w, dtype=values.dtype).reshape(shape)
        return values[lo] * (1 - wt) + values[hi] * wt
    wn = w.reshape(shape)
    return values[lo] * (1 - wn) + values[hi] * wn


def resample_params(params: BodyParams, times: np.ndarray) -> BodyParams:
    """``params`` (``T`` frames) sampled at fractional frames ``times``: slerp for rotations, lerp otherwise."""
    with torch.no_grad():
        out = {}
        for f in fields(params):
            value = getattr(params, f.name)
            out[f.name] = (
                slerp_rotvecs(value, times) if f.name in _ROTATION_FIELDS else torch.as_tensor(lerp(value, times))
            )
        return BodyParams(**out)


def resample_markers(positions: np.ndarray, times: np.ndarray) -> np.ndarray:
    """``(T, M, 3)`` marker positions at fractional frames ``times``; NaN where either neighbour is NaN."""
    return np.asarray(lerp(positions, times))


def resample_poses(poses: np.ndarray, times: np.ndarray) -> np.ndarray:
    """``(T, 4, 4)`` rigid transforms at fractional frames ``times`` (slerp rotation, lerp translation)."""
    T = torch.as_tensor(poses, dtype=torch.float64)
    rot = slerp_rotvecs(rotations.rotmat_to_rotvec(T[:, :3, :3]), times)
    out = np.tile(np.eye(4), (len(times), 1, 1))
    out[:, :3, :3] = rotations.rotvec_to_rotmat(rot).numpy()
    out[:, :3, 3] = np.asarray(lerp(poses[:, :3, 3], times))
    return out
