"""Hand-made keyframe documents: tests, the benchmark and the docs use them without the keyframe optimizer.

The avatar stands in front of a table; the grasp keyframe is its rest pose with the right
shoulder turned forward (about the world's lateral axis) so the hand is at table height, the
object is put against the palm, and the place keyframe is the same hand relation IK'd to the
target.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyParams, get_body_model, standing_at
from favor.geometry import rotations
from favor.geometry.transforms import T_from_pose, invert_T, pose_from_T
from favor.motion.ik import arm_chain, rotmats_to_pose, solve_chain
from favor.motion.kinematics import PoseKinematics, transform_of_joint
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

TABLE_TOP = 0.75


def scene_dict(objects: list[dict] | None = None) -> dict:
    return {
        "schema": "favor.scene/v1",
        "name": "motion-test",
        "human": {"position": [0.0, -0.65], "yaw": math.pi / 2, "betas": [0.0] * 10},
        "objects": [
            {"id": "table", "category": "table", "static": True,
             "shape": {"type": "box", "size": [1.4, 0.8, TABLE_TOP]},
             "position": [0, 0, 0], "rotation": [1, 0, 0, 0]},
            *(objects or []),
        ],
    }  # fmt: skip


def _set_world_rotation(kin: PoseKinematics, params: BodyParams, joint: int, R_world_delta: torch.Tensor) -> BodyParams:
    """Rotate ``joint`` by a world-frame rotation (its children follow)."""
    local = kin.local_rotmats(params)
    posed = kin.pose(params)
    parent = posed.rotations[:, {16: 13, 17: 14}.get(joint, 0)]
    local[:, joint] = parent.transpose(-1, -2) @ R_world_delta @ parent @ local[:, joint]
    out = params.clone()
    out.body_pose = rotmats_to_pose(local, kin.hand_mean)["body_pose"]
    return out


def make_case(
    shoulder_deg: float = 50.0, shift: tuple[float, float] = (0.12, 0.02), radius: float = 0.035
) -> tuple[Scene, dict, Motion]:
    """(scene, grounding, keyframe document) of one right-handed side grasp of a cylinder."""
    model = get_body_model()
    kin = PoseKinematics(model)
    rest = standing_at(model, None, 0.0, -0.65, math.pi / 2)
    shoulder = SMPLX_JOINT_NAMES.index("right_shoulder")
    Rx = rotations.rotvec_to_rotmat(torch.tensor([math.radians(shoulder_deg), 0.0, 0.0]))
    grasp = _set_world_rotation(kin, rest, shoulder, Rx)
    grasp.right_hand_pose = -0.5 * kin.hand_mean[None, 15:].clone()  # a flat, open hand against the can
    with torch.no_grad():
        posed = kin.pose(grasp)
        palm = kin.skin(posed, model.regions.right_hand.region_vertices[0])[0].mean(dim=0).double().numpy()
        R_wrist = posed.rotations[0, SMPLX_JOINT_NAMES.index("right_wrist")].double().numpy()
    normal = R_wrist @ model.regions.right_hand.palm_normal
    horizontal = np.array([normal[0], normal[1], 0.0]) / np.linalg.norm(normal[:2])
    centre = palm + horizontal * (radius + 0.018)
    height = float(palm[2] - TABLE_TOP + 0.08)
    start = [float(centre[0]), float(centre[1]), TABLE_TOP]
    target = [start[0] + shift[0], start[1] + shift[1], TABLE_TOP]
    obj = {"id": "can", "category": "can", "shape": {"type": "cylinder", "radius": radius, "height": height},
           "position": start, "rotation": [1, 0, 0, 0]}  # fmt: skip
    scene = Scene.model_validate(scene_dict([obj]))
    T_wrist = transform_of_joint(posed, SMPLX_JOINT_NAMES.index("right_wrist"))[0].double().numpy()
    T_ow = invert_T(T_from_pose(start, [1, 0, 0, 0])) @ T_wrist
    T_place = T_from_pose(target, [1, 0, 0, 0]) @ T_ow
    local = kin.local_rotmats(grasp)
    res = solve_chain(
        kin, local, grasp.transl, arm_chain("right"), torch.as_tensor(T_place[None, :3, 3], dtype=torch.float32),
        torch.as_tensor(T_place[None, :3, :3], dtype=torch.float32), iters=12,
    )  # fmt: skip
    place = grasp.clone()
    place.body_pose = rotmats_to_pose(res.local, kin.hand_mean)["body_pose"]
    grounding = {"program": "can = locate('can')", "steps": [{
        "object": "can", "relation": "on", "reference": "table", "region": None,
        "start_pose": {"position": start, "rotation": [1, 0, 0, 0]},
        "target_pose": {"position": target, "rotation": [1, 0, 0, 0]}}]}  # fmt: skip
    doc = keyframe_document([rest, grasp, place], grounding, [("can", "right")])
    return scene, grounding, doc


def keyframe_document(poses: list[BodyParams], grounding: dict, steps: list[tuple[str, str]]) -> Motion:
    """A ``favor.motion/v1`` of 3 frames per step from ``poses`` (start, grasp, place per step)."""
    params = BodyParams.cat(poses)
    n = params.batch_size
    objects = {}
    for i, (oid, _hand) in enumerate(steps):
        step = grounding["steps"][i]
        pos0, q0 = step["start_pose"]["position"], step["start_pose"]["rotation"]
        pos1, q1 = step["target_pose"]["position"], step["target_pose"]["rotation"]
        objects[oid] = {"position": [pos1 if f >= 3 * i + 2 else pos0 for f in range(n)],
                        "rotation": [q1 if f >= 3 * i + 2 else q0 for f in range(n)]}  # fmt: skip
    events = [e for i, (oid, hand) in enumerate(steps) for e in (
        {"frame": 3 * i + 1, "type": "grasp", "object": oid, "hand": hand},
        {"frame": 3 * i + 2, "type": "release", "object": oid, "hand": hand})]  # fmt: skip
    return Motion.model_validate({
        "schema": "favor.motion/v1", "fps": 30, "num_frames": n,
        "body": {"model": "mannequin", "betas": [0.0] * 10},
        "frames": params.to_frames(), "objects": objects, "events": events, "grounding": grounding,
    })  # fmt: skip


def object_pose(motion: Motion, oid: str, frame: int) -> np.ndarray:
    tr = motion.objects[oid]
    return T_from_pose(tr.position[frame], tr.rotation[frame])


__all__ = ["keyframe_document", "make_case", "object_pose", "pose_from_T", "scene_dict"]
