"""The SMPL-X npz backend on small random model files in the official layout."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import roma
import torch

from favor.body import SMPLX_JOINT_NAMES, SMPLX_PARENTS, BodyParams, SMPLXBody, clear_body_model_cache, get_body_model
from favor.errors import FavorError
from favor.settings import get_settings

pytestmark = pytest.mark.unit

V = 120
J = 55
ELBOW = SMPLX_JOINT_NAMES.index("left_elbow")
SHOULDER = SMPLX_JOINT_NAMES.index("left_shoulder")
SPINE = SMPLX_JOINT_NAMES.index("spine1")


def descendants(joint: int) -> set[int]:
    out = {joint}
    for j in range(1, J):
        if SMPLX_PARENTS[j] in out:
            out.add(j)
    return out


def fake_model(path: Path, *, pose_blend: bool = True, seed: int = 0, **overrides: np.ndarray) -> Path:
    """A random SMPL-X-shaped npz: vertices 0..39 ride the left elbow alone, 40..79 are split
    half/half between the elbow and the shoulder, 80.. belong to spine1 alone."""
    rng = np.random.default_rng(seed)
    weights = np.zeros((V, J))
    weights[:40, ELBOW] = 1.0
    weights[40:80, [ELBOW, SHOULDER]] = 0.5
    weights[80:, SPINE] = 1.0
    regressor = np.zeros((J, V))
    for j in range(J):
        regressor[j, rng.choice(V, size=4, replace=False)] = 0.25
    kintree = np.stack([np.array([2**32 - 1, *SMPLX_PARENTS[1:]], dtype=np.int64), np.arange(J)])
    arrays = {
        "v_template": rng.normal(size=(V, 3)) * 0.3,
        "f": rng.integers(0, V, size=(200, 3)).astype(np.int32),
        "shapedirs": rng.normal(size=(V, 3, 20)) * 0.01,
        "posedirs": rng.normal(size=(V, 3, (J - 1) * 9)) * (0.01 if pose_blend else 0.0),
        "J_regressor": regressor,
        "weights": weights,
        "kintree_table": kintree,
        "hands_meanl": rng.normal(size=45) * 0.2,
        "hands_meanr": rng.normal(size=45) * 0.2,
    }
    arrays.update(overrides)
    np.savez(path, **arrays)
    return path


@pytest.fixture
def model_file(tmp_path: Path) -> Path:
    return fake_model(tmp_path / "SMPLX_NEUTRAL.npz")


@pytest.fixture(autouse=True)
def _fresh_settings() -> Iterator[None]:
    get_settings.cache_clear()
    clear_body_model_cache()
    yield
    get_settings.cache_clear()
    clear_body_model_cache()


def test_zero_pose_and_shape_give_the_template(model_file: Path) -> None:
    model = SMPLXBody(model_file, flat_hand_mean=True)
    out = model(BodyParams.zeros(2, torch.float64))
    template = np.load(model_file)["v_template"]
    assert np.allclose(out.vertices.numpy(), template[None], atol=1e-12)
    assert out.joints.shape == (2, 55, 3)
    assert np.allclose(out.joints[0].numpy(), np.load(model_file)["J_regressor"] @ template, atol=1e-12)


def test_mean_hands_are_the_default(model_file: Path) -> None:
    data = np.load(model_file)
    curled = SMPLXBody(model_file)(BodyParams.zeros(1, torch.float64))
    flat = BodyParams.zeros(1, torch.float64)
    flat.left_hand_pose = torch.as_tensor(data["hands_meanl"]).reshape(1, 15, 3)
    flat.right_hand_pose = torch.as_tensor(data["hands_meanr"]).reshape(1, 15, 3)
    expected = SMPLXBody(model_file, flat_hand_mean=True)(flat)
    assert torch.allclose(curled.vertices, expected.vertices, atol=1e-12)


def test_one_joint_rotation_moves_exactly_its_weighted_vertices(tmp_path: Path) -> None:
    path = fake_model(tmp_path / "m.npz", pose_blend=False)
    model = SMPLXBody(path, flat_hand_mean=True)
    template = np.load(path)["v_template"]
    rest_joints = np.load(path)["J_regressor"] @ template
    params = BodyParams.zeros(1, torch.float64)
    rotvec = torch.tensor([0.4, -0.9, 0.2], dtype=torch.float64)
    params.body_pose[0, ELBOW - 1] = rotvec
    out = model(params).vertices[0].numpy()

    rot = roma.rotvec_to_rotmat(rotvec).numpy()
    rigid = (template - rest_joints[ELBOW]) @ rot.T + rest_joints[ELBOW]
    assert np.allclose(out[:40], rigid[:40], atol=1e-12)
    assert np.allclose(out[40:80], 0.5 * rigid[40:80] + 0.5 * template[40:80], atol=1e-12)
    assert np.allclose(out[80:], template[80:], atol=1e-12)
    assert np.abs(out[:40] - template[:40]).max() > 0.05
    # the joint itself and everything that is not its descendant stay put
    joints = model(params).joints[0].numpy()
    still = [j for j in range(J) if j not in descendants(ELBOW)]
    assert np.allclose(joints[still], rest_joints[still], atol=1e-12)


def test_pose_blend_shapes_follow_the_official_layout(model_file: Path) -> None:
    model = SMPLXBody(model_file, flat_hand_mean=True)
    data = np.load(model_file)
    params = BodyParams.zeros(1, torch.float64)
    params.body_pose[0, ELBOW - 1] = torch.tensor([0.0, 0.0, 0.7], dtype=torch.float64)
    out = model(params).vertices[0].numpy()
    rot = roma.rotvec_to_rotmat(torch.tensor([0.0, 0.0, 0.7], dtype=torch.float64)).numpy()
    feature = np.zeros((J - 1, 3, 3))
    feature[ELBOW - 1] = rot - np.eye(3)
    # posedirs (V, 3, 486): offset[v, c] = sum_p posedirs[v, c, p] * feature[p]
    offset = np.einsum("vcp,p->vc", data["posedirs"], feature.reshape(-1))
    assert np.allclose(out[80:], data["v_template"][80:] + offset[80:], atol=1e-12)
    assert np.abs(offset[80:]).max() > 1e-3


def test_global_orient_turns_about_the_shaped_pelvis(model_file: Path) -> None:
    model = SMPLXBody(model_file, flat_hand_mean=True)
    data = np.load(model_file)
    params = BodyParams.zeros(1, torch.float64)
    params.betas = torch.tensor(np.random.default_rng(5).normal(size=(1, 10)))
    params.global_orient = torch.tensor([[1.0, 0.5, -0.3]], dtype=torch.float64)
    params.transl = torch.tensor([[0.2, 1.0, -3.0]], dtype=torch.float64)
    out = model(params).vertices[0].numpy()
    shaped = data["v_template"] + np.einsum("vcl,l->vc", data["shapedirs"][:, :, :10], params.betas[0].numpy())
    pelvis = (data["J_regressor"] @ shaped)[0]
    rot = roma.rotvec_to_rotmat(params.global_orient[0]).numpy()
    expected = (shaped - pelvis) @ rot.T + pelvis + params.transl[0].numpy()
    assert np.allclose(out, expected, atol=1e-12)


def test_gradients_are_finite_for_every_parameter(model_file: Path) -> None:
    model = SMPLXBody(model_file)
    params = BodyParams.zeros(3, torch.float64)
    params.body_pose = torch.randn(3, 21, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 0.3
    params.requires_grad_(names=list(params.tensors()))
    out = model(params)
    (out.vertices.square().sum() + out.joints.sum()).backward()
    for name, tensor in params.tensors().items():
        assert tensor.grad is not None and torch.isfinite(tensor.grad).all(), name
    for name in ("global_orient", "body_pose", "transl", "betas"):
        assert getattr(params, name).grad.abs().max() > 1e-4, name


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FavorError) as err:
        SMPLXBody(tmp_path / "nope.npz")
    assert err.value.type == "body-model-unavailable" and "nope.npz" in err.value.detail
    with pytest.raises(FavorError) as err:
        get_body_model("smplx")
    assert "FAVOR_SMPLX_MODEL_PATH" in err.value.detail and "mannequin" in err.value.detail


@pytest.mark.parametrize(
    ("corruption", "message"),
    [
        ("garbage", "not a readable .npz"),
        ("no_weights", "lacks keys ['weights']"),
        ("posedirs", "posedirs has shape (486, 360), expected (120, 3, 486)"),
        ("few_betas", "shapedirs has 5 components"),
        ("nan", "non-finite"),
        ("tree", "kintree_table is not the SMPL-X joint tree"),
    ],
)
def test_corrupt_file_is_a_clear_error(tmp_path: Path, corruption: str, message: str) -> None:
    path = tmp_path / "bad.npz"
    good = dict(np.load(fake_model(tmp_path / "good.npz")))
    if corruption == "garbage":
        path.write_bytes(b"PK\x03\x04 not really a zip")
    elif corruption == "no_weights":
        np.savez(path, **{k: v for k, v in good.items() if k != "weights"})
    elif corruption == "posedirs":
        fake_model(path, posedirs=good["posedirs"].reshape(V * 3, -1).T)
    elif corruption == "few_betas":
        fake_model(path, shapedirs=good["shapedirs"][:, :, :5])
    elif corruption == "nan":
        fake_model(path, v_template=np.full((V, 3), np.nan))
    else:
        fake_model(path, kintree_table=np.stack([np.roll(good["kintree_table"][0], 1), np.arange(J)]))
    with pytest.raises(FavorError) as err:
        SMPLXBody(path)
    assert err.value.type == "body-model-unavailable" and err.value.status == 503
    assert message in err.value.detail


def test_settings_select_the_backend_and_the_file(model_file: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FAVOR_BODY_MODEL", "smplx")
    monkeypatch.setenv("FAVOR_SMPLX_MODEL_PATH", str(model_file))
    get_settings.cache_clear()
    model = get_body_model()
    assert isinstance(model, SMPLXBody) and model.model_path == model_file.resolve()
    assert get_body_model() is model
    assert model.faces.dtype == np.int64 and model.num_vertices == V
