"""Body parameters, body outputs and the :class:`BodyModel` interface.

Conventions (docs/contracts.md#motion):

- Pose parameters are SMPL-X axis-angle vectors (radians), one per joint, in the
  joint's parent frame.  ``global_orient`` rotates the whole body about the
  *pelvis joint*; ``transl`` is added afterwards, exactly as in SMPL-X.
- The body model's canonical frame is SMPL-X's: y up, the body faces +z, its
  left side is +x, metres.  World-frame parameters (z up) fold the y-up -> z-up
  rotation into ``global_orient`` as AMASS does; see :mod:`favor.body.poses`.
- ``flat_hand_mean=False`` is the default: zero hand parameters give SMPL-X's
  relaxed mean hand, not a flat hand.

Every backend reports joints in SMPL-X order (:data:`SMPLX_JOINT_NAMES`).
"""

from __future__ import annotations

import abc
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch

if TYPE_CHECKING:
    from favor.body.regions import BodyRegions, JointLimits

NUM_BETAS = 10
NUM_BODY_JOINTS = 21
NUM_HAND_JOINTS = 15

_FINGERS = ("index", "middle", "pinky", "ring", "thumb")
SMPLX_JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "jaw", "left_eye_smplhf", "right_eye_smplhf",
    *(f"left_{f}{i}" for f in _FINGERS for i in (1, 2, 3)),
    *(f"right_{f}{i}" for f in _FINGERS for i in (1, 2, 3)),
)  # fmt: skip
"""The 55 SMPL-X joints in the order of the official model (and of AMASS ``poses``)."""

SMPLX_PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
    *(p for k in range(5) for p in (20, 25 + 3 * k, 26 + 3 * k)),
    *(p for k in range(5) for p in (21, 40 + 3 * k, 41 + 3 * k)),
)  # fmt: skip
"""Parent of each SMPL-X joint (``kintree_table[0]`` of the official model; -1 for the pelvis)."""

_POSE_FIELDS = ("global_orient", "body_pose", "left_hand_pose", "right_hand_pose", "jaw_pose", "leye_pose", "reye_pose")
_TRAILING_SHAPES: dict[str, tuple[int, ...]] = {
    "global_orient": (3,),
    "body_pose": (NUM_BODY_JOINTS, 3),
    "left_hand_pose": (NUM_HAND_JOINTS, 3),
    "right_hand_pose": (NUM_HAND_JOINTS, 3),
    "jaw_pose": (3,),
    "leye_pose": (3,),
    "reye_pose": (3,),
    "transl": (3,),
    "betas": (NUM_BETAS,),
}
# the motion contract's ``frames`` columns (favor.schemas.motion.Frames)
FRAME_COLUMNS = ("transl", *_POSE_FIELDS)


@dataclass
class BodyParams:
    """SMPL-X parameters of a batch of ``B`` bodies (torch tensors, one dtype and device).

    Attributes:
        global_orient: ``(B, 3)`` axis-angle of the pelvis, radians; rotates about the pelvis joint.
        body_pose: ``(B, 21, 3)`` axis-angle of SMPL-X joints 1..21 (hips .. wrists), parent frames.
        left_hand_pose: ``(B, 15, 3)`` axis-angle of the left fingers (index, middle, pinky, ring,
            thumb; 3 each), *offsets from the mean hand* when ``flat_hand_mean`` is false.
        right_hand_pose: ``(B, 15, 3)`` the same for the right hand.
        jaw_pose, leye_pose, reye_pose: ``(B, 3)`` axis-angle (ignored by the mannequin).
        transl: ``(B, 3)`` metres, added after the global rotation.
        betas: ``(B, 10)`` SMPL-X shape coefficients.
    """

    global_orient: torch.Tensor
    body_pose: torch.Tensor
    left_hand_pose: torch.Tensor
    right_hand_pose: torch.Tensor
    jaw_pose: torch.Tensor
    leye_pose: torch.Tensor
    reye_pose: torch.Tensor
    transl: torch.Tensor
    betas: torch.Tensor

    def __post_init__(self) -> None:
        batch = self.global_orient.shape[0] if self.global_orient.ndim else -1
        for name, trailing in _TRAILING_SHAPES.items():
            value = getattr(self, name)
            if not isinstance(value, torch.Tensor):
                raise TypeError(f"BodyParams.{name} must be a torch.Tensor, got {type(value).__name__}")
            if tuple(value.shape) != (batch, *trailing):
                raise ValueError(f"BodyParams.{name} must have shape {(batch, *trailing)}, got {tuple(value.shape)}")
            if value.dtype != self.global_orient.dtype or value.device != self.global_orient.device:
                raise ValueError(f"BodyParams.{name} has {value.dtype} on {value.device}; all fields must match")

    # construction -------------------------------------------------------------------------------

    @classmethod
    def zeros(
        cls, batch: int = 1, dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu"
    ) -> BodyParams:
        """All-zero parameters: SMPL-X's T-pose with the mean hand, canonical frame, at the origin."""
        return cls(**{n: torch.zeros((batch, *s), dtype=dtype, device=device) for n, s in _TRAILING_SHAPES.items()})

    @classmethod
    def cat(cls, items: Sequence[BodyParams]) -> BodyParams:
        """Concatenate batches along the batch dimension."""
        if not items:
            raise ValueError("BodyParams.cat needs at least one BodyParams")
        return cls(**{n: torch.cat([getattr(p, n) for p in items], dim=0) for n in _TRAILING_SHAPES})

    @classmethod
    def from_full_pose(
        cls, full_pose: torch.Tensor, transl: torch.Tensor | None = None, betas: torch.Tensor | None = None
    ) -> BodyParams:
        """From ``(B, 55, 3)`` or ``(B, 165)`` axis-angle in SMPL-X joint order (AMASS ``poses``)."""
        pose = full_pose.reshape(full_pose.shape[0], 55, 3)
        batch, dtype, device = pose.shape[0], pose.dtype, pose.device
        return cls(
            global_orient=pose[:, 0],
            body_pose=pose[:, 1:22],
            jaw_pose=pose[:, 22],
            leye_pose=pose[:, 23],
            reye_pose=pose[:, 24],
            left_hand_pose=pose[:, 25:40],
            right_hand_pose=pose[:, 40:55],
            transl=torch.zeros(batch, 3, dtype=dtype, device=device) if transl is None else transl.to(device, dtype),
            betas=torch.zeros(batch, NUM_BETAS, dtype=dtype, device=device)
            if betas is None
            else _batched_betas(betas, batch).to(device, dtype),
        )

    @classmethod
    def from_frames(
        cls,
        frames: Any,
        betas: Sequence[float] | torch.Tensor | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> BodyParams:
        """From the motion contract's ``frames`` columns (a ``Frames`` model or its dict), one row per frame.

        Args:
            frames: ``favor.schemas.motion.Frames`` or a mapping with its eight columns (``transl`` (T, 3),
                ``global_orient`` (T, 3), ``body_pose`` (T, 63), ``left_hand_pose``/``right_hand_pose`` (T, 45),
                ``jaw_pose``/``leye_pose``/``reye_pose`` (T, 3)).
            betas: ``(10,)`` shape of the whole motion (``motion.body.betas``); zeros when omitted.
        """
        columns: Mapping[str, Any] = frames if isinstance(frames, Mapping) else frames.model_dump()
        missing = [c for c in FRAME_COLUMNS if c not in columns]
        if missing:
            raise ValueError(f"frames lacks columns {missing}; expected {list(FRAME_COLUMNS)}")
        values = {c: torch.as_tensor(np.asarray(columns[c], dtype=np.float64), dtype=dtype) for c in FRAME_COLUMNS}
        batch = values["transl"].shape[0]
        for name in FRAME_COLUMNS:
            values[name] = values[name].reshape(batch, *_TRAILING_SHAPES[name])
        b = torch.zeros(NUM_BETAS, dtype=dtype) if betas is None else torch.as_tensor(betas, dtype=dtype)
        return cls(**values, betas=_batched_betas(b, batch))

    # views and conversions ----------------------------------------------------------------------

    @property
    def batch_size(self) -> int:
        return int(self.global_orient.shape[0])

    def __len__(self) -> int:
        return self.batch_size

    @property
    def dtype(self) -> torch.dtype:
        return self.global_orient.dtype

    @property
    def device(self) -> torch.device:
        return self.global_orient.device

    def tensors(self) -> dict[str, torch.Tensor]:
        """The fields by name (the tensors themselves, not copies)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def to(self, dtype: torch.dtype | None = None, device: str | torch.device | None = None) -> BodyParams:
        """A copy in another dtype and/or device (autograd flows through the cast)."""
        return BodyParams(**{n: t.to(dtype=dtype, device=device) for n, t in self.tensors().items()})

    def detach(self) -> BodyParams:
        return BodyParams(**{n: t.detach() for n, t in self.tensors().items()})

    def clone(self) -> BodyParams:
        return BodyParams(**{n: t.clone() for n, t in self.tensors().items()})

    def requires_grad_(self, requires_grad: bool = True, names: Sequence[str] | None = None) -> BodyParams:
        """Mark fields (default: the pose fields and ``transl``, not ``betas``) as needing grad; returns self."""
        for name in (*_POSE_FIELDS, "transl") if names is None else names:
            getattr(self, name).requires_grad_(requires_grad)
        return self

    def index(self, idx: int | slice | Sequence[int] | torch.Tensor) -> BodyParams:
        """Select batch rows; an int keeps the batch dimension (a batch of one)."""
        key: Any = slice(idx, idx + 1 if idx != -1 else None) if isinstance(idx, int) else idx
        if isinstance(key, Sequence) and not isinstance(key, torch.Tensor):
            key = torch.as_tensor(list(key), dtype=torch.long, device=self.device)
        return BodyParams(**{n: t[key] for n, t in self.tensors().items()})

    def full_pose(self) -> torch.Tensor:
        """``(B, 55, 3)`` axis-angle in SMPL-X joint order (AMASS ``poses`` reshaped)."""
        return torch.cat(
            [
                self.global_orient[:, None],
                self.body_pose,
                self.jaw_pose[:, None],
                self.leye_pose[:, None],
                self.reye_pose[:, None],
                self.left_hand_pose,
                self.right_hand_pose,
            ],
            dim=1,
        )

    def to_frames(self) -> dict[str, list[list[float]]]:
        """The motion contract's ``frames`` columns: ``body_pose`` 63 floats and each hand 45 per row.

        ``betas`` are not a column; they go to ``motion.body.betas``.
        """
        batch = self.batch_size
        out: dict[str, list[list[float]]] = {}
        for name in FRAME_COLUMNS:
            out[name] = getattr(self, name).detach().to("cpu", torch.float64).reshape(batch, -1).tolist()
        return out


def _batched_betas(betas: torch.Tensor, batch: int) -> torch.Tensor:
    betas = torch.as_tensor(betas)
    if betas.ndim == 1:
        betas = betas[None].expand(batch, -1)
    if tuple(betas.shape) != (batch, NUM_BETAS):
        raise ValueError(f"betas must have shape ({NUM_BETAS},) or ({batch}, {NUM_BETAS}), got {tuple(betas.shape)}")
    return betas.clone()


@dataclass
class BodyOutput:
    """Posed bodies, in the frame of the parameters (canonical y-up, or the z-up world).

    Attributes:
        vertices: ``(B, V, 3)`` skin vertices, metres, the params' dtype.
        joints: ``(B, 55, 3)`` joint positions in SMPL-X order (:data:`SMPLX_JOINT_NAMES`), metres.
        joint_rotmats: ``(B, 55, 3, 3)`` joint frames (rotation from the canonical bind frame of each
            joint to the output frame).
    """

    vertices: torch.Tensor
    joints: torch.Tensor
    joint_rotmats: torch.Tensor


class BodyModel(abc.ABC):
    """A skinned body driven by SMPL-X parameters.

    Subclasses set :attr:`name`, register with :func:`favor.body.registry.register_body_model`
    and implement :meth:`forward`, the topology and the bind-pose data the derived regions need.
    An instance is bound to one default shape (:attr:`betas`); ``forward`` uses ``params.betas``.
    """

    name: ClassVar[str]
    joint_names: ClassVar[tuple[str, ...]] = SMPLX_JOINT_NAMES
    parents: ClassVar[tuple[int, ...]] = SMPLX_PARENTS

    @abc.abstractmethod
    def __init__(self, betas: torch.Tensor | np.ndarray | None = None, **kwargs: Any) -> None:
        """Build the model bound to ``(10,)`` default ``betas`` (zeros when None) and backend options."""

    # availability -------------------------------------------------------------------------------

    @classmethod
    def unavailable_reason(cls, **kwargs: Any) -> str | None:
        """Why this backend cannot be built with ``kwargs`` (None when it can)."""
        return None

    @classmethod
    def is_available(cls, **kwargs: Any) -> bool:
        """Whether the backend's dependencies and files are present (cheap; loads nothing big)."""
        return cls.unavailable_reason(**kwargs) is None

    @classmethod
    def resolve_kwargs(cls, settings: Any, kwargs: dict[str, Any]) -> dict[str, Any]:
        """Fill constructor arguments left out by the caller from ``favor.settings.Settings``."""
        return kwargs

    # topology and bind data ---------------------------------------------------------------------

    @property
    @abc.abstractmethod
    def faces(self) -> np.ndarray:
        """``(F, 3)`` int64 triangle vertex indices."""

    @property
    def num_vertices(self) -> int:
        return int(self.template_vertices.shape[0])

    @property
    @abc.abstractmethod
    def betas(self) -> torch.Tensor:
        """``(10,)`` float64 default shape of this instance."""

    @property
    @abc.abstractmethod
    def template_vertices(self) -> np.ndarray:
        """``(V, 3)`` float64 vertices of the neutral shape (betas 0) at zero pose, flat hands, canonical frame."""

    @property
    @abc.abstractmethod
    def template_joints(self) -> np.ndarray:
        """``(55, 3)`` float64 SMPL-X joint positions matching :attr:`template_vertices`."""

    @property
    @abc.abstractmethod
    def skin_weights(self) -> np.ndarray:
        """``(V, 55)`` float64 skinning weights over the SMPL-X joints (rows sum to 1)."""

    @property
    @abc.abstractmethod
    def hand_mean(self) -> np.ndarray:
        """``(30, 3)`` float64 axis-angle added to (left 15, right 15) hand poses; zeros with ``flat_hand_mean``."""

    @property
    @abc.abstractmethod
    def cache_key(self) -> str:
        """Identifies the topology and skin (not the shape): derived regions are cached under it."""

    # derived data -------------------------------------------------------------------------------

    @property
    def regions(self) -> BodyRegions:
        """Hand, anchor, collision and sole vertex sets (computed once per :attr:`cache_key`)."""
        from favor.body.regions import get_regions

        return get_regions(self)

    @property
    def joint_limits(self) -> JointLimits:
        """Anatomical ``(min, max)`` radians per SMPL-X joint and axis-angle component (:mod:`favor.body.limits`).

        The limits bound the *absolute* pose: add :attr:`hand_mean` to the hand rows first
        (:func:`favor.body.limits.absolute_full_pose`).
        """
        from favor.body.limits import anatomical_joint_limits

        return anatomical_joint_limits(self.hand_mean)

    # posing -------------------------------------------------------------------------------------

    @abc.abstractmethod
    def forward(self, params: BodyParams) -> BodyOutput:
        """Pose and skin ``params`` (batch ``B``); differentiable in every pose field and ``transl``."""

    def __call__(self, params: BodyParams) -> BodyOutput:
        return self.forward(params)

    def forward_vertices(self, params: BodyParams, vertex_ids: np.ndarray) -> BodyOutput:
        """:meth:`forward` with ``vertices (B, len(vertex_ids), 3)``: only the skin rows ``vertex_ids`` (int, any
        order), joints and joint frames in full.  The same values as ``forward`` at those rows; a backend
        that can skin a subset (the mannequin) skips the rest, which is what an optimizer over a few vertex
        sets pays for in every forward and backward pass."""
        out = self.forward(params)
        index = torch.as_tensor(np.asarray(vertex_ids), dtype=torch.long, device=out.vertices.device)
        return BodyOutput(out.vertices[:, index], out.joints, out.joint_rotmats)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, vertices={self.num_vertices})"
