"""Anatomical joint limits per SMPL-X joint, as a box on the axis-angle components.

Source and convention: the clinical normal active ranges of motion of the American Academy of
Orthopaedic Surgeons (AAOS, *Joint Motion: Method of Measuring and Recording*, 1965, as tabulated
by Norkin & White, *Measurement of Joint Motion: A Guide to Goniometry*), measured in the
*neutral-zero method*: each motion in degrees from the anatomical position, in the plane named by
the motion (flexion/extension: sagittal, abduction/adduction: frontal, rotations: about the
segment's long axis).

Mapping to the SMPL-X axis-angle layout.  Every joint's bind frame is the canonical frame (y up,
the body facing +z, its left +x), so component x of a joint's axis-angle is a rotation about the
body's left-right axis, y about the vertical and z about the forward axis, whatever the segment's
direction.  For each joint the table below names which anatomical motion each component is and
with which sign, for the *left* side; the right side is its mirror image (the axis-angle of a
mirrored rotation is ``(r_x, -r_y, -r_z)``), so the right joint's x range is the left's and its y
and z ranges are the left's negated and swapped.  Signs follow from the skeleton (tests pose the
body model and check each direction):

- legs (along -y): hip x -120 (flexion) .. +30 (extension), hip z -30 (adduction) .. +45
  (abduction), hip y -45 .. +45 (internal .. external rotation); knee x 0 .. +135 (flexion moves
  the shank back); ankle x -20 (dorsiflexion) .. +50 (plantarflexion), z -35 (inversion) .. +15
  (eversion), y -20 (forefoot adduction) .. +10 (abduction); the ``foot`` joint is the toes'
  metatarsophalangeal joint: x -70 (extension) .. +45 (flexion).
- spine (``spine1-3``): the thoracolumbar range (flexion 80, extension 25, lateral flexion 35,
  rotation 45) split evenly over the three joints; flexion is +x.  ``neck`` and ``head``: the
  cervical range (flexion 45, extension 45, lateral flexion 45, rotation 60) split over the two.
- arms (along +x for the left side).  SMPL-X's zero pose is a T-pose, i.e. the shoulder already
  abducted 90 degrees with the palm down, so the shoulder's ranges are the clinical ones moved to
  that zero: z -120 .. +90 (down to the side and 30 across, up to full abduction 180), y -135
  (horizontal adduction, forward) .. +45 (horizontal abduction), x -90 (external) .. +70
  (internal rotation).  The ``collar`` is the sternoclavicular joint (the shoulder girdle):
  z -10 (depression) .. +40 (elevation), y -20 (protraction) .. +25 (retraction), x -45 (posterior
  axial rotation) .. +10.  Elbow y -150 (flexion) .. 0 and x -90 .. +90 (forearm pronation /
  supination, 80 each, around the T-pose's palm-down mid position).  Wrist z -80 (flexion) .. +70
  (extension), y -20 (radial) .. +30 (ulnar deviation).
- fingers (left hand along +x, palm down; flexion is -z): MCP (``*1``) z -90 .. +45
  (hyperextension), y -20 .. +20 (abduction); PIP (``*2``) z -100 .. 0; DIP (``*3``) z -90 .. +10.
  The thumb's axes are oblique to the canonical ones, so its box is centred on SMPL-X's mean hand
  with half of the clinical arc (CMC flexion + extension + abduction 105 -> +-40 per component,
  MCP 50 -> +-30, IP flexion + hyperextension 100 -> +-50).

Components that are not a clinical degree of freedom (the elbow's and knee's off-hinge axes, the
finger segments' twist) get a small slack instead of zero: an axis-angle box is only an
approximation of the joint's cone, and SMPL-X's spread fingers have hinge axes up to ~25 degrees
off the canonical z, so part of their flexion reads as twist (the mean hand's pinky MCP has 26
degrees of x).  The pelvis's rotation is ``global_orient`` (world frame), the jaw and eyes are
kept loose: they are not limited here (``(-pi, pi)``, jaw and eyes a generous box).

Limits are on the *absolute* pose: hand rows include the model's mean hand
(:func:`absolute_full_pose`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from favor.body.base import SMPLX_JOINT_NAMES, BodyParams
from favor.body.regions import JointLimits

AnatomicalRange = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
"""(x, y, z) component ranges in degrees."""

SOURCE = (
    "AAOS 1965 normal active ranges of motion (as tabulated by Norkin & White), neutral-zero method, "
    "mapped to the SMPL-X axis-angle components (favor.body.limits)"
)

_FINGER_TWIST = 30.0
_OFF_HINGE = 15.0

LEFT_AND_MIDLINE: dict[str, AnatomicalRange] = {
    "left_hip": ((-120.0, 30.0), (-45.0, 45.0), (-30.0, 45.0)),
    "left_knee": ((0.0, 135.0), (-30.0, 30.0), (-_OFF_HINGE, _OFF_HINGE)),
    "left_ankle": ((-20.0, 50.0), (-20.0, 10.0), (-35.0, 15.0)),
    "left_foot": ((-70.0, 45.0), (-10.0, 10.0), (-10.0, 10.0)),
    "spine1": ((-25.0 / 3, 80.0 / 3), (-15.0, 15.0), (-35.0 / 3, 35.0 / 3)),
    "spine2": ((-25.0 / 3, 80.0 / 3), (-15.0, 15.0), (-35.0 / 3, 35.0 / 3)),
    "spine3": ((-25.0 / 3, 80.0 / 3), (-15.0, 15.0), (-35.0 / 3, 35.0 / 3)),
    "neck": ((-22.5, 22.5), (-30.0, 30.0), (-22.5, 22.5)),
    "head": ((-22.5, 22.5), (-30.0, 30.0), (-22.5, 22.5)),
    "left_collar": ((-45.0, 10.0), (-20.0, 25.0), (-10.0, 40.0)),
    "left_shoulder": ((-90.0, 70.0), (-135.0, 45.0), (-120.0, 90.0)),
    "left_elbow": ((-90.0, 90.0), (-150.0, 0.0), (-_OFF_HINGE, _OFF_HINGE)),
    "left_wrist": ((-45.0, 45.0), (-20.0, 30.0), (-80.0, 70.0)),
    "jaw": ((-5.0, 30.0), (-10.0, 10.0), (-10.0, 10.0)),
    "left_eye_smplhf": ((-30.0, 30.0), (-30.0, 30.0), (-10.0, 10.0)),
}
"""Ranges of the left-side and midline joints (degrees, see the module docstring); fingers below."""

FINGER_FLEXION: dict[int, tuple[tuple[float, float], tuple[float, float]]] = {
    1: ((-90.0, 45.0), (-20.0, 20.0)),
    2: ((-100.0, 0.0), (-_OFF_HINGE, _OFF_HINGE)),
    3: ((-90.0, 10.0), (-_OFF_HINGE, _OFF_HINGE)),
}
"""Left index/middle/ring/pinky segment ``k``: (z flexion range, y range), degrees; x is +-30."""

THUMB_HALF_ARC = {1: 40.0, 2: 30.0, 3: 50.0}
"""Thumb segment ``k``: degrees either side of the mean hand on every component."""


def _mirror(r: AnatomicalRange) -> AnatomicalRange:
    (xl, xh), (yl, yh), (zl, zh) = r
    return ((xl, xh), (-yh, -yl), (-zh, -zl))


@lru_cache(maxsize=8)
def _degrees(hand_mean_key: bytes) -> tuple[np.ndarray, np.ndarray]:
    hand_mean = np.frombuffer(hand_mean_key, dtype=np.float64).reshape(30, 3)
    lower = np.full((55, 3), -180.0)
    upper = np.full((55, 3), 180.0)
    table = dict(LEFT_AND_MIDLINE)
    for name, joint_range in LEFT_AND_MIDLINE.items():
        if name.startswith("left_"):
            table["right_" + name[5:]] = _mirror(joint_range)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        for finger in ("index", "middle", "ring", "pinky"):
            for k, (flex, spread) in FINGER_FLEXION.items():
                r: AnatomicalRange = ((-_FINGER_TWIST, _FINGER_TWIST), spread, flex)
                table[f"{side}_{finger}{k}"] = r if sign > 0 else _mirror(r)
    for name, (x, y, z) in table.items():
        j = SMPLX_JOINT_NAMES.index(name)
        lower[j] = (x[0], y[0], z[0])
        upper[j] = (x[1], y[1], z[1])
    for offset, side in ((0, "left"), (15, "right")):
        for k, half in THUMB_HALF_ARC.items():
            row = offset + 12 + (k - 1)  # thumb rows 12..14 of each hand's 15
            mean = np.degrees(hand_mean[row])
            j = SMPLX_JOINT_NAMES.index(f"{side}_thumb{k}")
            lower[j], upper[j] = mean - half, mean + half
    return np.radians(lower), np.radians(upper)


def anatomical_limits(hand_mean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(55, 3)`` lower and upper radians of the anatomical table for a model with ``(30, 3)`` ``hand_mean``."""
    key = np.ascontiguousarray(np.asarray(hand_mean, dtype=np.float64).reshape(30, 3)).tobytes()
    lower, upper = _degrees(key)
    return lower.copy(), upper.copy()


def absolute_full_pose(params: BodyParams, hand_mean: np.ndarray | torch.Tensor) -> torch.Tensor:
    """``(B, 55, 3)`` axis-angles with the mean hand added to the hand rows (what the limits bound)."""
    pose = params.full_pose()
    mean = torch.as_tensor(np.asarray(hand_mean), dtype=pose.dtype, device=pose.device).reshape(30, 3)
    return torch.cat([pose[:, :25], pose[:, 25:] + mean], dim=1)


def anatomical_joint_limits(hand_mean: np.ndarray) -> JointLimits:
    """The anatomical table as :class:`~favor.body.regions.JointLimits` (absolute poses, radians)."""
    lower, upper = anatomical_limits(hand_mean)
    return JointLimits(SMPLX_JOINT_NAMES, lower, upper, source=SOURCE)
