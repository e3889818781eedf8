"""KNET's input and output: the condition vector of a keyframe problem and the pose vector it predicts.

The one contract that training (:mod:`favor.knet.train`) and serving (the ``knet`` keyframe
engine) share; both go through these functions, so a change here changes both.

**Frames.**  The *standing frame* S has its origin on the floor under the standing spot, x along
the facing direction, z up.  Every problem is solved right-handed: a left-hand problem is
reflected across the body's sagittal plane first (:class:`favor.keyframes.mirror.SagittalMirror`,
the optimizer's own mirroring), and the predicted body reflected back.

**Condition** ``(CONDITION_DIM,)`` float32, in this order:

========================  ======  =====================================================================
part                      size    meaning
========================  ======  =====================================================================
``bps``                   1024    :func:`favor.geometry.bps.bps_encode` distances of :data:`SURFACE_SAMPLES`
                                  surface samples of the object, centred on its box centre, axes of S
``centre``                3       the object's box centre in S, metres
``rotation``              6       the object's rotation in S, first two columns of the matrix (6D)
``support_height``        1       the object's lowest point above the floor, metres
``approach``              3       one-hot grasp type of the plan: side, top, pinch
``betas``                 10      the body's shape
========================  ======  =====================================================================

**Pose** ``(POSE_DIM,)`` float32: the pelvis rotation relative to the upright body facing the spot
(6D), the 21 body joints (6D each), the 15 right-hand joints (6D each, offsets from the mean hand
as :class:`~favor.body.BodyParams` holds them) and the root offset (pelvis translation from where
the rest pose stands at the spot, metres, axes of S): ``6 + 126 + 90 + 3 = 225``.  The left hand
of a right-handed keyframe is the rest pose's and not predicted.

:func:`condition` makes the condition, :func:`pose_target` the pose of a solved keyframe (the
training target), :func:`decode` predicted poses back to world-frame :class:`~favor.body.BodyParams`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from favor.body import BodyModel, BodyParams, standing_at
from favor.geometry.bps import bps_encode
from favor.geometry.primitives import world_aabb, world_mesh
from favor.geometry.transforms import pose_from_T
from favor.keyframes.mirror import SagittalMirror
from favor.keyframes.standing import StandingSpot
from favor.schemas.scene import SceneObject

if TYPE_CHECKING:
    import trimesh

BPS_DIM = 1024
SURFACE_SAMPLES = 2048
SURFACE_SEED = 0
APPROACHES = ("side", "top", "pinch")
CONDITION_PARTS = {"bps": BPS_DIM, "centre": 3, "rotation": 6, "support_height": 1, "approach": 3, "betas": 10}
CONDITION_DIM = sum(CONDITION_PARTS.values())
POSE_PARTS = {"global_orient": 6, "body_pose": 21 * 6, "right_hand_pose": 15 * 6, "root_offset": 3}
POSE_DIM = sum(POSE_PARTS.values())


def _slices(parts: dict[str, int]) -> dict[str, slice]:
    out, start = {}, 0
    for name, n in parts.items():
        out[name] = slice(start, start + n)
        start += n
    return out


CONDITION_SLICES = _slices(CONDITION_PARTS)
POSE_SLICES = _slices(POSE_PARTS)


@dataclass(frozen=True)
class KeyframeProblem:
    """One keyframe to predict: the object at its pose (grasp: where it stands; place: its target),
    where the body stands, the hand, the body's shape and the grasp plan's type."""

    obj: SceneObject
    T_world_object: np.ndarray
    spot: StandingSpot
    hand: str = "right"
    betas: np.ndarray | None = None
    approach: str = "side"

    def posed(self) -> SceneObject:
        pos, quat = pose_from_T(self.T_world_object)
        return self.obj.model_copy(update={"position": pos.tolist(), "rotation": quat.tolist()})


def frame_rotation(yaw: float) -> np.ndarray:
    """``(3, 3)`` the axes of the standing frame in the world (a turn about z)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def to_6d(R: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """``(..., 3, 3)`` -> ``(..., 6)``: the first two columns, column-major per row (r00 r10 r20 r01 r11 r21)."""
    cols = R[..., :, :2]
    return cols.transpose(-1, -2).reshape(*R.shape[:-2], 6) if isinstance(R, torch.Tensor) else (
        np.swapaxes(cols, -1, -2).reshape(*R.shape[:-2], 6))  # fmt: skip


def from_6d(x: torch.Tensor) -> torch.Tensor:
    """``(..., 6)`` -> ``(..., 3, 3)`` rotation matrices (Gram-Schmidt; differentiable)."""
    a, b = x[..., :3], x[..., 3:]
    e1 = a / a.norm(dim=-1, keepdim=True).clamp(min=1e-8)
    b = b - (e1 * b).sum(-1, keepdim=True) * e1
    e2 = b / b.norm(dim=-1, keepdim=True).clamp(min=1e-8)
    e3 = torch.cross(e1, e2, dim=-1)
    return torch.stack([e1, e2, e3], dim=-1)


def _rotvec_to_rotmat(r: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(r, dtype=np.float64).reshape(-1, 3)).as_matrix().reshape(*r.shape[:-1], 3, 3)


def _rotmat_to_rotvec(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    flat = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(*R.shape[:-2], 3)


def right_handed(problem: KeyframeProblem) -> tuple[KeyframeProblem, trimesh.Trimesh, SagittalMirror | None]:
    """The problem as the right hand solves it, the object's world surface there, and the mirror used (or None)."""
    mesh = world_mesh(problem.posed())
    if problem.hand == "right":
        return problem, mesh, None
    mirror = SagittalMirror(problem.spot)
    mirrored = KeyframeProblem(problem.obj, mirror.pose(problem.T_world_object), problem.spot, "right",
                               problem.betas, problem.approach)  # fmt: skip
    return mirrored, mirror.mesh(mesh), mirror


def condition(problem: KeyframeProblem) -> np.ndarray:
    """The ``(CONDITION_DIM,)`` float32 condition of ``problem`` (see the module docstring)."""
    rh, mesh, _ = right_handed(problem)
    spot = rh.spot
    R_S = frame_rotation(spot.yaw)
    origin = np.array([spot.x, spot.y, 0.0])
    lo, hi = np.asarray(mesh.bounds[0]), np.asarray(mesh.bounds[1])
    centre = (lo + hi) / 2
    points = np.asarray(mesh.sample(SURFACE_SAMPLES, seed=SURFACE_SEED), dtype=np.float64)
    local = (points - centre) @ R_S
    out = np.zeros(CONDITION_DIM, dtype=np.float32)
    s = CONDITION_SLICES
    out[s["bps"]] = np.asarray(bps_encode(local).dists, dtype=np.float32)
    out[s["centre"]] = (centre - origin) @ R_S
    out[s["rotation"]] = to_6d(R_S.T @ np.asarray(rh.T_world_object)[:3, :3])
    out[s["support_height"]] = float(lo[2])
    if rh.approach not in APPROACHES:
        raise ValueError(f"approach must be one of {APPROACHES}, got {rh.approach!r}")
    out[s["approach"]][APPROACHES.index(rh.approach)] = 1.0
    betas = np.zeros(10) if rh.betas is None else np.asarray(rh.betas, dtype=np.float64).reshape(10)
    out[s["betas"]] = betas
    return out


def _rest(model: BodyModel, spot: StandingSpot, betas: np.ndarray | None) -> BodyParams:
    b = None if betas is None else torch.as_tensor(np.asarray(betas, dtype=np.float32).reshape(10))
    return standing_at(model, b, spot.x, spot.y, spot.yaw)


def pose_target(model: BodyModel, problem: KeyframeProblem, params: BodyParams) -> np.ndarray:
    """The ``(POSE_DIM,)`` float32 pose of a solved keyframe ``params`` (batch 1, world frame) of ``problem``."""
    _, _, mirror = right_handed(problem)
    p = params.detach().to(torch.float32)
    p = (p if mirror is None else mirror.params(p, model)).to(torch.float64)
    spot = problem.spot
    R_S = frame_rotation(spot.yaw)
    rest = _rest(model, spot, problem.betas).to(torch.float64)
    R_up = _rotvec_to_rotmat(rest.global_orient[0].numpy())
    R_go = _rotvec_to_rotmat(p.global_orient[0].numpy())
    out = np.zeros(POSE_DIM, dtype=np.float32)
    s = POSE_SLICES
    out[s["global_orient"]] = to_6d(R_up.T @ R_go)
    out[s["body_pose"]] = to_6d(_rotvec_to_rotmat(p.body_pose[0].numpy())).reshape(-1)
    out[s["right_hand_pose"]] = to_6d(_rotvec_to_rotmat(p.right_hand_pose[0].numpy())).reshape(-1)
    out[s["root_offset"]] = (p.transl[0].numpy() - rest.transl[0].numpy()) @ R_S
    return out


def decode(model: BodyModel, problem: KeyframeProblem, poses: np.ndarray | torch.Tensor) -> BodyParams:
    """Predicted ``(N, POSE_DIM)`` poses of ``problem`` as world-frame :class:`BodyParams` (batch N, float32).

    The left hand (the right hand, for a left-hand problem) keeps the rest pose's; a left-hand
    problem's bodies are reflected back from the right-handed prediction.
    """
    y = torch.as_tensor(np.asarray(poses, dtype=np.float64) if not isinstance(poses, torch.Tensor) else poses)
    y = y.double().reshape(-1, POSE_DIM)
    n = y.shape[0]
    s = POSE_SLICES
    spot = problem.spot
    rest = _rest(model, spot, problem.betas).to(torch.float64)
    R_up = _rotvec_to_rotmat(rest.global_orient[0].numpy())
    R_go = R_up @ from_6d(y[:, s["global_orient"]]).numpy()
    body = from_6d(y[:, s["body_pose"]].reshape(n, 21, 6)).numpy()
    hand = from_6d(y[:, s["right_hand_pose"]].reshape(n, 15, 6)).numpy()
    offset = y[:, s["root_offset"]].numpy() @ frame_rotation(spot.yaw).T
    base = rest.index([0] * n)
    params = BodyParams(
        global_orient=torch.as_tensor(_rotmat_to_rotvec(R_go)),
        body_pose=torch.as_tensor(_rotmat_to_rotvec(body)),
        left_hand_pose=base.left_hand_pose.clone(),
        right_hand_pose=torch.as_tensor(_rotmat_to_rotvec(hand)),
        jaw_pose=base.jaw_pose.clone(),
        leye_pose=base.leye_pose.clone(),
        reye_pose=base.reye_pose.clone(),
        transl=base.transl + torch.as_tensor(offset),
        betas=base.betas.clone(),
    )
    params = params.to(torch.float32)
    if problem.hand != "right":
        params = SagittalMirror(spot).params(params, model)
    return params


def problems_from_table(table: object, rows: np.ndarray | None = None) -> list[KeyframeProblem]:
    """:class:`KeyframeProblem` of rows of a :class:`favor.dataset.keyframes.KeyframeTable` (all when None)."""
    from favor.dataset.keyframes import LEFT

    t = table  # a KeyframeTable; typed loosely to keep the dataset import lazy
    idx = range(len(t)) if rows is None else rows  # type: ignore[arg-type]
    out = []
    for i in idx:
        obj = SceneObject.model_validate_json(str(t.object[i]))  # type: ignore[attr-defined]
        x, y, yaw = (float(v) for v in t.spot[i])  # type: ignore[attr-defined]
        out.append(KeyframeProblem(
            obj, np.asarray(t.object_pose[i], dtype=np.float64), StandingSpot(x, y, yaw, True),  # type: ignore[attr-defined]
            "left" if int(t.hand[i]) == LEFT else "right", np.asarray(t.betas[i], dtype=np.float64),  # type: ignore[attr-defined]
            str(t.grasp_type[i]),  # type: ignore[attr-defined]
        ))  # fmt: skip
    return out


def params_from_table(table: object, i: int) -> BodyParams:
    """Row ``i``'s stored world-frame keyframe as :class:`BodyParams` (batch 1, float32)."""
    t = table
    z3 = torch.zeros(1, 3)

    def col(name: str) -> torch.Tensor:
        return torch.as_tensor(np.asarray(getattr(t, name)[i], dtype=np.float32))[None]

    return BodyParams(
        global_orient=col("global_orient"), body_pose=col("body_pose"), left_hand_pose=col("left_hand_pose"),
        right_hand_pose=col("right_hand_pose"), jaw_pose=z3.clone(), leye_pose=z3.clone(), reye_pose=z3.clone(),
        transl=col("transl"), betas=col("betas"),
    )  # fmt: skip


def object_centre(obj: SceneObject) -> np.ndarray:
    lo, hi = world_aabb(obj)
    return (np.asarray(lo) + np.asarray(hi)) / 2


__all__ = [
    "APPROACHES",
    "CONDITION_DIM",
    "CONDITION_SLICES",
    "POSE_DIM",
    "POSE_SLICES",
    "KeyframeProblem",
    "condition",
    "decode",
    "frame_rotation",
    "from_6d",
    "params_from_table",
    "pose_target",
    "problems_from_table",
    "to_6d",
]  # fmt: skip
