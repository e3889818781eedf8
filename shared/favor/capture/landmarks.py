"""Named body-surface landmarks, defined on the skeleton and resolved on any body model's skin.

A marker map (:mod:`favor.capture.markers`) says which landmark each capture marker sits on; the
fit and the synthetic captures need that landmark as one skin vertex of the body model.  A landmark
here is mesh-independent: a *probe* in the SMPL-X canonical frame (y up, the body faces +z, its left
is +x, metres) made of

- an origin: a point on a bone, ``lerp(joint_a, joint_b, t)``, plus a small offset in metres (scaled
  by the body's stature over 1.72 m, the mannequin's),
- a direction pointing out of the body towards the bony point (e.g. "front, a bit to the left"),
- the segment: the joints whose skin may hold it (so a probe for the medial knee never lands on the
  other leg).

Resolution (:func:`landmark_vertices`) takes the body's bind-pose skin (neutral shape, zero pose) and
keeps the segment's vertices (dominant skin weight on one of those joints) whose distance from the
probe's ray is under 1.5 cm (widened up to 12 cm until one qualifies); of those, the vertex farthest
along the ray, i.e. the outer skin the ray meets.  Bind poses follow SMPL-X's T-pose: arms along
+-x with the palms down, so an arm's lateral side (epicondyle, deltoid) faces up (+y), the elbow pit
and the thumb side face the front (+z).

Left-side landmarks are written once and mirrored (x -> -x, left <-> right joints) for the right
side; their names start with ``left_`` / ``right_``.  The vocabulary, :data:`LANDMARKS`, covers the
common clinical marker sets (Vicon Plug-in Gait, the ISB-style Qualisys names, cluster sets).
"""

from __future__ import annotations

import difflib
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from favor.body.base import SMPLX_JOINT_NAMES, BodyModel
from favor.errors import FavorError

REFERENCE_STATURE_M = 1.72
"""Stature the probe offsets are written for (the mannequin's bind-pose height)."""
RAY_RADIUS_M = (0.015, 0.03, 0.06, 0.12)
"""Radii tried in turn around a probe's ray until a segment vertex lies within one."""

_UP = 1


@dataclass(frozen=True)
class Landmark:
    """One body-surface landmark as a probe in the canonical frame.

    Attributes:
        name: the vocabulary name (``left_asis``, ``c7``).
        description: anatomical meaning, for the docs and error messages.
        joint_a, joint_b, t: the probe's origin lies at ``lerp(joint_a, joint_b, t)`` (SMPL-X names).
        offset_m: ``(3,)`` added to the origin, metres for a 1.72 m body, canonical axes.
        direction: ``(3,)`` out of the body towards the landmark, canonical axes (normalised on use).
        segment: SMPL-X joints whose skin may carry the landmark.
    """

    name: str
    description: str
    joint_a: str
    joint_b: str
    t: float
    offset_m: tuple[float, float, float]
    direction: tuple[float, float, float]
    segment: tuple[str, ...]

    def mirrored(self) -> Landmark:
        """The same landmark on the other side of the body (x negated, left <-> right)."""
        return Landmark(
            name=_swap_side(self.name),
            description=_swap_side(self.description),
            joint_a=_swap_side(self.joint_a),
            joint_b=_swap_side(self.joint_b),
            t=self.t,
            offset_m=(-self.offset_m[0], self.offset_m[1], self.offset_m[2]),
            direction=(-self.direction[0], self.direction[1], self.direction[2]),
            segment=tuple(_swap_side(j) for j in self.segment),
        )


def _swap_side(text: str) -> str:
    return text.replace("left", "\0").replace("right", "left").replace("\0", "right")


def _lm(
    name: str,
    description: str,
    origin: str | tuple[str, str, float],
    direction: tuple[float, float, float],
    segment: tuple[str, ...],
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Landmark:
    a, b, t = (origin, origin, 0.0) if isinstance(origin, str) else origin
    return Landmark(name, description, a, b, float(t), offset, direction, segment)


_TRUNK = ("spine1", "spine2", "spine3", "neck", "left_collar", "right_collar")
_CHEST = ("spine2", "spine3", "left_collar", "right_collar")
_PELVIS = ("pelvis", "spine1", "left_hip", "right_hip")
_HEAD = ("head", "neck")

# Midline landmarks (one of each).
_MIDLINE: tuple[Landmark, ...] = (
    _lm("head_top", "vertex (top) of the head", "head", (0, 1, 0), _HEAD),
    _lm("c7", "7th cervical spinous process, base of the neck at the back", "neck", (0, 0.2, -1), _TRUNK,
        (0, -0.02, 0)),
    _lm("t1", "1st thoracic spinous process", "neck", (0, 0.1, -1), _TRUNK, (0, -0.045, 0)),
    _lm("t8", "8th thoracic spinous process", "neck", (0, 0, -1), _TRUNK, (0, -0.19, 0)),
    _lm("t10", "10th thoracic spinous process, mid back", "neck", (0, 0, -1), _TRUNK, (0, -0.24, 0)),
    _lm("jugular_notch", "suprasternal (jugular) notch, top of the sternum (PiG CLAV)", "neck", (0, 0, 1), _TRUNK,
        (0, -0.045, 0)),
    _lm("sternum", "middle of the sternum body", "neck", (0, 0, 1), _CHEST, (0, -0.13, 0)),
    _lm("xiphoid", "xiphoid process, bottom of the sternum (PiG STRN)", "neck", (0, 0, 1), _CHEST, (0, -0.21, 0)),
    _lm("sacrum", "sacrum, midway between the PSIS", "pelvis", (0, 0.1, -1), _PELVIS, (0, 0.02, 0)),
    _lm("navel", "umbilicus", "spine1", (0, 0, 1), (*_PELVIS, "spine2")),
)  # fmt: skip

_ARM = ("left_shoulder", "left_elbow")
_FOREARM = ("left_elbow", "left_wrist")
_HAND = ("left_wrist", "left_index1", "left_middle1", "left_ring1", "left_pinky1", "left_thumb1")
_SHOULDER = ("left_collar", "left_shoulder", "spine3")
_THIGH = ("left_hip", "left_knee")
_SHANK = ("left_knee", "left_ankle")
_FOOT = ("left_ankle", "left_foot")

# Left-side landmarks; each is mirrored to the right.
_LEFT: tuple[Landmark, ...] = (
    # head
    _lm("left_head_front", "front of the head, left temple (PiG LFHD)", "head", (0.8, 0.15, 1), _HEAD, (0, 0.03, 0)),
    _lm("left_head_back", "back of the head, left (PiG LBHD)", "head", (0.8, 0.15, -1), _HEAD, (0, 0.03, 0)),
    # trunk and shoulder girdle
    _lm("left_chest", "left side of the sternum, at the 3rd rib", "neck", (0.2, 0, 1), _CHEST, (0.05, -0.12, 0)),
    _lm("left_sternoclavicular", "left sternoclavicular joint", "neck", (0.2, 0, 1), _TRUNK, (0.03, -0.05, 0)),
    _lm("left_manubrium", "left edge of the manubrium, beside the jugular notch", "neck", (0.1, 0, 1), _TRUNK,
        (0.015, -0.06, 0)),
    _lm("left_clavicle_medial", "medial third of the left clavicle", ("neck", "left_shoulder", 0.3), (0, 0.4, 1),
        _SHOULDER, (0, -0.03, 0)),
    _lm("left_clavicle", "middle of the left clavicle", ("neck", "left_shoulder", 0.5), (0, 0.5, 1), _SHOULDER,
        (0, -0.02, 0)),
    _lm("left_clavicle_back", "top-back edge of the middle of the left clavicle", ("neck", "left_shoulder", 0.5),
        (0, 1, -0.3), _SHOULDER, (0, -0.02, 0)),
    _lm("left_clavicle_lateral", "lateral third of the left clavicle", ("neck", "left_shoulder", 0.75), (0, 0.6, 1),
        _SHOULDER, (0, -0.01, 0)),
    _lm("left_acromioclavicular", "left acromioclavicular joint", "left_shoulder", (0, 1, 0.3), _SHOULDER,
        (-0.03, 0, 0)),
    _lm("left_acromion", "tip of the left acromion, top of the shoulder (PiG LSHO)", "left_shoulder", (0.3, 1, 0),
        _SHOULDER + _ARM),
    _lm("left_coracoid", "left coracoid process, front of the shoulder", "left_shoulder", (0, 0, 1), _SHOULDER,
        (-0.04, -0.02, 0)),
    _lm("left_scapula_acromial_angle", "acromial angle of the left scapula", "left_shoulder", (0, 0.6, -1),
        _SHOULDER + _ARM, (-0.02, 0, 0)),
    _lm("left_scapula_spine_root", "root of the left scapular spine", "neck", (0, 0, -1), _TRUNK, (0.08, -0.10, 0)),
    _lm("left_scapula_spine_lateral", "lateral part of the left scapular spine", "left_shoulder", (0, 0.5, -1),
        _SHOULDER, (-0.06, -0.01, 0)),
    _lm("left_scapula_spine_middle", "middle of the left scapular spine", "neck", (0, 0.3, -1), _TRUNK,
        (0.12, -0.07, 0)),
    _lm("left_scapula_superior", "superior angle of the left scapula", "neck", (0, 0.2, -1), _TRUNK, (0.07, -0.05, 0)),
    _lm("left_scapula_inferior", "inferior angle of the left scapula", "neck", (0, 0, -1), _TRUNK, (0.09, -0.20, 0)),
    _lm("left_scapula", "middle of the left scapula (PiG LBAK)", "neck", (0, 0, -1), _TRUNK, (0.10, -0.13, 0)),
    # arm
    _lm("left_deltoid", "left deltoid tuberosity, outer upper arm", ("left_shoulder", "left_elbow", 0.3), (0, 1, 0),
        _ARM),
    _lm("left_upper_arm", "lateral left upper arm, lower half (PiG LUPA)", ("left_shoulder", "left_elbow", 0.6),
        (0, 1, -0.3), _ARM),
    _lm("left_upper_arm_front", "front of the left upper arm (biceps)", ("left_shoulder", "left_elbow", 0.5),
        (0, 0, 1), _ARM),
    _lm("left_upper_arm_back", "back of the left upper arm (triceps)", ("left_shoulder", "left_elbow", 0.5),
        (0, 0, -1), _ARM),
    _lm("left_upper_arm_back_lower", "back of the left upper arm above the elbow",
        ("left_shoulder", "left_elbow", 0.75), (0, 0, -1), _ARM),
    _lm("left_upper_arm_medial", "medial left upper arm, middle", ("left_shoulder", "left_elbow", 0.6),
        (0, -1, 0.3), _ARM),
    _lm("left_elbow_lateral", "lateral epicondyle of the left humerus (PiG LELB)", "left_elbow", (0, 1, 0),
        _ARM + _FOREARM),
    _lm("left_elbow_medial", "medial epicondyle of the left humerus", "left_elbow", (0, -1, 0), _ARM + _FOREARM),
    _lm("left_olecranon", "left olecranon, point of the elbow", "left_elbow", (0, 0, -1), _ARM + _FOREARM),
    _lm("left_forearm", "back of the left forearm, middle (PiG LFRM)", ("left_elbow", "left_wrist", 0.5),
        (0, 1, 0), _FOREARM),
    _lm("left_forearm_front", "front of the left forearm, middle", ("left_elbow", "left_wrist", 0.5), (0, -0.3, 1),
        _FOREARM),
    _lm("left_forearm_ulnar", "ulnar side of the left forearm, middle", ("left_elbow", "left_wrist", 0.5),
        (0, 0, -1), _FOREARM),
    _lm("left_forearm_radial", "radial (thumb) side of the left forearm, middle", ("left_elbow", "left_wrist", 0.5),
        (0, 0.3, 1), _FOREARM),
    _lm("left_forearm_proximal", "back of the left forearm just below the elbow", ("left_elbow", "left_wrist", 0.15),
        (0, 1, -0.3), _FOREARM),
    _lm("left_radial_styloid", "left radial styloid, thumb side of the wrist (PiG LWRA)", "left_wrist", (0, 0, 1),
        _FOREARM + _HAND, (-0.01, 0, 0)),
    _lm("left_radial_styloid_proximal", "radial edge of the left forearm 4 cm above the styloid",
        ("left_wrist", "left_elbow", 0.15), (0, 0.2, 1), _FOREARM),
    _lm("left_ulnar_styloid", "left ulnar styloid, little-finger side of the wrist (PiG LWRB)", "left_wrist",
        (0, 0.2, -1), _FOREARM + _HAND, (-0.01, 0, 0)),
    _lm("left_wrist_dorsal", "back of the left wrist, between the styloids", "left_wrist", (0, 1, 0),
        _FOREARM + _HAND),
    # hand
    _lm("left_hand_back", "back of the left hand, middle", ("left_wrist", "left_middle1", 0.5), (0, 1, 0), _HAND),
    _lm("left_hand_middle", "back of the left hand below the middle knuckle (PiG LFIN)",
        ("left_wrist", "left_middle1", 0.85), (0, 1, 0), _HAND),
    _lm("left_index_metacarpal", "head of the left 2nd metacarpal, index knuckle", "left_index1", (0, 1, 0.4),
        (*_HAND, "left_index2")),
    _lm("left_pinky_metacarpal", "head of the left 5th metacarpal, little-finger knuckle", "left_pinky1",
        (0, 0.6, -1), (*_HAND, "left_pinky2")),
    _lm("left_hand_ulnar", "little-finger edge of the left hand, middle", ("left_wrist", "left_pinky1", 0.5),
        (0, 0.3, -1), _HAND),
    _lm("left_hand_radial", "thumb-side edge of the left hand at the 2nd metacarpal",
        ("left_wrist", "left_index1", 0.5), (0, 0.5, 1), _HAND),
    _lm("left_palm", "centre of the left palm", ("left_wrist", "left_middle1", 0.5), (0, -1, 0), _HAND),
    _lm("left_thumb_tip", "tip of the left thumb", "left_thumb3", (0.3, 0, 1), ("left_thumb3",)),
    _lm("left_index_tip", "tip of the left index finger", "left_index3", (1, 0, 0), ("left_index3",)),
    # pelvis and hip
    _lm("left_asis", "left anterior superior iliac spine (PiG LASI)", "pelvis", (0.2, 0.05, 1), _PELVIS,
        (0.11, 0.03, 0)),
    _lm("left_psis", "left posterior superior iliac spine (PiG LPSI)", "pelvis", (0, 0.1, -1), _PELVIS,
        (0.045, 0.04, 0)),
    _lm("left_iliac_crest", "top of the left iliac crest, side of the waist", "pelvis", (1, 0.3, 0), _PELVIS,
        (0.08, 0.09, 0)),
    _lm("left_iliac_crest_posterior", "back of the left iliac crest, between the PSIS and the side", "pelvis",
        (0.6, 0, -0.8), _PELVIS, (0.06, 0.04, 0)),
    _lm("left_greater_trochanter", "left greater trochanter, side of the hip", "left_hip", (1, 0, 0),
        _PELVIS + _THIGH, (0, -0.03, 0)),
    # thigh and knee
    _lm("left_thigh", "lateral left thigh, lower third (PiG LTHI)", ("left_hip", "left_knee", 0.6), (1, 0, 0.3),
        _THIGH),
    _lm("left_thigh_front", "front of the left thigh, middle", ("left_hip", "left_knee", 0.5), (0, 0, 1), _THIGH),
    _lm("left_thigh_back", "back of the left thigh, middle", ("left_hip", "left_knee", 0.5), (0, 0, -1), _THIGH),
    _lm("left_thigh_lateral_upper", "lateral left thigh, upper half (cluster)", ("left_hip", "left_knee", 0.5),
        (1, 0, -0.2), _THIGH),
    _lm("left_thigh_anterolateral_upper", "front-lateral left thigh, upper half (cluster)",
        ("left_hip", "left_knee", 0.5), (0.8, 0, 0.8), _THIGH),
    _lm("left_thigh_lateral_lower", "lateral left thigh, lower half (cluster)", ("left_hip", "left_knee", 0.72),
        (1, 0, -0.2), _THIGH),
    _lm("left_thigh_anterolateral_lower", "front-lateral left thigh, lower half (cluster)",
        ("left_hip", "left_knee", 0.72), (0.8, 0, 0.8), _THIGH),
    _lm("left_knee_lateral", "lateral epicondyle of the left femur (PiG LKNE)", "left_knee", (1, 0, 0),
        _THIGH + _SHANK),
    _lm("left_knee_medial", "medial epicondyle of the left femur", "left_knee", (-1, 0, 0), _THIGH + _SHANK),
    _lm("left_patella", "left patella, front of the knee", "left_knee", (0, 0, 1), _THIGH + _SHANK, (0, 0.02, 0)),
    # shank and ankle
    _lm("left_fibula_head", "head of the left fibula", ("left_knee", "left_ankle", 0.12), (1, 0, -0.4), _SHANK),
    _lm("left_tibial_tuberosity", "left tibial tuberosity, below the knee cap", ("left_knee", "left_ankle", 0.15),
        (0, 0, 1), _SHANK),
    _lm("left_shank", "lateral left shank, lower third (PiG LTIB)", ("left_knee", "left_ankle", 0.6), (1, 0, 0.2),
        _SHANK),
    _lm("left_shank_front", "front of the left shin, middle", ("left_knee", "left_ankle", 0.5), (0, 0, 1), _SHANK),
    _lm("left_calf", "back of the left calf", ("left_knee", "left_ankle", 0.35), (0, 0, -1), _SHANK),
    _lm("left_shank_lateral_upper", "lateral left shank, upper half (cluster)", ("left_knee", "left_ankle", 0.36),
        (1, 0, -0.2), _SHANK),
    _lm("left_shank_anterolateral_upper", "front-lateral left shank, upper half (cluster)",
        ("left_knee", "left_ankle", 0.45), (0.8, 0, 0.8), _SHANK),
    _lm("left_shank_lateral_lower", "lateral left shank, lower half (cluster)", ("left_knee", "left_ankle", 0.55),
        (1, 0, -0.2), _SHANK),
    _lm("left_shank_anterolateral_lower", "front-lateral left shank, lower half (cluster)",
        ("left_knee", "left_ankle", 0.67), (0.8, 0, 0.8), _SHANK),
    _lm("left_malleolus_lateral", "left lateral malleolus (PiG LANK)", "left_ankle", (1, 0, 0), _SHANK + _FOOT),
    _lm("left_malleolus_medial", "left medial malleolus", "left_ankle", (-1, 0, 0), _SHANK + _FOOT),
    # foot
    _lm("left_heel", "back of the left heel, calcaneus (PiG LHEE)", "left_ankle", (0, -0.4, -1), _FOOT,
        (0, -0.04, 0)),
    _lm("left_foot_dorsum", "top of the left foot, mid-foot", ("left_ankle", "left_foot", 0.5), (0, 1, 0), _FOOT),
    _lm("left_foot_lateral", "outer side of the left foot below the malleolus", ("left_ankle", "left_foot", 0.3),
        (1, -0.5, 0), _FOOT, (0, -0.02, 0)),
    _lm("left_toe", "top of the left 2nd metatarsal head (PiG LTOE)", "left_foot", (0, 1, 0.2), _FOOT),
    _lm("left_toe_tip", "tip of the left big toe", "left_foot", (-0.2, 0, 1), _FOOT),
    _lm("left_metatarsal1", "head of the left 1st metatarsal, inner side of the forefoot", "left_foot", (-1, 0.2, 0),
        _FOOT, (0, 0, -0.01)),
    _lm("left_metatarsal5", "head of the left 5th metatarsal, outer side of the forefoot", "left_foot", (1, 0.2, 0),
        _FOOT, (0, 0, -0.03)),
)  # fmt: skip

LANDMARKS: dict[str, Landmark] = {lm.name: lm for lm in (*_MIDLINE, *_LEFT, *(lm.mirrored() for lm in _LEFT))}
"""Every landmark by name: midline ones, and each ``left_*`` with its mirrored ``right_*``."""

_CACHE: dict[str, dict[str, int]] = {}
_CACHE_LOCK = threading.Lock()


def unknown_landmark(name: str) -> FavorError:
    """The ``unknown-landmark`` error for ``name``, listing the closest vocabulary names."""
    close = difflib.get_close_matches(name.lower(), list(LANDMARKS), n=5, cutoff=0.4)
    hint = f"; did you mean {', '.join(close)}?" if close else f"; {len(LANDMARKS)} names exist (docs/ingest.md)"
    return FavorError(
        "unknown-landmark", f"unknown landmark {name!r}{hint}", 422, "Unknown landmark", extra={"closest": close}
    )


def _stature(verts: np.ndarray) -> float:
    return float(np.ptp(verts[:, _UP]))


def resolve_landmark(
    landmark: Landmark, verts: np.ndarray, joints: np.ndarray, dominant: np.ndarray, scale: float
) -> int:
    """The skin vertex of ``landmark`` on bind-pose ``verts (V, 3)`` / ``joints (55, 3)`` (canonical frame).

    Args:
        dominant: ``(V,)`` int the joint with the largest skin weight at each vertex.
        scale: stature / :data:`REFERENCE_STATURE_M`, applied to the probe's offset.
    """
    a = joints[SMPLX_JOINT_NAMES.index(landmark.joint_a)]
    b = joints[SMPLX_JOINT_NAMES.index(landmark.joint_b)]
    origin = a + landmark.t * (b - a) + scale * np.asarray(landmark.offset_m)
    direction = np.asarray(landmark.direction, dtype=np.float64)
    direction /= np.linalg.norm(direction)
    segment = np.isin(dominant, [SMPLX_JOINT_NAMES.index(j) for j in landmark.segment])
    candidates = np.flatnonzero(segment) if segment.any() else np.arange(len(verts))
    rel = verts[candidates] - origin
    along = rel @ direction
    perp = np.linalg.norm(rel - along[:, None] * direction, axis=1)
    for radius in RAY_RADIUS_M:
        hit = (perp <= radius * scale) & (along > 0)
        if hit.any():
            inside = np.flatnonzero(hit)
            return int(candidates[inside[np.argmax(along[inside])]])
    # no vertex near the ray (a body without that segment's skin): the best compromise
    return int(candidates[np.argmax(along - 2.0 * perp)])


def _resolve_all(body: BodyModel) -> dict[str, int]:
    verts = np.asarray(body.template_vertices, dtype=np.float64)
    joints = np.asarray(body.template_joints, dtype=np.float64)
    dominant = np.argmax(np.asarray(body.skin_weights), axis=1)
    scale = _stature(verts) / REFERENCE_STATURE_M
    return {name: resolve_landmark(lm, verts, joints, dominant, scale) for name, lm in LANDMARKS.items()}


def landmark_vertices(body: BodyModel, names: Sequence[str]) -> np.ndarray:
    """``(M,)`` int64 skin vertex ids of landmarks ``names`` on ``body`` (cached per ``body.cache_key``).

    Names are matched case-insensitively.

    Raises:
        FavorError: ``unknown-landmark`` (422) for a name outside :data:`LANDMARKS`, with the closest names.
    """
    wanted = [str(n).lower() for n in names]
    for name in wanted:
        if name not in LANDMARKS:
            raise unknown_landmark(name)
    with _CACHE_LOCK:
        table = _CACHE.get(body.cache_key)
        if table is None:
            table = _resolve_all(body)
            _CACHE[body.cache_key] = table
    return np.asarray([table[n] for n in wanted], dtype=np.int64)
