"""Retargeting our SMPL-X motion onto Anny (favor.body.anny_body), the held-out check's second body.

Needs the optional ``anny`` package (``pip install -e '.[heldout]'``); skipped without it.  The
first Anny build on a machine fills its asset cache (minutes, once); afterwards the module runs in
about 15 s, most of it the shape fit.
"""

from __future__ import annotations

import importlib.util
import math

import numpy as np
import pytest
import roma
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyParams, get_body_model, standing_at
from favor.body.anny_body import JOINT_BONES, SEGMENT_CHILD, anny_unavailable_reason
from favor.errors import FavorError

pytestmark = [pytest.mark.unit, pytest.mark.timeout(900)]
needs_anny = pytest.mark.skipif(
    importlib.util.find_spec("anny") is None, reason="anny is not installed (pip install -e '.[heldout]')"
)
N = SMPLX_JOINT_NAMES.index


@pytest.fixture(scope="module")
def retarget():
    from favor.body.anny_body import AnnyRetarget

    return AnnyRetarget(get_body_model("mannequin"))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


@needs_anny
def test_fit_matches_our_stature(retarget) -> None:
    ours, anny = retarget.fit.stature_m
    assert abs(ours - anny) < 0.02
    assert all(0.0 <= v <= 1.0 for v in retarget.fit.phenotypes.values())
    # the arms decide where the hands go: their lengths come within 2 cm of ours
    for seg in ("left_shoulder-left_elbow", "left_elbow-left_wrist", "left_wrist-left_middle1"):
        assert abs(retarget.fit.residual_mm[seg]) < 20.0, seg


@needs_anny
def test_zero_pose_puts_anny_in_our_t_pose(retarget) -> None:
    """Our rest (all-zero parameters) maps to Anny standing in our T-pose: every limb segment points our way."""
    ours = get_body_model("mannequin").template_joints
    for joint, child in SEGMENT_CHILD.items():
        a = retarget.tpose_joints[N(child)] - retarget.tpose_joints[N(joint)]
        b = ours[N(child)] - ours[N(joint)]
        assert _angle_deg(a, b) < 1.0, (joint, child)


@needs_anny
def test_undoing_the_alignment_gives_anny_its_own_rest(retarget) -> None:
    """Joint rotations G_j = C_j^-1 must give every Anny bone its rest orientation (the alignment is all there is)."""
    G = torch.as_tensor(np.transpose(retarget.alignment, (0, 2, 1)), dtype=torch.float32)[None]
    D = retarget.pose_parameters(G, torch.zeros(1, 3))
    out = retarget.model(pose_parameters=D, phenotype_kwargs=retarget.phenotype_parameters)
    got = out["bone_poses"][0, :, :3, :3].double().numpy()
    np.testing.assert_allclose(got, retarget.rest_rotations, atol=1e-5)


@needs_anny
def test_one_joint_rotation_moves_the_matching_bone_the_same_way(retarget) -> None:
    params = BodyParams.zeros(2)
    params.body_pose[1, N("left_elbow") - 1] = torch.tensor([0.0, 1.0, 0.0])  # 57 deg about y
    rot = retarget.bone_rotations(params).double().numpy()
    bone = {label: i for i, label in enumerate(retarget.model.bone_labels)}
    expected = roma.rotvec_to_rotmat(torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)).numpy()
    for label in ("lowerarm01.L", "lowerarm02.L", "wrist.L", "finger3-2.L"):
        np.testing.assert_allclose(rot[1, bone[label]] @ rot[0, bone[label]].T, expected, atol=1e-5)
    for label in ("upperarm01.L", "lowerarm01.R", "spine01", "foot.L"):
        np.testing.assert_allclose(rot[1, bone[label]], rot[0, bone[label]], atol=1e-6)
    # and the forearm then points where ours does
    _, joints = retarget.forward(params)
    with torch.no_grad():
        ours = get_body_model("mannequin")(params).joints.double().numpy()
    j = joints.double().numpy()
    a = j[1, N("left_wrist")] - j[1, N("left_elbow")]
    b = ours[1, N("left_wrist")] - ours[1, N("left_elbow")]
    assert _angle_deg(a, b) < 1.0


@needs_anny
def test_standing_body_puts_anny_feet_on_the_floor(retarget) -> None:
    model = get_body_model("mannequin")
    params = standing_at(model, None, 0.3, -0.9, 1.2)
    verts = retarget.vertices(params).double().numpy()[0]
    soles = verts[retarget.regions.soles]
    assert abs(soles[:, 2].min()) < 0.01  # within 1 cm of the floor (z = 0)
    assert verts[:, 2].min() > -0.01  # nothing below it
    pelvis = model(params).joints[0, 0].double().numpy()
    assert np.linalg.norm(soles.mean(axis=0)[:2] - pelvis[:2]) < 0.15  # standing under the pelvis


@needs_anny
def test_regions_cover_hands_and_soles(retarget) -> None:
    r = retarget.regions
    assert len(r.right_hand.vertices) > 500 and len(r.left_hand.vertices) > 500
    tv = retarget.tpose_vertices
    # the right hand is on the right (-x in the canonical frame), the soles are the lowest points
    assert tv[r.right_hand.vertices, 0].mean() < -0.5 < 0.5 < tv[r.left_hand.vertices, 0].mean()
    assert tv[r.soles, 1].max() < tv[:, 1].min() + 0.05
    assert set(JOINT_BONES) <= set(SMPLX_JOINT_NAMES)


def test_missing_anny_is_a_clear_problem(monkeypatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "anny" else real(name, *a))
    reason = anny_unavailable_reason()
    assert reason is not None and "pip install" in reason and "heldout" in reason
    from favor.eval.heldout import run_heldout_eval

    with pytest.raises(FavorError) as e:
        run_heldout_eval(pipeline=lambda *a: pytest.fail("must not run the pipeline without anny"))
    assert e.value.type == "body-model-unavailable"


@needs_anny
def test_root_conventions_differ_only_horizontally_forwards(retarget) -> None:
    from favor.body.anny_body import AnnyRetarget

    pelvis = AnnyRetarget(get_body_model("mannequin"), phenotypes=retarget.fit.phenotypes, root="pelvis")
    assert pelvis.delta[0] == retarget.delta[0] == 0.0 and pelvis.delta[2] == 0.0
    assert pelvis.delta[1] == pytest.approx(retarget.delta[1])
    # the default puts Anny's shoulder line over ours in the T-pose
    ours = get_body_model("mannequin").template_joints
    sh = [N("left_shoulder"), N("right_shoulder")]
    assert abs(retarget.tpose_joints[sh, 2].mean() - ours[sh, 2].mean()) < 1e-6
    with pytest.raises(ValueError, match="root must be one of"):
        AnnyRetarget(get_body_model("mannequin"), phenotypes=retarget.fit.phenotypes, root="feet")  # type: ignore[arg-type]
