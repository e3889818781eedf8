"""The place keyframe's finish (:mod:`favor.keyframes.place_ik`) and the Adam early stop it relies on:
the wrist onto its target inside the joint limits, out of static objects, without moving the feet."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from favor.body import get_body_model, standing_at
from favor.body.limits import absolute_full_pose
from favor.geometry.sdf import Primitive, PrimitiveSet
from favor.keyframes import closing
from favor.keyframes.config import KeyframeOptions
from favor.keyframes.optimize import _adam, wrist_pose
from favor.keyframes.place_ik import reach_wrist

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def reaching():  # type: ignore[no-untyped-def]
    """A body reaching forward with its right arm (elbow bent), standing at the origin facing +x."""
    model = get_body_model()
    params = standing_at(model, None, 0.0, 0.0, 0.0)
    target = wrist_pose(model, params, "right")
    target[:3, 3] += [0.35, -0.05, 0.25]  # forward, a little out, up
    params, _ = closing.move_wrist(model, params, target[:3, 3], "right", steps=30)
    return model, params


def _box(centre: np.ndarray, size: float) -> PrimitiveSet:
    T = np.eye(4)
    T[:3, 3] = centre
    return PrimitiveSet([Primitive("box", T, (size, size, size), "block")])


def _elbow(model, params) -> np.ndarray:  # type: ignore[no-untyped-def]
    from favor.body import SMPLX_JOINT_NAMES

    with torch.no_grad():
        return model(params).joints[0, SMPLX_JOINT_NAMES.index("right_elbow")].double().numpy()


def test_the_forearm_leaves_a_box_it_was_in_and_the_wrist_stays(reaching) -> None:  # type: ignore[no-untyped-def]
    model, params = reaching
    T = wrist_pose(model, params, "right")
    elbow = _elbow(model, params)
    # a 10 cm block whose centre is 4 cm below the elbow joint: the elbow's skin is inside it
    block = _box(elbow - [0.0, 0.0, 0.04 + 0.05], 0.10)
    collision = torch.as_tensor(model.regions.collision_vertices)
    with torch.no_grad():
        before = -float(block(model(params).vertices[0, collision]).min())
    assert before > 0.01  # the old finish (arm DLS on the wrist alone) leaves it there: it is already on target
    result = reach_wrist(model, params, T, block, "right")
    assert result.collision_mm < 1.0
    assert result.position_mm < 1.0
    with torch.no_grad():
        out = model(result.params)
        assert -float(block(out.vertices[0, collision]).min()) < 1e-3
        soles = torch.as_tensor(model.regions.soles)
        assert torch.equal(out.vertices[0, soles], model(params).vertices[0, soles])  # the legs did not move


def test_a_wrist_target_past_the_wrist_range_is_met_inside_the_limits(reaching) -> None:  # type: ignore[no-untyped-def]
    from scipy.spatial.transform import Rotation

    model, params = reaching
    T = wrist_pose(model, params, "right")
    # the hand turned 60 degrees about the vertical: more than the wrist's own range gives
    T[:3, :3] = Rotation.from_euler("z", 60, degrees=True).as_matrix() @ T[:3, :3]
    limits = model.joint_limits
    result = reach_wrist(model, params, T, PrimitiveSet([]), "right")
    excess = limits.excess(absolute_full_pose(result.params, model.hand_mean))[0, 1:]
    assert float(excess.max()) < 1e-6
    assert result.position_mm < 1.0
    assert result.rotation_deg < 2.0  # the forearm, shoulder and trunk take the turn


def test_adam_stops_before_a_step_once_the_state_passes() -> None:
    """The place's later rounds start on target: a step taken before the test would kick the root."""
    x = torch.tensor([1.0, 2.0], requires_grad=True)

    def objective() -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        loss = (x - 3.0).square().sum()
        return loss, {"loss": loss}

    it, _, _ = _adam([([x], 0.5)], objective, 10, KeyframeOptions(), done=lambda terms: True)
    assert it == 1
    assert x.detach().tolist() == [1.0, 2.0]


def test_the_forearm_inside_the_grasped_object_is_penetration(reaching) -> None:  # type: ignore[no-untyped-def]
    """A side grasp laid the forearm 7 mm into a cylinder with every hand vertex outside it (SIV 8 cm^3)."""
    from favor.keyframes import losses
    from favor.keyframes.optimize import HandFrame, object_penetration

    model, params = reaching
    hand = HandFrame.of(model, "right")
    block = _box(_elbow(model, params) - [0.0, 0.0, 0.04 + 0.05], 0.10)  # around the elbow, far from the hand
    with torch.no_grad():
        out = model(params)
        assert float(losses.penetration(block(out.vertices[0, hand.vertices]))) == 0.0
        assert float(object_penetration(out, hand, block)) > 0.01


def test_a_grasp_in_contact_ranks_before_a_nearer_place_without_one() -> None:
    """co-03: both spots missed the place by ~5 cm; the nearer miss had a hand 14 mm off the remote."""
    from types import SimpleNamespace

    from favor.keyframes.solve import _place_key

    def result(contact: bool, miss_mm: float, collision_mm: float = 0.0) -> SimpleNamespace:
        terms = {"place_position_mm": miss_mm, "place_collision_mm": collision_mm}
        return SimpleNamespace(place_solution=SimpleNamespace(terms=terms), metrics=SimpleNamespace(contact=contact))

    def key(step: SimpleNamespace) -> tuple[bool, bool, bool, float]:
        return _place_key(step, KeyframeOptions())  # type: ignore[arg-type]

    touching, nearer_but_open = result(True, 54.2), result(False, 49.1)
    assert min([nearer_but_open, touching], key=key) is touching  # type: ignore[arg-type]
    assert min([result(True, 3.0), result(True, 1.0)], key=key).place_solution.terms["place_position_mm"] == 1.0  # type: ignore[arg-type]
    assert not any(key(result(True, 1.0))[:3]) and any(key(result(False, 1.0))[:3])  # type: ignore[arg-type]
