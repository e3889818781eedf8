"""World-frame poses, standing on the floor, and left/right mirroring."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from favor.body import (
    SMPLX_JOINT_NAMES,
    BodyParams,
    MannequinBody,
    facing_yaw,
    mirror_params,
    rest_pose,
    standing_at,
    t_pose,
    world_orient_rotmat,
)

pytestmark = pytest.mark.unit

J = {name: i for i, name in enumerate(SMPLX_JOINT_NAMES)}
# the mannequin mesh itself is not exactly mirror-symmetric (rest-pose nearest-neighbour gap: 99th
# percentile 9 mm, max 16 mm) and its skeleton is SMPL-X's regressed one (joints up to ~1 cm off
# mirror), so mirrored poses match the reflected surface to this:
MIRROR_P99_M = 0.025
MIRROR_MEDIAN_M = 0.008


@pytest.fixture(scope="module")
def model() -> MannequinBody:
    return MannequinBody()


def test_world_orient_is_rz_times_rx() -> None:
    rot = world_orient_rotmat(0.0).numpy()
    assert np.allclose(rot @ [0, 1, 0], [0, 0, 1], atol=1e-12)  # canonical up -> world up
    assert np.allclose(rot @ [0, 0, 1], [1, 0, 0], atol=1e-12)  # canonical forward -> +x


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5])
def test_body_faces_yaw_and_stands_on_the_floor(model: MannequinBody, yaw: float) -> None:
    params = standing_at(model, None, 0.4, -0.9, yaw)
    out = model(params)
    # facing from the hips (SMPL-X's hip joints are 2 degrees off symmetric)
    assert abs(float(facing_yaw(out.joints)[0]) - yaw) < 0.05
    # the toes point forward on average (each foot splays out ~20 degrees)
    feet = sum(out.joints[0, J[f"{s}_foot"]] - out.joints[0, J[f"{s}_ankle"]] for s in ("left", "right"))
    assert abs(math.remainder(math.atan2(float(feet[1]), float(feet[0])) - yaw, 2 * math.pi)) < 0.1
    soles = torch.as_tensor(model.regions.soles)
    assert float(out.vertices[0, soles, 2].min()) == pytest.approx(0.0, abs=1e-6)
    assert float(out.vertices[0, :, 2].min()) > -0.005
    assert out.joints[0, 0, :2].tolist() == pytest.approx([0.4, -0.9], abs=1e-6)
    assert 0.85 < float(out.joints[0, 0, 2]) < 1.05  # pelvis height of an adult
    assert float(out.joints[0, J["head"], 2]) > float(out.joints[0, 0, 2]) + 0.4


def test_rest_pose_has_the_arms_down_and_clear_of_the_body(model: MannequinBody) -> None:
    out = model(standing_at(model, None, 0.0, 0.0, 0.0))
    joints, verts = out.joints[0], out.vertices[0].numpy()
    weights = model.skin_weights
    trunk = np.flatnonzero(
        weights[:, [J[n] for n in ("pelvis", "spine1", "spine2", "left_hip", "right_hip")]].sum(1) > 0.5
    )
    for side, sign in (("left", 1.0), ("right", -1.0)):
        upper = joints[J[f"{side}_elbow"]] - joints[J[f"{side}_shoulder"]]
        whole = joints[J[f"{side}_wrist"]] - joints[J[f"{side}_shoulder"]]
        assert 75 < math.degrees(math.atan2(-float(upper[2]), abs(float(upper[1])))) < 90
        assert 68 < math.degrees(math.atan2(-float(whole[2]), abs(float(whole[1])))) < 82
        assert sign * float(joints[J[f"{side}_wrist"], 1]) > 0.15  # world +y is the body's left when facing +x
        assert float(joints[J[f"{side}_wrist"], 2]) < float(joints[0, 2]) + 0.05
        forearm = [J[f"{side}_elbow"], J[f"{side}_wrist"]] + [
            J[f"{side}_{f}{i}"] for f in ("index", "thumb") for i in (1, 2, 3)
        ]
        arm = np.flatnonzero(weights[:, forearm].sum(1) > 0.5)
        gap, _ = cKDTree(verts[trunk]).query(verts[arm])
        assert gap.min() > 0.03  # the hands hang free of the hips and thighs
    tpose = model(standing_at(model, None, 0.0, 0.0, 0.0, pose=t_pose(1))).joints[0]
    arm = tpose[J["left_wrist"]] - tpose[J["left_shoulder"]]
    assert abs(float(arm[2])) < 0.1 and float(arm[1]) > 0.45


def test_standing_at_keeps_a_given_pose_and_batch(model: MannequinBody) -> None:
    pose = rest_pose(3)
    pose.body_pose[1, [J["left_knee"] - 1, J["right_knee"] - 1], 0] = 1.2  # knees bent: that body is lower
    params = standing_at(model, torch.zeros(10), 1.0, 2.0, 0.3, pose=pose)
    assert params.batch_size == 3 and torch.equal(params.body_pose, pose.body_pose)
    out = model(params)
    soles = torch.as_tensor(model.regions.soles)
    assert out.vertices[:, soles, 2].amin(dim=1).abs().max() < 1e-6
    assert float(out.joints[1, 0, 2]) < float(out.joints[0, 0, 2]) - 0.01


def random_params(batch: int, seed: int) -> BodyParams:
    gen = torch.Generator().manual_seed(seed)
    params = BodyParams.zeros(batch, torch.float64)
    for name, scale in (("body_pose", 0.3), ("left_hand_pose", 0.3), ("right_hand_pose", 0.3), ("global_orient", 1.0)):
        setattr(params, name, torch.randn(getattr(params, name).shape, generator=gen, dtype=torch.float64) * scale)
    params.transl = torch.randn(batch, 3, generator=gen, dtype=torch.float64)
    params.leye_pose = torch.randn(batch, 3, generator=gen, dtype=torch.float64)
    return params


def test_mirroring_twice_is_the_identity(model: MannequinBody) -> None:
    params = random_params(4, 0)
    for kwargs in ({}, {"model": model}, {"model": model, "normal": (0.0, 1.0, 0.0)}):
        twice = mirror_params(mirror_params(params, **kwargs), **kwargs)
        for name, value in params.tensors().items():
            assert torch.allclose(getattr(twice, name), value, atol=1e-12), (name, kwargs)
    once = mirror_params(params)
    assert torch.equal(once.reye_pose, params.leye_pose * torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    assert torch.allclose(once.left_hand_pose[:, :, 1], -params.right_hand_pose[:, :, 1])


@pytest.mark.parametrize("normal", [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0)])
def test_mirrored_params_give_the_reflected_body(model: MannequinBody, normal: tuple[float, ...]) -> None:
    params = random_params(3, 1)
    mirrored = mirror_params(params, normal=normal, model=model)
    n = np.asarray(normal)
    reflect = np.eye(3) - 2 * np.outer(n, n)
    original = model(params).vertices.numpy() @ reflect.T
    posed = model(mirrored).vertices.numpy()
    for b in range(3):
        gap, _ = cKDTree(posed[b]).query(original[b])
        assert np.percentile(gap, 99) < MIRROR_P99_M
        assert np.median(gap) < MIRROR_MEDIAN_M


@pytest.mark.parametrize("normal", [(1.0, 0.0, 0.0), (0.6, 0.8, 0.0)])
def test_mirrored_placement_is_exact_up_to_the_mesh_asymmetry(model: MannequinBody, normal: tuple[float, ...]) -> None:
    params = BodyParams.zeros(2, torch.float64)
    gen = torch.Generator().manual_seed(3)
    params.global_orient = torch.randn(2, 3, generator=gen, dtype=torch.float64)
    params.transl = torch.randn(2, 3, generator=gen, dtype=torch.float64)
    n = np.asarray(normal)
    original = model(params).vertices.numpy() @ (np.eye(3) - 2 * np.outer(n, n)).T
    posed = model(mirror_params(params, normal=normal, model=model)).vertices.numpy()
    for b in range(2):
        gap, _ = cKDTree(posed[b]).query(original[b])
        assert np.median(gap) < 5e-4 and gap.max() < 0.017  # the rest mesh: median 0.1 mm, max 15.6 mm


def test_the_rest_pose_is_its_own_mirror_image() -> None:
    pose = rest_pose(1, yaw=None)
    mirrored = mirror_params(pose)
    for name, value in pose.tensors().items():
        assert torch.allclose(getattr(mirrored, name), value, atol=1e-7), name


def test_mirroring_a_world_plane_needs_the_model() -> None:
    with pytest.raises(ValueError, match="model="):
        mirror_params(rest_pose(1), normal=(0.0, 1.0, 0.0))
