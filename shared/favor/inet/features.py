"""INET's input and output vectors: one definition, shared by the training windows and the rollout.

Everything is expressed in a *canonical frame* of the current frame ``t``: origin at the pelvis
joint on the floor (z = 0 below it), x and y turned by the body's facing yaw (from the hips, as
:func:`favor.body.facing_yaw`), z up.  In that frame a reach to the left looks the same wherever
the avatar stands, which is most of what makes a small MLP enough.

Input (:data:`INPUT_DIM`), after the paper's list:

- ``history``: the last :data:`HISTORY` frames' pose -- the global orientation (canonical) and the
  21 body joints' local rotations as 6D (first two matrix columns), and the pelvis position;
- ``betas``: the body shape;
- ``vertices`` / ``velocities``: :data:`N_BODY_VERTS` body vertices (a fixed subset of the
  model's collision sample) at ``t`` and their velocities ``(v_t - v_{t-1}) * fps`` (m/s);
- ``goal``: the keyframe's pose, same layout as one history frame (GOAL's MNet sees its goal pose);
- ``hand_offsets``: keyframe hand vertices minus current hand vertices, both hands
  (:data:`N_HAND_VERTS` each);
- ``bps``: the BPS (:mod:`favor.geometry.bps`, :data:`BPS_POINTS` points in a ball of
  :data:`BPS_RADIUS` m centred on the current grasping wrist) of the keyframe's grasping hand;
- ``side``: +1 right hand grasps, -1 left.

Output (:data:`OUTPUT_DIM`): for each of the next :data:`HORIZON` frames the change from frame
``t`` -- 6D differences of the 22 rotations and the pelvis displacement, canonical frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyModel
from favor.geometry import rotations
from favor.geometry.bps import bps_basis, bps_encode
from favor.motion.kinematics import PoseKinematics

HISTORY = 5
"""Frames of pose history in the input."""
HORIZON = 10
"""Frames predicted per step (one chunk of the rollout)."""
BODY_JOINTS = 22
"""Global orientation and the 21 body joints (jaw, eyes and fingers are not predicted)."""
FRAME_DIM = BODY_JOINTS * 6 + 3
N_BODY_VERTS = 48
N_HAND_VERTS = 16
N_CLOUD_VERTS = 64
BPS_POINTS = 128
BPS_RADIUS = 0.6
"""Metres: a ball about the wrist that holds most of a reach's keyframe hand."""
FPS = 30.0
"""The frame rate the models are trained at (the dataset's)."""

INPUT_PARTS = {
    "history": HISTORY * FRAME_DIM,
    "betas": 10,
    "vertices": N_BODY_VERTS * 3,
    "velocities": N_BODY_VERTS * 3,
    "goal": FRAME_DIM,
    "hand_offsets": 2 * N_HAND_VERTS * 3,
    "bps": BPS_POINTS,
    "side": 1,
}
INPUT_DIM = sum(INPUT_PARTS.values())
OUTPUT_DIM = HORIZON * FRAME_DIM
WRISTS = {"left": SMPLX_JOINT_NAMES.index("left_wrist"), "right": SMPLX_JOINT_NAMES.index("right_wrist")}
_HIPS = (SMPLX_JOINT_NAMES.index("left_hip"), SMPLX_JOINT_NAMES.index("right_hip"))


def input_slices() -> dict[str, slice]:
    out, at = {}, 0
    for name, n in INPUT_PARTS.items():
        out[name] = slice(at, at + n)
        at += n
    return out


def _spread(ids: np.ndarray, n: int) -> np.ndarray:
    ids = np.asarray(ids, dtype=np.int64)
    return ids[np.linspace(0, len(ids) - 1, n).round().astype(np.int64)]


@dataclass(frozen=True)
class VertexSets:
    """The vertex subsets INET reads, fixed per body model (evenly spread over its regions)."""

    body: np.ndarray
    hands: tuple[np.ndarray, np.ndarray]
    """Left, right: :data:`N_HAND_VERTS` each."""
    clouds: tuple[np.ndarray, np.ndarray]
    """Left, right: :data:`N_CLOUD_VERTS` each (the BPS cloud)."""

    @classmethod
    def of(cls, model: BodyModel) -> VertexSets:
        r = model.regions
        hand = {s: np.asarray(r.hand(s).vertices) for s in ("left", "right")}
        return cls(
            _spread(r.collision_vertices, N_BODY_VERTS),
            (_spread(hand["left"], N_HAND_VERTS), _spread(hand["right"], N_HAND_VERTS)),
            (_spread(hand["left"], N_CLOUD_VERTS), _spread(hand["right"], N_CLOUD_VERTS)),
        )

    def all(self) -> np.ndarray:
        return np.concatenate([self.body, *self.hands, *self.clouds])


@dataclass
class Posed:
    """What INET reads from posed frames (``B`` frames, world, float32)."""

    local: torch.Tensor
    """``(B, 22, 3, 3)``: global orientation (world) and body joints' local rotations."""
    pelvis: torch.Tensor
    """``(B, 3)``."""
    yaw: torch.Tensor
    """``(B,)`` facing yaw."""
    body: torch.Tensor
    """``(B, N_BODY_VERTS, 3)``."""
    hands: torch.Tensor
    """``(B, 2, N_HAND_VERTS, 3)`` left, right."""
    clouds: torch.Tensor
    """``(B, 2, N_CLOUD_VERTS, 3)``."""
    wrists: torch.Tensor
    """``(B, 2, 3)`` left, right."""

    def index(self, idx: torch.Tensor | slice | int) -> Posed:
        return Posed(*(getattr(self, f)[idx] for f in _POSED_FIELDS))


_POSED_FIELDS = ("local", "pelvis", "yaw", "body", "hands", "clouds", "wrists")


def pose_frames(kin: PoseKinematics, sets: VertexSets, local: torch.Tensor, transl: torch.Tensor) -> Posed:
    """:class:`Posed` of ``(B, 55, 3, 3)`` local rotations and ``(B, 3)`` translations."""
    posed = kin.pose_rotmats(local.to(kin.dtype), transl.to(kin.dtype))
    verts = kin.skin(posed, sets.all())
    nb, nh, nc = N_BODY_VERTS, N_HAND_VERTS, N_CLOUD_VERTS
    hands = torch.stack([verts[:, nb : nb + nh], verts[:, nb + nh : nb + 2 * nh]], dim=1)
    c0 = nb + 2 * nh
    clouds = torch.stack([verts[:, c0 : c0 + nc], verts[:, c0 + nc : c0 + 2 * nc]], dim=1)
    p = posed.positions
    hip = p[:, _HIPS[0]] - p[:, _HIPS[1]]
    yaw = torch.atan2(-hip[:, 0], hip[:, 1])  # forward = hip x up = (hy, -hx)
    return Posed(
        local=local[:, :BODY_JOINTS].to(kin.dtype),
        pelvis=p[:, 0],
        yaw=yaw,
        body=verts[:, :nb],
        hands=hands,
        clouds=clouds,
        wrists=torch.stack([p[:, WRISTS["left"]], p[:, WRISTS["right"]]], dim=1),
    )


def rot_z(yaw: torch.Tensor) -> torch.Tensor:
    """``(B, 3, 3)`` rotations about z."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    z, o = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([c, -s, z, s, c, z, z, z, o], dim=-1).reshape(*yaw.shape, 3, 3)


def to_6d(R: torch.Tensor) -> torch.Tensor:
    """``(..., 6)`` first two columns of ``(..., 3, 3)``."""
    return R[..., :, :2].reshape(*R.shape[:-2], 6)


def from_6d(x: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotations nearest the 6D ``(..., 6)`` (Gram-Schmidt)."""
    return rotations.special_gramschmidt(x.reshape(*x.shape[:-1], 3, 2))


@dataclass
class Frame:
    """The canonical frame of each of ``B`` current frames: ``x_c = R^T (x - origin)``."""

    R: torch.Tensor
    """``(B, 3, 3)``."""
    origin: torch.Tensor
    """``(B, 3)``."""

    @classmethod
    def at(cls, current: Posed, jitter: torch.Tensor | None = None) -> Frame:
        yaw = current.yaw if jitter is None else current.yaw + jitter
        origin = current.pelvis.clone()
        origin[:, 2] = 0.0
        return cls(rot_z(yaw), origin)

    def points(self, x: torch.Tensor) -> torch.Tensor:
        """World points ``(B, ..., 3)`` into the frame."""
        shape = x.shape
        flat = x.reshape(shape[0], -1, 3) - self.origin[:, None]
        return (flat @ self.R).reshape(shape)

    def vectors(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        return (x.reshape(shape[0], -1, 3) @ self.R).reshape(shape)


def _frame_vec(frame: Frame, local: torch.Tensor, pelvis: torch.Tensor) -> torch.Tensor:
    """``(B, K, FRAME_DIM)`` of ``(B, K, 22, 3, 3)`` rotations and ``(B, K, 3)`` world pelvis positions."""
    glob = frame.R.transpose(-1, -2)[:, None] @ local[:, :, 0]
    rots = torch.cat([glob[:, :, None], local[:, :, 1:]], dim=2)
    return torch.cat([to_6d(rots).flatten(2), frame.points(pelvis)], dim=-1)


@lru_cache(maxsize=1)
def _basis() -> torch.Tensor:
    return torch.as_tensor(np.array(bps_basis(BPS_POINTS, BPS_RADIUS)), dtype=torch.float32)


def encode(
    history: Posed,
    previous: Posed,
    goal: Posed,
    side: torch.Tensor,
    betas: torch.Tensor,
    frame: Frame,
    fps: float = FPS,
) -> torch.Tensor:
    """``(B, INPUT_DIM)`` network input.

    Args:
        history: ``B * HISTORY`` frames, oldest first per row (reshaped ``(B, HISTORY, ...)``); the last is ``t``.
        previous: frame ``t - 1`` (batch ``B``), for the vertex velocities.
        goal: the keyframe (batch ``B``).
        side: ``(B,)`` +1 right, -1 left.
        betas: ``(B, 10)``.
        frame: the canonical frame of ``t``.
    """
    b = side.shape[0]
    local = history.local.reshape(b, HISTORY, BODY_JOINTS, 3, 3)
    pelvis = history.pelvis.reshape(b, HISTORY, 3)
    hist = _frame_vec(frame, local, pelvis).reshape(b, -1)
    cur = history.index(slice(HISTORY - 1, None, HISTORY))
    verts = frame.points(cur.body)
    vel = frame.vectors(cur.body - previous.body) * fps
    goal_vec = _frame_vec(frame, goal.local[:, None], goal.pelvis[:, None]).reshape(b, -1)
    offsets = frame.vectors(goal.hands - cur.hands)
    right = side > 0
    cloud = torch.where(right[:, None, None], goal.clouds[:, 1], goal.clouds[:, 0])
    wrist = torch.where(right[:, None], cur.wrists[:, 1], cur.wrists[:, 0])
    rel = frame.points(cloud) - frame.points(wrist[:, None])
    dists = bps_encode(rel.to(torch.float32), _basis()).dists
    parts = [hist, betas.to(hist), verts.reshape(b, -1), vel.reshape(b, -1), goal_vec, offsets.reshape(b, -1)]
    parts += [torch.as_tensor(dists).to(hist), side.to(hist)[:, None]]
    return torch.cat(parts, dim=1)


def target(current: Posed, future_local: torch.Tensor, future_pelvis: torch.Tensor, frame: Frame) -> torch.Tensor:
    """``(B, OUTPUT_DIM)``: the change of each of the ``HORIZON`` future frames from the current one.

    Args:
        current: frame ``t`` (batch ``B``).
        future_local: ``(B, HORIZON, 22, 3, 3)``; future_pelvis: ``(B, HORIZON, 3)``.
    """
    now = _frame_vec(frame, current.local[:, None], current.pelvis[:, None])
    fut = _frame_vec(frame, future_local, future_pelvis)
    return (fut - now).reshape(fut.shape[0], -1)


def decode(current: Posed, y: torch.Tensor, frame: Frame) -> tuple[torch.Tensor, torch.Tensor]:
    """``(B, HORIZON, 22, 3, 3)`` world rotations (global orientation first) and ``(B, HORIZON, 3)`` pelvis."""
    b = y.shape[0]
    now = _frame_vec(frame, current.local[:, None], current.pelvis[:, None])
    fut = now + y.reshape(b, HORIZON, FRAME_DIM).to(now)
    rots = from_6d(fut[..., : BODY_JOINTS * 6].reshape(b, HORIZON, BODY_JOINTS, 6))
    glob = frame.R[:, None] @ rots[:, :, 0]
    local = torch.cat([glob[:, :, None], rots[:, :, 1:]], dim=2)
    pelvis = (fut[..., BODY_JOINTS * 6 :] @ frame.R.transpose(-1, -2)) + frame.origin[:, None]
    return local, pelvis
