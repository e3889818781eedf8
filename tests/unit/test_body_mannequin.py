"""The torch mannequin against the package's own numpy runtime, and its autograd."""

from __future__ import annotations

import mannequin
import numpy as np
import pytest
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyParams, MannequinBody, get_body_model

pytestmark = pytest.mark.unit

GOLDEN_TOL_M = 1e-5


def random_params(rng: np.random.Generator, batch: int, dtype: torch.dtype = torch.float64) -> BodyParams:
    def t(*shape: int, scale: float) -> torch.Tensor:
        return torch.tensor(rng.normal(size=(batch, *shape)) * scale, dtype=dtype)

    params = BodyParams.zeros(batch, dtype)
    params.global_orient = t(3, scale=1.2)
    params.body_pose = t(21, 3, scale=0.5)
    params.left_hand_pose = t(15, 3, scale=0.4)
    params.right_hand_pose = t(15, 3, scale=0.4)
    params.jaw_pose = t(3, scale=0.3)
    params.transl = t(3, scale=1.0)
    params.betas = t(10, scale=1.0)
    return params


def reference_vertices(params: BodyParams, row: int) -> np.ndarray:
    """The package's numpy vertices for one row (float64 pose), SMPL-X fields mapped to its pose dict."""
    ref = mannequin.Mannequin("wooden", shape=params.betas[row].numpy().astype(np.float32))
    p = params.index(row)
    pose = {
        "body_pose": p.body_pose.numpy(),
        "hand_pose": np.concatenate([p.left_hand_pose.numpy(), p.right_hand_pose.numpy()], axis=1),
        "head_pose": np.zeros((1, 3, 3)),
        "pelvis_rotation": p.global_orient.numpy(),
        "global_rotation": np.zeros((1, 3)),
        "global_translation": p.transl.numpy(),
    }
    return ref.vertices(pose)[0]


@pytest.fixture(scope="module")
def model() -> MannequinBody:
    return MannequinBody()


def test_vertices_match_the_package_on_random_poses_and_shapes(model: MannequinBody) -> None:
    rng = np.random.default_rng(7)
    params = random_params(rng, 8)  # eight poses, eight shapes, one mixed batch
    ours = model(params).vertices.numpy()
    errors = [np.abs(ours[i] - reference_vertices(params, i)).max() for i in range(8)]
    assert max(errors) <= GOLDEN_TOL_M, errors
    # and the poses are far from trivial: the bodies really moved
    rest = model(BodyParams.zeros(1, torch.float64)).vertices[0].numpy()
    assert min(np.abs(ours[i] - rest).max() for i in range(8)) > 0.3


def test_float32_stays_within_tolerance(model: MannequinBody) -> None:
    params = random_params(np.random.default_rng(3), 2)
    params.betas[:] = params.betas[0]
    ours = model(params.to(torch.float32)).vertices.double().numpy()
    assert ours.dtype == np.float64
    assert np.abs(ours[1] - reference_vertices(params, 1)).max() <= GOLDEN_TOL_M


def test_gradients_at_zero_pose_are_finite_nonzero_and_correct(model: MannequinBody) -> None:
    params = BodyParams.zeros(1, torch.float64).requires_grad_()
    weights = torch.as_tensor(np.random.default_rng(0).normal(size=(model.num_vertices, 3)))
    out = model(params)
    loss = (out.vertices * weights).sum() + out.joints.square().sum()
    loss.backward()
    driven = ("global_orient", "body_pose", "left_hand_pose", "right_hand_pose", "transl")
    for name in driven:
        grad = getattr(params, name).grad
        assert grad is not None and torch.isfinite(grad).all(), name
        assert grad.abs().max() > 1e-3, name
    # every body joint and every finger joint actually drives something
    assert (params.body_pose.grad.abs().sum(-1) > 0).all()
    assert (params.right_hand_pose.grad.abs().sum(-1) > 0).all()

    # directional derivative of the whole pose against central differences
    gen = torch.Generator().manual_seed(0)
    direction = {n: torch.randn(getattr(params, n).shape, generator=gen, dtype=torch.float64) for n in driven}
    analytic = sum((getattr(params, n).grad * d).sum() for n, d in direction.items())

    def loss_at(step: float) -> torch.Tensor:
        moved = params.detach()
        for n, d in direction.items():
            setattr(moved, n, getattr(moved, n) + step * d)
        o = model(moved)
        return (o.vertices * weights).sum() + o.joints.square().sum()

    numeric = (loss_at(1e-6) - loss_at(-1e-6)) / 2e-6
    assert float(analytic) == pytest.approx(float(numeric), rel=1e-6)


def test_global_orient_turns_about_the_pelvis_and_transl_moves_after(model: MannequinBody) -> None:
    params = BodyParams.zeros(1, torch.float64)
    rest = model(params)
    params.global_orient = torch.tensor([[0.3, -1.1, 0.7]], dtype=torch.float64)
    turned = model(params)
    assert torch.allclose(turned.joints[0, 0], rest.joints[0, 0], atol=1e-12)
    assert (turned.vertices - rest.vertices).abs().max() > 0.3
    params.transl = torch.tensor([[1.0, -2.0, 0.5]], dtype=torch.float64)
    moved = model(params)
    assert torch.allclose(
        moved.vertices - turned.vertices, params.transl[:, None].expand_as(moved.vertices), atol=1e-12
    )


def test_joints_follow_smplx_order_with_jaw_and_eyes_at_the_head(model: MannequinBody) -> None:
    params = random_params(np.random.default_rng(1), 1)
    params.betas.zero_()
    out = model(params)
    assert out.joints.shape == (1, 55, 3) and out.joint_rotmats.shape == (1, 55, 3, 3)
    head = SMPLX_JOINT_NAMES.index("head")
    for name in ("jaw", "left_eye_smplhf", "right_eye_smplhf"):
        assert torch.equal(out.joints[0, SMPLX_JOINT_NAMES.index(name)], out.joints[0, head])
    # the package's own joint transforms, by name
    ref = mannequin.Mannequin("wooden")
    transforms = ref.joint_transforms(
        {
            "body_pose": params.body_pose.numpy(),
            "hand_pose": np.concatenate([params.left_hand_pose.numpy(), params.right_hand_pose.numpy()], axis=1),
            "head_pose": np.zeros((1, 3, 3)),
            "pelvis_rotation": params.global_orient.numpy(),
            "global_translation": params.transl.numpy(),
        }
    )[0]
    for ref_name, ours in (
        ("L_Wrist", "left_wrist"),
        ("R_Thumb3", "right_thumb3"),
        ("Spine3", "spine3"),
        ("L_Foot", "left_foot"),
    ):
        j = SMPLX_JOINT_NAMES.index(ours)
        assert np.allclose(out.joints[0, j].numpy(), transforms[ref.joint_index(ref_name), :3, 3], atol=1e-10)


def test_mean_hand_is_the_default_and_flat_hand_is_an_option() -> None:
    curled = MannequinBody()(BodyParams.zeros(1)).vertices
    flat_model = MannequinBody(flat_hand_mean=True)
    flat = flat_model(BodyParams.zeros(1)).vertices
    hand = torch.as_tensor(flat_model.regions.right_hand.vertices)
    assert (curled[0, hand] - flat[0, hand]).norm(dim=-1).max() > 0.02
    # away from the hands nothing changes, and a flat zero pose is the bind-pose skin
    others = torch.ones(flat.shape[1], dtype=torch.bool)
    others[
        torch.as_tensor(np.concatenate([flat_model.regions.right_hand.vertices, flat_model.regions.left_hand.vertices]))
    ] = False
    assert torch.equal(curled[0, others], flat[0, others])
    assert torch.allclose(torch.as_tensor(flat_model.template_vertices, dtype=torch.float32), flat[0], atol=1e-6)


def test_registry_builds_the_default_once_per_shape() -> None:
    a = get_body_model("mannequin")
    assert a is get_body_model("mannequin", betas=[0.0] * 10)
    b = get_body_model("mannequin", betas=[1.0] + [0.0] * 9)
    assert b is not a and float(b.betas[0]) == 1.0
    assert a.faces.dtype == np.int64 and a.faces.shape == (48396, 3) and a.num_vertices == 24256


def test_skin_weights_are_built_once_read_only_and_partition_unity(model: MannequinBody) -> None:
    w = model.skin_weights
    assert w is model.skin_weights and w.shape == (model.num_vertices, 55) and not w.flags.writeable
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-9)
    with pytest.raises(ValueError):
        w[0, 0] = 1.0  # a caller cannot change the model's weights for every later caller
