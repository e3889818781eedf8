"""BodyParams helpers, the motion-contract conversion and the backend registry."""

from __future__ import annotations

import pytest
import torch

from favor.body import (
    FRAME_COLUMNS,
    BodyParams,
    MannequinBody,
    available_body_models,
    body_model_names,
    get_body_model,
)
from favor.errors import FavorError
from favor.schemas.motion import Frames

pytestmark = pytest.mark.unit


def numbered(batch: int, dtype: torch.dtype = torch.float64) -> BodyParams:
    """Every entry distinct, so any swap or reshape mistake shows."""
    params = BodyParams.zeros(batch, dtype)
    start = 0.0
    for name, tensor in params.tensors().items():
        values = torch.arange(tensor.numel(), dtype=dtype).reshape(tensor.shape) * 1e-3 + start
        setattr(params, name, values)
        start += 10.0
    return params


def test_zeros_have_the_smplx_shapes() -> None:
    params = BodyParams.zeros(4, torch.float32)
    shapes = {n: tuple(t.shape) for n, t in params.tensors().items()}
    assert shapes == {
        "global_orient": (4, 3),
        "body_pose": (4, 21, 3),
        "left_hand_pose": (4, 15, 3),
        "right_hand_pose": (4, 15, 3),
        "jaw_pose": (4, 3),
        "leye_pose": (4, 3),
        "reye_pose": (4, 3),
        "transl": (4, 3),
        "betas": (4, 10),
    }
    assert params.batch_size == len(params) == 4 and params.dtype == torch.float32


def test_wrong_shapes_and_mixed_dtypes_are_rejected() -> None:
    fields = BodyParams.zeros(2).tensors()
    with pytest.raises(ValueError, match=r"body_pose must have shape \(2, 21, 3\)"):
        BodyParams(**{**fields, "body_pose": torch.zeros(2, 63)})
    with pytest.raises(ValueError, match="all fields must match"):
        BodyParams(**{**fields, "transl": torch.zeros(2, 3, dtype=torch.float64)})


def test_frames_round_trip_through_the_motion_contract() -> None:
    params = numbered(3)
    columns = params.to_frames()
    assert list(columns) == list(FRAME_COLUMNS)
    assert len(columns["body_pose"][0]) == 63 and len(columns["right_hand_pose"][0]) == 45
    frames = Frames.model_validate(columns)  # the contract accepts it
    back = BodyParams.from_frames(frames, betas=params.betas[0].tolist(), dtype=torch.float64)
    for name, value in params.tensors().items():
        if name != "betas":
            assert torch.equal(getattr(back, name), value), name
    assert torch.equal(back.betas, params.betas[0].expand(3, -1))
    assert columns["body_pose"][1][3] == pytest.approx(float(params.body_pose[1, 1, 0]))
    with pytest.raises(ValueError, match="lacks columns"):
        BodyParams.from_frames({k: v for k, v in columns.items() if k != "jaw_pose"})


def test_full_pose_is_the_amass_order() -> None:
    params = numbered(2)
    full = params.full_pose()
    assert full.shape == (2, 55, 3)
    assert torch.equal(full[:, 0], params.global_orient)
    assert torch.equal(full[:, 22], params.jaw_pose)
    assert torch.equal(full[:, 25:40], params.left_hand_pose)
    back = BodyParams.from_full_pose(full.reshape(2, 165), transl=params.transl, betas=params.betas)
    for name, value in params.tensors().items():
        assert torch.equal(getattr(back, name), value), name


def test_cat_index_to_detach_and_grad() -> None:
    a, b = numbered(2), BodyParams.zeros(3, torch.float64)
    both = BodyParams.cat([a, b])
    assert both.batch_size == 5 and torch.equal(both.index(slice(0, 2)).body_pose, a.body_pose)
    assert torch.equal(both.index(1).transl, a.transl[1:2]) and both.index(-1).batch_size == 1
    assert torch.equal(both.index([4, 0]).betas, torch.stack([b.betas[2], a.betas[0]]))
    half = a.to(torch.float32)
    assert half.dtype == torch.float32 and half.betas.dtype == torch.float32
    grads = BodyParams.zeros(1).requires_grad_()
    assert grads.body_pose.requires_grad and not grads.betas.requires_grad
    loss = (grads.body_pose * 2).sum()
    assert not grads.detach().body_pose.requires_grad and loss.requires_grad


def test_registry_lists_backends_and_rejects_unknown_names() -> None:
    assert body_model_names() == ("mannequin", "smplx")
    assert "mannequin" in available_body_models()
    with pytest.raises(FavorError) as err:
        get_body_model("smpl-y")
    assert err.value.type == "body-model-unavailable" and err.value.status == 503
    assert "mannequin, smplx" in err.value.detail and err.value.problem()["choices"] == ["mannequin", "smplx"]
    with pytest.raises(FavorError, match="betas must be 10"):
        get_body_model("mannequin", betas=[0.0] * 3)
    assert isinstance(get_body_model(), MannequinBody)  # the settings default
