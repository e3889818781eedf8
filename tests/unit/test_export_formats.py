"""npz (AMASS / SMPL-X layout) and BVH exports: read back by their own readers, compared with the body model."""

from __future__ import annotations

import io
from pathlib import Path

import bvhio
import numpy as np
import pytest
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyParams
from favor.dataset.sequence import read_sequence
from favor.export.bvh import export_bvh
from favor.export.npz import export_npz
from favor.export.rig import Z_UP_TO_Y_UP, motion_body
from tests.unit.export_case import can_motion

pytestmark = pytest.mark.unit


def test_npz_is_the_amass_layout(tmp_path: Path) -> None:
    scene, motion = can_motion()
    data = export_npz(motion, scene, "put the can to the right")
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        assert z["poses"].shape == (motion.num_frames, 165)
        assert z["trans"].shape == (motion.num_frames, 3)
        assert z["betas"].shape == (10,)
        assert float(z["mocap_framerate"]) == motion.fps
        assert str(z["gender"]) == motion.body.gender
    path = tmp_path / "m.npz"
    path.write_bytes(data)
    record = read_sequence(path)
    assert record.instruction == "put the can to the right"
    assert record.object_id == "can"
    assert record.grasp_frame == next(e.frame for e in motion.events if e.type == "grasp")
    # absolute hands: the mean hand added to the motion's offsets; the body unchanged
    hand_mean = motion_body(motion).hand_mean.reshape(-1)
    frame = record.grasp_frame
    assert np.allclose(
        record.poses[frame, 75:],
        np.asarray(motion.frames.left_hand_pose[frame] + motion.frames.right_hand_pose[frame]) + hand_mean,
        atol=1e-5,
    )
    assert np.allclose(record.poses[frame, 3:66], motion.frames.body_pose[frame], atol=1e-6)
    assert np.allclose(record.trans, motion.frames.transl, atol=1e-6)
    can = motion.objects["can"]
    assert np.allclose(record.object_poses[frame][:3, 3], can.position[frame], atol=1e-6)


def test_bvh_round_trip_matches_the_body_model(tmp_path: Path) -> None:
    _, motion = can_motion()
    data = export_bvh(motion)
    path = tmp_path / "m.bvh"
    path.write_bytes(data)
    container = bvhio.readAsBvh(str(path))
    assert container.FrameCount == motion.num_frames
    assert container.FrameTime == pytest.approx(1 / motion.fps)
    root = bvhio.readAsHierarchy(str(path))
    names = [j.Name for j, _, _ in root.layout()]
    assert sorted(names) == sorted(SMPLX_JOINT_NAMES)
    model = motion_body(motion)
    for frame in (0, next(e.frame for e in motion.events if e.type == "grasp")):
        root.loadPose(frame)
        got = {j.Name: np.array(j.PositionWorld) for j, _, _ in root.layout()}
        params = BodyParams.from_frames(motion.frames, motion.body.betas, dtype=torch.float64).index(frame)
        with torch.no_grad():
            ref = model(params).joints[0].double().numpy() @ Z_UP_TO_Y_UP.T
        err = np.abs(np.stack([got[n] for n in SMPLX_JOINT_NAMES]) - ref).max()
        assert err < 1e-3, (frame, err)
