"""Grasp and place keyframes end to end: the optimizer, the motion document and the pipeline stage.

Small budgets (``KeyframeOptions().fast()``) keep each solve around a second on one core.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from favor.body import BodyParams, get_body_model
from favor.errors import FavorError
from favor.geometry.primitives import world_mesh
from favor.keyframes import KeyframeOptions, grasp_keyframes, keyframes_motion
from favor.metrics import hand_object_distance
from favor.pipeline import StageInput, get_stage
from favor.schemas.api import Options
from favor.schemas.motion import Grounding, Motion
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
FAST = KeyframeOptions().fast()


def _scene() -> Scene:
    return Scene.model_validate(json.loads((EXAMPLES / "kitchen_counter.json").read_text()))


def _grounding(scene: Scene, object_id: str, target: list[float]) -> Grounding:
    obj = scene.object(object_id)
    return Grounding.model_validate(
        {"program": f"locate('{object_id}')", "steps": [{
            "object": object_id, "relation": "on", "reference": "rack",
            "start_pose": {"position": obj.position, "rotation": obj.rotation},
            "target_pose": {"position": target, "rotation": [1, 0, 0, 0]}}]}
    )  # fmt: skip


@pytest.fixture(scope="module")
def bottle_motion() -> Motion:
    scene = _scene()
    return keyframes_motion(
        scene, _grounding(scene, "wine_bottle", [0.05, 0.1, 0.9]), KeyframeOptions(hand="right").fast()
    )


def test_motion_has_three_frames_events_and_object_track(bottle_motion: Motion) -> None:
    m = Motion.model_validate(bottle_motion.dump())
    assert m.num_frames == 3
    assert [(e.frame, e.type, e.hand) for e in m.events] == [(1, "grasp", "right"), (2, "release", "right")]
    track = m.objects["wine_bottle"]
    assert track.position[0] == track.position[1] == [-0.35, 0.05, 0.9]
    assert track.position[2] == pytest.approx([0.05, 0.1, 0.9])
    assert m.grounding is not None and m.grounding.steps[0].object == "wine_bottle"
    for key in ("contact_ratio", "siv_cm3", "hand_object_distance_mm", "hand_penetration_mm", "feet_offset_mm"):
        assert key in m.metrics
    # provenance: the optimizer made both keyframes, no fallback
    assert m.generator is not None
    assert [(k.step, k.kind, k.engine, k.fallback) for k in m.generator.keyframes] == [
        (0, "grasp", "optimize", False),
        (0, "place", "optimize", False),
    ]
    assert all(k.iterations and k.ms for k in m.generator.keyframes)


def test_grasp_keyframe_touches_the_bottle_without_sinking_in(bottle_motion: Motion) -> None:
    model = get_body_model()
    params = BodyParams.from_frames(bottle_motion.frames.model_dump(), bottle_motion.body.betas)
    with torch.no_grad():
        v = model(params).vertices.numpy()
    bottle = world_mesh(_scene().object("wine_bottle"))
    hand = model.regions.right_hand.vertices
    assert hand_object_distance(v[1, hand], bottle) < 0.01  # grasp frame
    assert hand_object_distance(v[0, hand], bottle) > 0.2  # start frame: arms at rest
    assert bottle_motion.metrics["siv_cm3"] < 5.0
    assert bottle_motion.metrics["feet_offset_mm"] < 15.0
    assert bottle_motion.metrics["static_penetration_mm"] < 10.0


def test_place_keyframe_carries_the_hand_with_the_object(bottle_motion: Motion) -> None:
    model = get_body_model()
    params = BodyParams.from_frames(bottle_motion.frames.model_dump(), bottle_motion.body.betas)
    with torch.no_grad():
        wrist = model(params).joints[:, 21].numpy()
    # the bottle moves +0.40 m in x and +0.05 m in y; the wrist follows it
    np.testing.assert_allclose(wrist[2] - wrist[1], [0.40, 0.05, 0.0], atol=0.04)


def test_place_holds_the_object_exactly_as_the_grasp_did(bottle_motion: Motion) -> None:
    from favor.geometry.transforms import T_from_pose, apply_T, invert_T

    model = get_body_model()
    params = BodyParams.from_frames(bottle_motion.frames.model_dump(), bottle_motion.body.betas)
    with torch.no_grad():
        v = model(params).vertices.double().numpy()
    track = bottle_motion.objects["wine_bottle"]
    hand = model.regions.right_hand.vertices
    in_object = [
        apply_T(invert_T(T_from_pose(track.position[f], track.rotation[f])), v[f, hand]) for f in (1, 2)
    ]  # fmt: skip
    assert np.abs(in_object[0] - in_object[1]).max() < 1e-3  # metres: the hand is carried rigidly
    # so contact at the place is the grasp's contact, and the measure agrees
    assert bottle_motion.metrics["place_contact_ratio"] == bottle_motion.metrics["contact_ratio"] == 1.0


def test_seeds_pick_different_grasps_that_all_touch() -> None:
    scene = _scene()
    grounding = _grounding(scene, "mug", [0.25, -0.2, 0.9])
    model = get_body_model()
    hand = model.regions.right_hand.vertices
    mug = world_mesh(scene.object("mug"))
    verts = []
    for seed in (0, 1):
        step = grasp_keyframes(scene, grounding, KeyframeOptions(hand="right", seed=seed).fast())[0]
        with torch.no_grad():
            v = model(step.grasp).vertices[0].numpy()
        assert hand_object_distance(v[hand], mug) < 0.005
        verts.append(v[hand])
    # a different palm pose on the mug, not the same pose jittered
    assert np.linalg.norm(verts[0] - verts[1], axis=1).mean() > 0.01


def test_left_hand_is_solved_by_mirroring() -> None:
    scene = _scene()
    steps = grasp_keyframes(scene, _grounding(scene, "apple", [-0.1, 0.1, 0.9]), KeyframeOptions(hand="left").fast())
    step = steps[0]
    assert step.hand == "left"
    model = get_body_model()
    with torch.no_grad():
        v = model(step.grasp).vertices[0].numpy()
    apple = world_mesh(scene.object("apple"))
    left = hand_object_distance(v[model.regions.left_hand.vertices], apple)
    right = hand_object_distance(v[model.regions.right_hand.vertices], apple)
    assert left < 0.015 < right


def test_unreachable_target_is_a_problem() -> None:
    scene = _scene()
    with pytest.raises(FavorError) as err:
        grasp_keyframes(scene, _grounding(scene, "mug", [3.0, 3.0, 0.9]), FAST)
    assert err.value.type == "unreachable"


def test_keyframe_stage_is_registered_and_reads_the_grounding() -> None:
    scene = _scene()
    stage = get_stage("keyframe")
    inp = StageInput(scene, "put the mug on the rack", Options(hand="right"))
    with pytest.raises(FavorError):
        stage(inp)  # no grounding yet
    assert callable(stage)


def test_left_hand_side_grasp_touches_at_grasp_and_place_within_5mm() -> None:
    """Mirroring alone leaves the left hand ~2 cm off (the template skeleton is not symmetric: the
    left elbow sits 3 cm from the reflected right one); the settle step must close that gap."""
    scene = _scene()
    bottle = scene.object("wine_bottle")
    target = [bottle.position[0] + 0.1, bottle.position[1] - 0.05, bottle.position[2]]
    steps = grasp_keyframes(scene, _grounding(scene, "wine_bottle", target), KeyframeOptions(hand="left").fast())
    step = steps[0]
    assert step.hand == "left" and step.grasp_type == "side"
    assert step.metrics.hand_object_distance_mm <= 5.0
    assert step.metrics.place_hand_object_distance_mm <= 5.0


def test_solved_keyframes_respect_the_anatomical_joint_limits() -> None:
    from favor.body.limits import absolute_full_pose

    scene = _scene()
    model = get_body_model()
    limits = model.joint_limits
    for oid, hand in (("mug", "right"), ("apple", "left")):
        obj = scene.object(oid)
        target = [obj.position[0] + 0.15, obj.position[1], obj.position[2]]
        step = grasp_keyframes(scene, _grounding(scene, oid, target), KeyframeOptions(hand=hand).fast())[0]
        for params in (step.grasp, step.place):
            excess = limits.excess(absolute_full_pose(params, model.hand_mean))[0, 1:]  # the root is not a joint
            assert float(excess.max()) <= np.radians(5.0), (oid, hand)
