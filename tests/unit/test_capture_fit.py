"""The body fit on synthetic markers with ground truth (vertex markers placed here, not a preset)."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
import torch

from favor.body import SMPLX_JOINT_NAMES, get_body_model, standing_at
from favor.capture.config import FitConfig
from favor.capture.fit import fit_body
from favor.capture.fit_init import build_rig, kabsch_batch, marker_points
from favor.capture.landmarks import landmark_vertices
from favor.errors import FavorError

pytestmark = pytest.mark.unit

PLUG_IN_GAIT_LIKE = (
    "left_head_front", "right_head_front", "left_head_back", "right_head_back", "c7", "t10", "jugular_notch",
    "xiphoid", "right_scapula", "left_acromion", "right_acromion", "left_upper_arm", "right_upper_arm",
    "left_elbow_lateral", "right_elbow_lateral", "left_forearm", "right_forearm", "left_radial_styloid",
    "right_radial_styloid", "left_ulnar_styloid", "right_ulnar_styloid", "left_index_metacarpal",
    "right_index_metacarpal", "left_asis", "right_asis", "left_psis", "right_psis", "left_thigh", "right_thigh",
    "left_knee_lateral", "right_knee_lateral", "left_shank", "right_shank", "left_malleolus_lateral",
    "right_malleolus_lateral", "left_heel", "right_heel", "left_toe", "right_toe",
)  # fmt: skip
UPPER = tuple(
    n for n in PLUG_IN_GAIT_LIKE if not any(k in n for k in ("thigh", "knee", "shank", "malleolus", "heel", "toe"))
)
RATE = 50.0
FRAMES = 100
OFFSET = 0.0095
BODY = tuple(range(1, 22))


def _motion(body, frames: int = FRAMES):
    """Standing, the right arm swinging and reaching, the left knee bending, a slow walk forward (2 s at 50 Hz)."""
    base = standing_at(body, None, 0.3, -0.2, 0.4)
    t = torch.arange(frames, dtype=torch.float32) / RATE
    p = base.index([0] * frames).clone()
    sh, el = SMPLX_JOINT_NAMES.index("right_shoulder") - 1, SMPLX_JOINT_NAMES.index("right_elbow") - 1
    hip, knee = SMPLX_JOINT_NAMES.index("left_hip") - 1, SMPLX_JOINT_NAMES.index("left_knee") - 1
    p.body_pose[:, sh, 2] += 0.7 * torch.sin(2.0 * t)
    p.body_pose[:, sh, 1] -= 0.5 * torch.sin(1.3 * t).clamp(min=0)
    p.body_pose[:, el, 1] += 0.5 + 0.4 * torch.sin(3.0 * t)
    p.body_pose[:, hip, 0] -= 0.4 * torch.sin(2.5 * t).clamp(min=0)
    p.body_pose[:, knee, 0] += 0.7 * torch.sin(2.5 * t).clamp(min=0)
    p.transl[:, 0] += 0.15 * t
    return p


def _markers(body, params, names, seed: int = 0, noise_m: float = 0.003, drop: float = 0.1):
    ids = landmark_vertices(body, names)
    rig = build_rig(body, ids, np.full(len(ids), OFFSET))
    with torch.no_grad():
        out = body.forward_vertices(params, ids)
        pts = marker_points(out, rig, torch.as_tensor(rig.base_offsets, dtype=torch.float32)).double().numpy()
    rng = np.random.default_rng(seed)
    pts = pts + rng.normal(0.0, noise_m, pts.shape)
    T, M = pts.shape[:2]
    target = int(drop * T * M)
    while np.isnan(pts[..., 0]).sum() < target:  # gaps in runs of 5-15 frames
        m, s = int(rng.integers(M)), int(rng.integers(T))
        pts[s : s + int(rng.integers(5, 16)), m] = np.nan
    return pts, ids


def _joint_error_mm(body, fitted, truth) -> float:
    with torch.no_grad():
        a = body(fitted).joints[:, BODY].double()
        b = body(truth).joints[:, BODY].double()
    return float((a - b).norm(dim=-1).mean()) * 1000.0


@pytest.fixture(scope="module")
def body():
    return get_body_model("mannequin")


@pytest.fixture(scope="module")
def full_fit(body):
    truth = _motion(body)
    pts, ids = _markers(body, truth, PLUG_IN_GAIT_LIKE)
    pts[40:42] = np.nan  # two frames without any marker
    return truth, pts, fit_body(pts, RATE, ids, np.full(len(ids), OFFSET), body, PLUG_IN_GAIT_LIKE)


def test_fit_recovers_the_joints_within_25_mm(body, full_fit):
    truth, pts, fit = full_fit
    assert fit.num_frames == FRAMES
    assert fit.params.betas.shape == (FRAMES, 10)
    assert _joint_error_mm(body, fit.params, truth) <= 25.0
    observed = fit.residual_mm[np.isfinite(pts).all(axis=-1)]
    assert np.isfinite(observed).all()
    assert np.sqrt(np.mean(observed**2)) <= 15.0  # 3 mm noise per axis is 5.2 mm per marker
    assert np.isnan(fit.residual_mm[~np.isfinite(pts).all(axis=-1)]).all()


def test_frames_without_markers_are_interpolated_and_warned(body, full_fit):
    truth, _, fit = full_fit
    assert any("see no marker" in w for w in fit.warnings)
    with torch.no_grad():
        gap = body(fit.params.index([40, 41])).joints[:, BODY]
        true = body(truth.index([40, 41])).joints[:, BODY]
    assert float((gap - true).norm(dim=-1).mean()) < 0.05


def test_upper_body_markers_give_standing_legs(body):
    truth = _motion(body, 60)
    pts, ids = _markers(body, truth, UPPER, drop=0.0)
    pts[..., 2] -= 0.5  # a lab whose z = 0 is half a metre above its floor (or a seated subject)
    fit = fit_body(pts, RATE, ids, np.full(len(ids), OFFSET), body, UPPER, replace(FitConfig(), shape_search=1))
    (note,) = [w for w in fit.warnings if "no leg marker is seen" in w]
    depth = re.search(r"reach ([0-9.]+) m below", note)
    assert depth is not None and 0.45 <= float(depth.group(1)) <= 0.55
    truth.transl[:, 2] -= 0.5
    legs = [SMPLX_JOINT_NAMES.index(f"{s}_{j}") - 1 for s in ("left", "right") for j in ("hip", "knee", "ankle")]
    # the left knee bends in the truth, but no marker sees it: the prior keeps the legs standing (rest pose)
    assert float(fit.params.body_pose[:, legs].abs().max()) < 0.15
    with torch.no_grad():
        arm = SMPLX_JOINT_NAMES.index("right_wrist")
        err = (body(fit.params).joints[:, arm] - body(truth).joints[:, arm]).norm(dim=-1).mean()
    assert float(err) < 0.03


def test_too_few_markers_is_a_problem(body):
    pts = np.full((10, 5, 3), np.nan)
    pts[:, :3] = 0.5
    with pytest.raises(FavorError) as e:
        fit_body(pts, 100.0, np.arange(5), np.full(5, OFFSET), body, tuple("abcde"))
    assert e.value.type == "too-few-markers"


def test_kabsch_batch_recovers_a_rigid_motion_with_gaps():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(6, 3))
    import roma

    R = roma.random_rotmat(5, dtype=torch.float64).numpy()
    t = rng.normal(size=(5, 3))
    y = np.einsum("tij,kj->tki", R, x) + t[:, None]
    y[1, 2] = np.nan
    y[4, :4] = np.nan
    R_fit, t_fit, solved = kabsch_batch(x, y)
    assert solved.tolist() == [True, True, True, True, False]
    assert np.abs(R_fit[:4] - R[:4]).max() < 1e-9
    assert np.abs(t_fit[:4] - t[:4]).max() < 1e-9
