"""The objective's terms (paper eq. 1, 2, 4 and the body terms) and left-hand mirroring."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from favor.body import get_body_model, standing_at
from favor.geometry.sdf import Primitive, PrimitiveSet
from favor.keyframes import losses
from favor.keyframes.mirror import SagittalMirror
from favor.keyframes.standing import StandingSpot
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit


def _unit_box() -> PrimitiveSet:
    return PrimitiveSet([Primitive("box", np.eye(4), (0.1, 0.1, 0.1), "box")])


def test_penetration_counts_only_points_inside() -> None:
    sdf = _unit_box()
    pts = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.04], [0.2, 0.0, 0.0]])
    # depths 5 cm and 1 cm inside, the third outside
    assert float(losses.penetration(sdf(pts))) == pytest.approx(0.06, abs=1e-6)
    assert float(losses.touch(sdf(pts[2:]))) == pytest.approx(0.15**2, abs=1e-6)
    assert float(losses.touch(sdf(pts))) == 0.0


def test_contact_uses_only_pairs_within_the_radius() -> None:
    anchors = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    points = torch.tensor([[0.02, 0.0, 0.0], [0.5, 0.0, 0.0]])
    assert float(losses.contact(anchors, points, 0.03)) == pytest.approx(0.02**2, rel=1e-5)
    assert float(losses.contact(anchors + 5.0, points, 0.03)) == 0.0


def test_contact_gradient_pulls_anchor_to_the_object() -> None:
    anchors = torch.tensor([[0.0, 0.0, 0.0]], requires_grad=True)
    losses.contact(anchors, torch.tensor([[0.02, 0.0, 0.0]]), 0.03).backward()
    assert anchors.grad[0, 0] < 0  # descending moves the anchor toward +x


def test_static_collision_and_balance() -> None:
    sdf = _unit_box()
    assert float(losses.static_collision(torch.tensor([[0.0, 0.0, 0.0]]), sdf)) == pytest.approx(0.05)
    joints = torch.zeros(55, 3)
    assert float(losses.balance(joints, torch.tensor([0.05, 0.0]), 0.08)) == 0.0
    assert float(losses.balance(joints, torch.tensor([0.18, 0.0]), 0.08)) == pytest.approx(0.1**2)


def test_feet_term_is_zero_at_rest_and_grows_with_a_lifted_heel() -> None:
    soles = torch.zeros(10, 3)
    assert float(losses.feet_on_floor(soles, soles)) == 0.0
    lifted = soles.clone()
    lifted[0, 2] = 0.02
    assert float(losses.feet_on_floor(lifted, soles)) == pytest.approx(0.02**2)


def test_pose_regularizer_is_weighted_l1() -> None:
    pose = torch.tensor([[0.1, -0.2, 0.0], [0.0, 0.0, 0.5]])
    assert float(losses.pose_regularizer(pose, torch.zeros(2, 3), torch.tensor([1.0, 2.0]))) == pytest.approx(1.3)


def test_mirror_reflects_the_posed_body_about_the_sagittal_plane() -> None:
    model = get_body_model()
    spot = StandingSpot(0.3, -0.5, 1.2, False)
    params = standing_at(model, None, spot.x, spot.y, spot.yaw)
    shoulder = 17  # right shoulder: lift the right arm so the pose is asymmetric
    params.body_pose[0, shoulder - 1, 2] = 0.0
    mirror = SagittalMirror(spot)
    with torch.no_grad():
        v = model(params).vertices[0].numpy()
        mv = model(mirror.params(params, model)).vertices[0].numpy()
    reflected = mirror.point_(v)
    from scipy.spatial import cKDTree

    gap, _ = cKDTree(mv).query(reflected)
    assert np.median(gap) < 0.01 and np.quantile(gap, 0.99) < 0.03
    again = mirror.params(mirror.params(params, model), model)
    np.testing.assert_allclose(again.transl.numpy(), params.transl.numpy(), atol=1e-4)


def test_mirror_scene_twice_is_identity_and_keeps_the_spot() -> None:
    scene = Scene.model_validate(
        {"schema": "favor.scene/v1", "objects": [
            {"id": "t", "category": "table", "static": True, "shape": {"type": "box", "size": [1, 1, 0.7]},
             "position": [0.4, 0.2, 0.0], "rotation": [math.cos(0.2), 0, 0, math.sin(0.2)]}]}
    )  # fmt: skip
    spot = StandingSpot(0.0, -0.8, math.pi / 2, True)
    mirror = SagittalMirror(spot)
    once = mirror.scene(scene)
    assert once.objects[0].position[0] == pytest.approx(-0.4)
    twice = mirror.scene(once)
    np.testing.assert_allclose(twice.objects[0].position, scene.objects[0].position, atol=1e-9)
    q0, q2 = np.asarray(scene.objects[0].rotation), np.asarray(twice.objects[0].rotation)
    assert abs(abs(q0 @ q2) - 1.0) < 1e-9
    np.testing.assert_allclose(mirror.point_(np.array([spot.x, spot.y, 0.0])), [spot.x, spot.y, 0.0], atol=1e-12)
