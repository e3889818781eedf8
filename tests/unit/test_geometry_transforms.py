"""Pose helpers: quaternion layout, 4×4 transforms, object placement."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from favor.geometry.transforms import (
    T_from_pose,
    T_world_object,
    apply_T,
    invert_T,
    pose_from_T,
    quat_wxyz_to_rotmat,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
    rotmat_to_quat_wxyz,
    yaw_to_quat_wxyz,
)
from favor.schemas.scene import SceneObject

pytestmark = pytest.mark.unit

S = np.sqrt(0.5)


def test_quaternion_is_scalar_first():
    # 90° about z, [w, x, y, z]: x axis → y axis
    R = quat_wxyz_to_rotmat([S, 0.0, 0.0, S])
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    # 180° about x
    np.testing.assert_allclose(quat_wxyz_to_rotmat([0.0, 1.0, 0.0, 0.0]), np.diag([1.0, -1.0, -1.0]), atol=1e-12)


def test_layout_conversions_round_trip():
    q = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(quat_wxyz_to_xyzw(q), [0.2, 0.3, 0.4, 0.1])
    np.testing.assert_array_equal(quat_xyzw_to_wxyz(quat_wxyz_to_xyzw(q)), q)
    qt = torch.tensor(q)
    assert torch.equal(quat_xyzw_to_wxyz(quat_wxyz_to_xyzw(qt)), qt)


def test_rotmat_to_quat_picks_positive_w_and_round_trips():
    rng = np.random.default_rng(0)
    q = rng.standard_normal((64, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    back = rotmat_to_quat_wxyz(quat_wxyz_to_rotmat(q))
    assert (back[:, 0] >= 0).all()
    np.testing.assert_allclose(np.abs((back * q).sum(axis=1)), 1.0, atol=1e-9)  # same rotation up to sign


def test_torch_path_is_differentiable_and_keeps_dtype():
    q = torch.tensor([S, 0.0, 0.0, S], dtype=torch.float32, requires_grad=True)
    R = quat_wxyz_to_rotmat(q)
    assert isinstance(R, torch.Tensor) and R.dtype == torch.float32
    R[0, 1].backward()
    assert q.grad is not None and torch.isfinite(q.grad).all()


def test_yaw_quaternion():
    R = quat_wxyz_to_rotmat(yaw_to_quat_wxyz(np.pi / 2))
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_T_world_object_places_object_points():
    obj = SceneObject.model_validate(
        {"id": "m", "category": "mug", "shape": {"type": "box", "size": [0.1, 0.1, 0.1]},
         "position": [1.0, 2.0, 0.75], "rotation": [S, 0.0, 0.0, S]}
    )  # fmt: skip
    T = T_world_object(obj)
    assert T.dtype == np.float64 and T.shape == (4, 4)
    np.testing.assert_allclose(apply_T(T, np.array([0.1, 0.0, 0.0])), [1.0, 2.1, 0.75], atol=1e-12)


def test_invert_and_pose_round_trip():
    T = T_from_pose([0.3, -0.2, 0.9], [0.5, 0.5, 0.5, 0.5])
    np.testing.assert_allclose(invert_T(T) @ T, np.eye(4), atol=1e-12)
    pos, quat = pose_from_T(T)
    np.testing.assert_allclose(pos, [0.3, -0.2, 0.9])
    np.testing.assert_allclose(quat, [0.5, 0.5, 0.5, 0.5], atol=1e-12)
    Tt = torch.tensor(T)
    assert torch.allclose(invert_T(Tt) @ Tt, torch.eye(4, dtype=torch.float64), atol=1e-12)


def test_apply_T_batches():
    T = np.stack([T_from_pose([i, 0, 0], [1, 0, 0, 0]) for i in range(3)])
    pts = np.zeros((3, 5, 3))
    out = apply_T(T, pts)
    np.testing.assert_allclose(out[:, 0, 0], [0.0, 1.0, 2.0])
    out_t = apply_T(torch.tensor(T), torch.zeros(3, 5, 3, dtype=torch.float64))
    np.testing.assert_allclose(out_t.numpy(), out)
