"""BVH (Biovision hierarchy) of a ``favor.motion/v1``'s body, written with ``bvhio``.

The hierarchy is the 55 SMPL-X joints (names and parents of :mod:`favor.body.base`), each joint's
``OFFSET`` its rest offset from its parent in the body model's rest skeleton for the motion's shape
(:mod:`favor.export.rig`; metres, y up as BVH tools expect).  The root ``pelvis`` has six channels
(``Xposition Yposition Zposition Zrotation Xrotation Yrotation``), every other joint three rotations
in the same intrinsic ZXY order, degrees.  The motion's z-up world is turned to y-up in the root's
channels (``(x, y, z) -> (x, z, -y)``), so a BVH player shows the body upright.  Hand rotations
include the mean hand (absolute finger poses).  Objects and events are not part of BVH.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import torch
from bvhio import BvhContainer, BvhJoint, Pose, writeBvh
from pyglm import glm

from favor.export.rig import Z_UP_TO_Y_UP, Animation, Rig, animation_of, build_rig, motion_body
from favor.geometry import rotations
from favor.schemas.motion import Motion

ROOT_CHANNELS = ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
JOINT_CHANNELS = ["Zrotation", "Xrotation", "Yrotation"]
PRECISION = 6


def _quat(xyzw: np.ndarray) -> glm.quat:
    x, y, z, w = (float(v) for v in xyzw)
    return glm.quat(w, x, y, z)


def _end_site(rig: Rig, j: int) -> glm.vec3:
    """A leaf's end site: half its own bone, continued (2 cm up when the bone has no length)."""
    bone = rig.offsets[j]
    length = float(np.linalg.norm(bone))
    tip = bone * 0.5 if length > 1e-4 else np.array([0.0, 0.02, 0.0])
    return glm.vec3(*(float(v) for v in tip))


def bvh_hierarchy(rig: Rig, anim: Animation) -> BvhJoint:
    """The BVH joint tree with one keyframe per frame (root pose in the y-up frame)."""
    joints = [BvhJoint(name, glm.vec3(*(float(v) for v in rig.offsets[j]))) for j, name in enumerate(rig.names)]
    joints[0].Offset = glm.vec3(0.0, 0.0, 0.0)  # the root's place is its position channels
    for j, parent in enumerate(rig.parents):
        joints[j].Channels = list(ROOT_CHANNELS if parent < 0 else JOINT_CHANNELS)
        if parent >= 0:
            joints[parent].Children.append(joints[j])
    for j, joint in enumerate(joints):
        if not joint.Children:
            joint.EndSite = _end_site(rig, j)
    up = torch.as_tensor(Z_UP_TO_Y_UP)
    R_root = up @ rotations.rotvec_to_rotmat(torch.as_tensor(anim.rotvecs[:, 0]))
    q_root = rotations.rotmat_to_unitquat(R_root).numpy()
    p_root = anim.root_translation @ Z_UP_TO_Y_UP.T
    for t in range(anim.num_frames):
        joints[0].Keyframes.append(Pose(glm.vec3(*(float(v) for v in p_root[t])), _quat(q_root[t])))
        for j in range(1, len(joints)):
            joints[j].Keyframes.append(Pose(glm.vec3(), _quat(anim.quats_xyzw[t, j])))
    return joints[0]


def export_bvh(motion: Motion) -> bytes:
    """The BVH file's bytes (text, ``Frame Time`` = 1 / fps)."""
    model = motion_body(motion)
    rig = build_rig(model, motion.body.betas)
    anim = animation_of(motion, rig, model.hand_mean)
    container = BvhContainer(bvh_hierarchy(rig, anim), anim.num_frames, 1.0 / motion.fps)
    fd, tmp = tempfile.mkstemp(prefix="favor-", suffix=".bvh")
    os.close(fd)
    try:
        writeBvh(tmp, container, PRECISION)
        return Path(tmp).read_bytes()
    finally:
        Path(tmp).unlink(missing_ok=True)
