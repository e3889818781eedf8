"""The ``smplx`` backend: SMPL-X from a user-supplied ``SMPLX_*.npz`` (the official model file).

The file cannot ship with the product (licence); point ``FAVOR_SMPLX_MODEL_PATH`` at it.
Keys read, in the official npz layout (``V`` = 10,475 vertices, ``J`` = 55 joints):

==================  ====================  ==============================================
key                 shape                 meaning
==================  ====================  ==============================================
``v_template``      ``(V, 3)``            mean-shape vertices, zero pose, flat hands, y up
``f``               ``(F, 3)``            triangles
``shapedirs``       ``(V, 3, S>=10)``     shape blend shapes (the first 10 are used)
``posedirs``        ``(V, 3, (J-1)*9)``   pose blend shapes over ``R_j - I`` of joints 1..54
``J_regressor``     ``(J, V)``            rest joints from shaped vertices
``weights``         ``(V, J)``            skinning weights
``kintree_table``   ``(2, J)``            parents in row 0 (the root's is -1 or 2**32 - 1)
``hands_meanl/r``   ``(45,)``             mean hand poses (used unless ``flat_hand_mean``)
==================  ====================  ==============================================

The forward pass is SMPL-X's linear blend skinning with shape and pose blend shapes,
in torch, differentiable in every parameter including ``betas``.  ``global_orient``
rotates about the (shape-dependent) pelvis joint and ``transl`` is added afterwards.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from favor.body.base import NUM_BETAS, SMPLX_JOINT_NAMES, SMPLX_PARENTS, BodyModel, BodyOutput, BodyParams
from favor.body.kinematics import Skeleton, dense_skinning, skinning_affines
from favor.body.registry import register_body_model
from favor.errors import FavorError
from favor.geometry.rotations import rotvec_to_rotmat

_NUM_JOINTS = len(SMPLX_JOINT_NAMES)
_KEYS = (
    "v_template",
    "f",
    "shapedirs",
    "posedirs",
    "J_regressor",
    "weights",
    "kintree_table",
    "hands_meanl",
    "hands_meanr",
)
_ENV = "FAVOR_SMPLX_MODEL_PATH"


def _unavailable(detail: str) -> FavorError:
    return FavorError("body-model-unavailable", detail, 503, "Body model unavailable")


def _load_arrays(path: Path) -> dict[str, np.ndarray]:
    """Read and check the npz; every problem is one clear ``body-model-unavailable`` error."""
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in _KEYS if k not in data.files]
            if missing:
                raise _unavailable(
                    f"SMPL-X model file {path} lacks keys {missing}; an official SMPLX_*.npz has {list(_KEYS)}"
                )
            arrays = {k: np.asarray(data[k]) for k in _KEYS}
    except FavorError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise _unavailable(f"SMPL-X model file {path} is not a readable .npz ({e})") from e

    vertices = arrays["v_template"].shape[0] if arrays["v_template"].ndim == 2 else -1
    expected = {
        "v_template": (vertices, 3),
        "f": (arrays["f"].shape[0], 3),
        "shapedirs": (vertices, 3, arrays["shapedirs"].shape[-1] if arrays["shapedirs"].ndim == 3 else -1),
        "posedirs": (vertices, 3, (_NUM_JOINTS - 1) * 9),
        "J_regressor": (_NUM_JOINTS, vertices),
        "weights": (vertices, _NUM_JOINTS),
        "kintree_table": (2, _NUM_JOINTS),
        "hands_meanl": (45,),
        "hands_meanr": (45,),
    }
    for key, shape in expected.items():
        if arrays[key].shape != shape or vertices < 1:
            raise _unavailable(f"SMPL-X model file {path}: {key} has shape {arrays[key].shape}, expected {shape}")
    if arrays["shapedirs"].shape[-1] < NUM_BETAS:
        raise _unavailable(
            f"SMPL-X model file {path}: shapedirs has {arrays['shapedirs'].shape[-1]} components, need 10"
        )
    faces = arrays["f"].astype(np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= vertices):
        raise _unavailable(f"SMPL-X model file {path}: f indexes vertices outside 0..{vertices - 1}")
    for key in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "hands_meanl", "hands_meanr"):
        if not np.issubdtype(arrays[key].dtype, np.number) or not np.all(np.isfinite(arrays[key])):
            raise _unavailable(f"SMPL-X model file {path}: {key} holds non-finite or non-numeric values")
    kintree = arrays["kintree_table"].astype(np.int64)
    parents = np.full(_NUM_JOINTS, -1, dtype=np.int64)
    parents[kintree[1]] = np.where((kintree[0] < 0) | (kintree[0] >= _NUM_JOINTS), -1, kintree[0])
    if tuple(parents.tolist()) != SMPLX_PARENTS:
        raise _unavailable(f"SMPL-X model file {path}: kintree_table is not the SMPL-X joint tree")
    arrays["f"] = faces
    return arrays


@register_body_model
class SMPLXBody(BodyModel):
    """SMPL-X (any gender file) with 10 shape coefficients and axis-angle hands (no PCA).

    Args:
        model_path: the ``SMPLX_*.npz`` file.
        betas: ``(10,)`` default shape of the instance (``forward`` uses ``params.betas``).
        flat_hand_mean: when false (default), zero hand parameters give the file's mean hands.
    """

    name = "smplx"

    def __init__(
        self,
        model_path: str | os.PathLike[str] | None = None,
        betas: torch.Tensor | np.ndarray | None = None,
        *,
        flat_hand_mean: bool = False,
    ) -> None:
        reason = self.unavailable_reason(model_path=model_path)
        if reason is not None:
            raise _unavailable(reason)
        path = Path(model_path).expanduser().resolve()  # type: ignore[arg-type]
        arrays = _load_arrays(path)
        stat = path.stat()
        self._key = f"smplx:{path}:{stat.st_size}:{stat.st_mtime_ns}"
        self.model_path = path
        self.flat_hand_mean = flat_hand_mean
        self._np = {
            "v_template": arrays["v_template"].astype(np.float64),
            "shapedirs": arrays["shapedirs"][:, :, :NUM_BETAS].astype(np.float64),
            # (V, 3, P) -> (P, V*3): the row for each pose feature is a flat vertex offset
            "posedirs": arrays["posedirs"].reshape(-1, arrays["posedirs"].shape[-1]).T.astype(np.float64),
            "J_regressor": arrays["J_regressor"].astype(np.float64),
            "weights": arrays["weights"].astype(np.float64),
            "hand_mean": np.concatenate([arrays["hands_meanl"], arrays["hands_meanr"]])
            .reshape(30, 3)
            .astype(np.float64),
        }
        self._faces = arrays["f"]
        values = np.zeros(NUM_BETAS) if betas is None else np.asarray(torch.as_tensor(betas).detach().cpu(), float)
        if values.shape != (NUM_BETAS,):
            raise ValueError(f"betas must have shape ({NUM_BETAS},), got {values.shape}")
        self._betas = torch.tensor(values, dtype=torch.float64)
        self._skeleton = Skeleton(SMPLX_PARENTS)
        self._parents = torch.tensor((0, *SMPLX_PARENTS[1:]))
        self._tensors: dict[tuple[torch.dtype, torch.device], dict[str, torch.Tensor]] = {}

    # availability -------------------------------------------------------------------------------

    @classmethod
    def resolve_kwargs(cls, settings: Any, kwargs: dict[str, Any]) -> dict[str, Any]:
        if kwargs.get("model_path") is None:
            kwargs["model_path"] = settings.smplx_model_path
        if kwargs["model_path"] is not None:
            kwargs["model_path"] = Path(kwargs["model_path"]).expanduser().resolve()
        return kwargs

    @classmethod
    def unavailable_reason(cls, **kwargs: Any) -> str | None:
        path = kwargs.get("model_path")
        if path is None:
            return f"no SMPL-X model file configured (set {_ENV} to an SMPLX_*.npz)"
        if not Path(path).expanduser().is_file():
            return f"SMPL-X model file {path} does not exist (check {_ENV})"
        return None

    # topology and bind data ---------------------------------------------------------------------

    @property
    def faces(self) -> np.ndarray:
        return self._faces

    @property
    def betas(self) -> torch.Tensor:
        return self._betas.clone()

    @property
    def template_vertices(self) -> np.ndarray:
        return self._np["v_template"].copy()

    @property
    def template_joints(self) -> np.ndarray:
        return self._np["J_regressor"] @ self._np["v_template"]

    @property
    def skin_weights(self) -> np.ndarray:
        return self._np["weights"].copy()

    @property
    def hand_mean(self) -> np.ndarray:
        return np.zeros((30, 3)) if self.flat_hand_mean else self._np["hand_mean"].copy()

    @property
    def cache_key(self) -> str:
        return self._key

    # posing -------------------------------------------------------------------------------------

    def _buffers(self, dtype: torch.dtype, device: torch.device) -> dict[str, torch.Tensor]:
        key = (dtype, device)
        if key not in self._tensors:
            self._tensors[key] = {k: torch.as_tensor(v, dtype=dtype, device=device) for k, v in self._np.items()}
        return self._tensors[key]

    def forward(self, params: BodyParams) -> BodyOutput:
        """SMPL-X linear blend skinning.

        Returns:
            ``vertices (B, V, 3)``, ``joints (B, 55, 3)`` (the skeleton joints, no face landmarks) and
            ``joint_rotmats (B, 55, 3, 3)``, in the params' frame and dtype, metres.
        """
        buf = self._buffers(params.dtype, params.device)
        batch = params.batch_size
        shaped = buf["v_template"] + torch.einsum("bl,vcl->bvc", params.betas, buf["shapedirs"])
        rest_joints = torch.einsum("jv,bvc->bjc", buf["J_regressor"], shaped)
        pose = params.full_pose()
        if not self.flat_hand_mean:
            pose = torch.cat([pose[:, :25], pose[:, 25:] + buf["hand_mean"]], dim=1)
        local = rotvec_to_rotmat(pose)
        eye = torch.eye(3, dtype=params.dtype, device=params.device)
        pose_feature = (local[:, 1:] - eye).reshape(batch, -1)
        posed_rest = shaped + (pose_feature @ buf["posedirs"]).reshape(batch, -1, 3)
        parents = self._parents.to(params.device)
        offsets = torch.cat([rest_joints[:, :1], rest_joints[:, 1:] - rest_joints[:, parents[1:]]], dim=1)
        rotations, positions = self._skeleton.forward(local, offsets)
        positions = positions + params.transl[:, None]
        affines = skinning_affines(rotations, positions, rest_joints)
        vertices = dense_skinning(buf["weights"], affines, posed_rest)
        return BodyOutput(vertices=vertices, joints=positions, joint_rotmats=rotations)
