"""Lifting maths: back-projection, oriented-box fitting, robust multi-view fusion, 3D IoU."""

from __future__ import annotations

import math

import numpy as np
import pytest

from favor.grounding.cameras import Camera, intrinsics_from_fov, look_at
from favor.grounding.detect import Detection2D
from favor.grounding.lift import (
    LiftSettings,
    OrientedBox3D,
    ViewEvidence,
    box_iou_3d,
    fit_oriented_box,
    fuse_views,
)

pytestmark = pytest.mark.unit


def box_surface(center, size, yaw, n=4000, seed=0) -> np.ndarray:
    """Points on the faces of a z-rotated box (a stand-in for back-projected depth)."""
    rng = np.random.default_rng(seed)
    local = rng.uniform(-0.5, 0.5, size=(n, 3))
    axis = rng.integers(0, 3, size=n)
    local[np.arange(n), axis] = np.where(rng.random(n) < 0.5, -0.5, 0.5)
    local *= np.asarray(size)
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return local @ R.T + np.asarray(center)


def test_project_and_backproject_round_trip() -> None:
    K = intrinsics_from_fov(200, 200, 50.0)
    cam = Camera(K, look_at(np.array([1.0, -1.0, 1.5]), np.array([0.0, 0.0, 0.7])), 200, 200)
    pts = np.random.default_rng(1).uniform(-0.2, 0.2, size=(50, 3)) + np.array([0.0, 0.0, 0.7])
    uv, z = cam.project(pts)
    np.testing.assert_allclose(cam.backproject(uv[:, 0], uv[:, 1], z), pts, atol=1e-9)
    # the look-at target projects to the principal point
    uv0, _ = cam.project(np.array([[0.0, 0.0, 0.7]]))
    np.testing.assert_allclose(uv0[0], K[:2, 2], atol=1e-9)


@pytest.mark.parametrize("yaw", [0.0, 0.4, -1.2, 1.5])
def test_fit_recovers_a_rotated_box(yaw: float) -> None:
    pts = box_surface([0.3, -0.2, 0.8], [0.3, 0.1, 0.05], yaw)
    box = fit_oriented_box(pts, trim=0.0)
    np.testing.assert_allclose(box.center, [0.3, -0.2, 0.8], atol=2e-3)
    np.testing.assert_allclose(box.size, [0.3, 0.1, 0.05], atol=3e-3)
    d = (box.yaw - yaw + math.pi / 2) % math.pi - math.pi / 2  # yaw is defined modulo π
    assert abs(d) < 0.02


def test_square_footprint_uses_the_min_area_rectangle() -> None:
    """PCA axes of a square are arbitrary; the fitted box still hugs it."""
    pts = box_surface([0, 0, 0.1], [0.2, 0.2, 0.2], 0.5)
    box = fit_oriented_box(pts, trim=0.0)
    np.testing.assert_allclose(box.size, [0.2, 0.2, 0.2], atol=3e-3)


def test_round_footprint_gets_yaw_zero() -> None:
    rng = np.random.default_rng(2)
    a = rng.uniform(0, 2 * np.pi, 3000)
    z = rng.uniform(0.0, 0.3, 3000)
    pts = np.c_[0.04 * np.cos(a) + 0.1, 0.04 * np.sin(a), z]
    box = fit_oriented_box(pts, trim=0.0)
    assert box.yaw == 0.0
    np.testing.assert_allclose(box.size, [0.08, 0.08, 0.3], atol=1e-3)


def test_iou_3d() -> None:
    a = OrientedBox3D(np.array([0.0, 0.0, 0.5]), np.array([1.0, 1.0, 1.0]), 0.0)
    assert box_iou_3d(a, a) == pytest.approx(1.0)
    b = OrientedBox3D(np.array([0.5, 0.0, 0.5]), np.array([1.0, 1.0, 1.0]), 0.0)
    assert box_iou_3d(a, b) == pytest.approx(0.5 / 1.5)
    c = OrientedBox3D(np.array([3.0, 0.0, 0.5]), np.array([1.0, 1.0, 1.0]), 0.0)
    assert box_iou_3d(a, c) == 0.0
    r = OrientedBox3D(np.array([0.0, 0.0, 0.5]), np.array([1.0, 1.0, 1.0]), math.pi / 4)
    inter = 2 * (math.sqrt(2) - 1)  # regular octagon of a unit square and its 45° copy
    assert box_iou_3d(a, r) == pytest.approx(inter / (2 - inter), rel=1e-6)


def _evidence(view: int, pts: np.ndarray, score: float = 1.0) -> ViewEvidence:
    det = Detection2D(view, 0, np.array([0.0, 0.0, 1.0, 1.0]), score, np.ones((1, 1), bool))
    return ViewEvidence(det, pts, np.median(pts, axis=0))


def test_fusion_rejects_a_view_that_saw_something_else() -> None:
    truth = box_surface([0.2, 0.1, 0.85], [0.08, 0.08, 0.1], 0.0)
    parts = np.array_split(truth, 5)
    wrong = box_surface([-0.4, -0.2, 0.9], [0.1, 0.1, 0.2], 0.0, seed=5)
    ev = [_evidence(i, p) for i, p in enumerate(parts)] + [_evidence(5, wrong, score=0.9)]
    lifted = fuse_views(ev, LiftSettings())
    assert lifted is not None
    assert lifted.outlier_views == (5,) and lifted.inlier_views == (0, 1, 2, 3, 4)
    np.testing.assert_allclose(lifted.box.center, [0.2, 0.1, 0.85], atol=5e-3)
    agree = fuse_views([_evidence(i, p) for i, p in enumerate(parts)], LiftSettings())
    assert agree is not None and agree.confidence > lifted.confidence


def test_single_view_has_weak_confidence() -> None:
    pts = box_surface([0, 0, 0.05], [0.1, 0.1, 0.1], 0.0)
    one = fuse_views([_evidence(0, pts)])
    three = fuse_views([_evidence(i, p) for i, p in enumerate(np.array_split(pts, 3))])
    assert one is not None and three is not None
    assert one.confidence == pytest.approx(1 / 3)
    assert three.confidence == pytest.approx(1.0)


def test_box_above_the_support_is_snapped_down_to_it() -> None:
    pts = box_surface([0, 0, 0.78], [0.08, 0.08, 0.06], 0.0)  # bottom at 0.75 + 1.2 cm hidden
    lifted = fuse_views([_evidence(i, p) for i, p in enumerate(np.array_split(pts, 3))], support_z=0.738)
    assert lifted is not None
    assert lifted.box.bottom_center[2] == pytest.approx(0.738)
    floating = fuse_views([_evidence(0, pts)], support_z=0.60)  # 15 cm above: left alone
    assert floating is not None and floating.box.bottom_center[2] == pytest.approx(0.75, abs=2e-3)


def test_no_evidence_gives_none() -> None:
    assert fuse_views([]) is None
    assert fuse_views([_evidence(0, np.zeros((3, 3)))]) is None  # below min_points
