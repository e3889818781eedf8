"""Resampling of fitted parameters, markers and object poses (slerp / lerp)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import roma
import torch

from favor.body import BodyParams
from favor.capture.resample import frame_times, resample_markers, resample_params, resample_poses, slerp_rotvecs

pytestmark = pytest.mark.unit


def test_frame_times_cover_the_capture():
    assert len(frame_times(1000, 100.0, 30.0)) == 300  # (999 * 0.3) + 1 -> 300 frames, the last at 996.7
    assert len(frame_times(1000, 100.0, 120.0)) == 1199
    assert frame_times(1000, 100.0, 120.0)[-1] <= 999
    assert len(frame_times(1, 100.0, 30.0)) == 1
    assert len(frame_times(0, 100.0, 30.0)) == 0


def test_slerp_takes_the_short_way_and_hits_the_ends():
    a = torch.tensor([[0.0, 0.0, 3.0]], dtype=torch.float64)
    b = torch.tensor([[0.0, 0.0, -3.0]], dtype=torch.float64)  # 0.28 rad apart across pi
    mid = slerp_rotvecs(torch.cat([a, b]), np.array([0.0, 0.5, 1.0]))
    R = roma.rotvec_to_rotmat(mid)
    assert torch.allclose(R[0], roma.rotvec_to_rotmat(a[0]), atol=1e-9)
    assert torch.allclose(R[2], roma.rotvec_to_rotmat(b[0]), atol=1e-9)
    angle = roma.rotmat_geodesic_distance(R[1], roma.rotvec_to_rotmat(torch.tensor([0.0, 0.0, math.pi]).double()))
    assert float(angle) < 1e-6


def test_resample_params_interpolates_every_field():
    p = BodyParams.zeros(2, torch.float64)
    p.body_pose[1, 3, 0] = 0.4
    p.transl[1] = torch.tensor([1.0, 2.0, 0.0])
    out = resample_params(p, np.array([0.0, 0.25, 1.0]))
    assert out.batch_size == 3
    assert float(out.body_pose[1, 3, 0]) == pytest.approx(0.1)
    assert out.transl[1].tolist() == pytest.approx([0.25, 0.5, 0.0])


def test_markers_keep_their_gaps():
    pos = np.zeros((3, 2, 3))
    pos[1, 0] = np.nan
    pos[2, 1] = 1.0
    out = resample_markers(pos, np.array([0.0, 0.5, 1.5, 2.0]))
    assert np.isnan(out[1, 0]).all() and np.isnan(out[2, 0]).all()
    assert out[2, 1].tolist() == pytest.approx([0.5, 0.5, 0.5])


def test_object_poses_resample_rigidly():
    T = np.tile(np.eye(4), (2, 1, 1))
    T[1, :3, :3] = roma.rotvec_to_rotmat(torch.tensor([0.0, 0.0, 1.0]).double()).numpy()
    T[1, :3, 3] = [1.0, 0.0, 0.0]
    out = resample_poses(T, np.array([0.5]))
    assert np.allclose(out[0, :3, :3] @ out[0, :3, :3].T, np.eye(3))
    assert out[0, :3, 3].tolist() == pytest.approx([0.5, 0.0, 0.0])
    angle = math.atan2(out[0, 1, 0], out[0, 0, 0])
    assert angle == pytest.approx(0.5)
