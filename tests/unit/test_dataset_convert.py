"""favor.motion/v1 -> dataset sequence: pose order, object transforms, events, file round trip."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from favor.body import BodyParams
from favor.dataset.convert import quat_wxyz_to_rotmats, record_from_motion
from favor.dataset.sequence import read_sequence, write_sequence
from favor.errors import FavorError
from favor.geometry.transforms import T_from_pose
from favor.motion.examples import make_case

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def case():
    """A real small motion: the hand-made start/grasp/place keyframes of a can (favor.motion.examples)."""
    return make_case()


def test_poses_are_amass_order_of_full_pose(case):
    scene, _grounding, motion = case
    rec = record_from_motion(motion, scene, "put the can on the table", "case-1")
    params = BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas)
    expected = params.full_pose().reshape(motion.num_frames, 165).to(torch.float64).numpy()
    np.testing.assert_allclose(rec.poses, expected, atol=1e-6)
    np.testing.assert_allclose(rec.trans, np.asarray(motion.frames.transl), atol=1e-9)
    np.testing.assert_allclose(rec.betas, motion.body.betas)
    assert rec.body_model == "mannequin" and rec.fps == 30.0


def test_objects_events_scene_and_grounding(case):
    scene, _grounding, motion = case
    rec = record_from_motion(motion, scene, "put the can on the table", "case-1")
    assert rec.object_id == "can" and rec.object_ids == ("can",)
    assert (rec.grasp_frame, rec.release_frame) == (1, 2)
    for f in range(motion.num_frames):
        T = T_from_pose(motion.objects["can"].position[f], motion.objects["can"].rotation[f])
        np.testing.assert_allclose(rec.object_poses[f], T, atol=1e-9)
        np.testing.assert_allclose(rec.objects_poses[0, f], T, atol=1e-9)
    assert [e["type"] for e in rec.events] == ["grasp", "release"]
    assert json.loads(rec.scene)["objects"][1]["id"] == "can"
    assert rec.grounding["steps"][0]["relation"] == "on"


def test_file_round_trip_float16(case, tmp_path):
    scene, _grounding, motion = case
    rec = record_from_motion(motion.dump(), scene.dump(), "put the can on the table", "case-1", generator={"seed": 3})
    back = read_sequence(write_sequence(tmp_path / "case-1.npz", rec, dtype=np.float16))
    np.testing.assert_allclose(back.poses, rec.poses, atol=2e-3)
    np.testing.assert_allclose(back.objects_poses, rec.objects_poses, atol=2e-3)
    assert back.generator == {"seed": 3} and back.grounding == rec.grounding
    assert (back.grasp_frame, back.release_frame, back.instruction) == (1, 2, "put the can on the table")


def test_quaternion_matrices_are_rotations():
    q = np.random.default_rng(0).normal(size=(50, 4))
    R = quat_wxyz_to_rotmats(q)
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.tile(np.eye(3), (50, 1, 1)), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    np.testing.assert_allclose(quat_wxyz_to_rotmats(np.array([[0.0, 0.0, 0.0, 1.0]]))[0], np.diag([-1.0, -1.0, 1.0]))


def test_not_a_motion_is_a_problem():
    with pytest.raises(FavorError) as e:
        record_from_motion({"schema": "favor.motion/v1", "fps": 30}, None, "", "x")
    assert e.value.type == "invalid-motion"
