"""PSKL-J: identities, smooth vs jittery motion, asymmetry, lengths and frame rates."""

from __future__ import annotations

import numpy as np
import pytest

from favor.errors import FavorError
from favor.metrics import joint_accelerations, kl_divergence, power_spectra, pskl_j

pytestmark = pytest.mark.unit

FPS = 30


def _smooth(t: np.ndarray, joints: int = 4) -> np.ndarray:
    """(T, J, 3) joints swinging at 0.5 Hz with per-joint, per-axis phases, metres."""
    phase = np.arange(joints)[:, None] * 0.3 + np.arange(3)[None] * 0.7
    return 0.1 * np.sin(2 * np.pi * 0.5 * t[:, None, None] + phase)


@pytest.fixture(scope="module")
def smooth() -> np.ndarray:
    return _smooth(np.arange(120) / FPS)


@pytest.fixture(scope="module")
def jittery(smooth: np.ndarray) -> np.ndarray:
    return smooth + np.random.default_rng(0).normal(0.0, 0.005, smooth.shape)


def test_identical_sequences_score_zero(smooth: np.ndarray, jittery: np.ndarray) -> None:
    assert pskl_j(smooth, smooth, FPS) == (0.0, 0.0)
    assert pskl_j(jittery, jittery.copy(), FPS) == pytest.approx((0.0, 0.0), abs=1e-12)


def test_jitter_against_a_smooth_reference_is_clearly_positive_both_ways(
    smooth: np.ndarray, jittery: np.ndarray
) -> None:
    score = pskl_j(jittery, smooth, FPS)
    assert score.gt_to_pred > 1.0
    assert score.pred_to_gt > 1.0


def test_directions_are_asymmetric_and_swap_with_the_arguments(smooth: np.ndarray, jittery: np.ndarray) -> None:
    jitter_pred = pskl_j(jittery, smooth, FPS)
    smooth_pred = pskl_j(smooth, jittery, FPS)
    # A jittery prediction has frequencies the smooth reference lacks: pred -> gt dominates.
    assert jitter_pred.pred_to_gt > 1.5 * jitter_pred.gt_to_pred
    assert smooth_pred.gt_to_pred == pytest.approx(jitter_pred.pred_to_gt)
    assert smooth_pred.pred_to_gt == pytest.approx(jitter_pred.gt_to_pred)


def test_reference_at_another_frame_rate_is_resampled(smooth: np.ndarray) -> None:
    gt_45 = _smooth(np.arange(180) / 45.0)  # the same 4 s motion at 45 fps
    resampled = pskl_j(smooth, gt_45, FPS, gt_fps=45)
    assert max(resampled) < 0.5
    # Treating the 45 fps frames as 30 fps ones slows the motion down and is scored as different.
    assert min(pskl_j(smooth, gt_45, FPS)) > 2.0


def test_different_lengths_pad_or_crop(smooth: np.ndarray, jittery: np.ndarray) -> None:
    prefix = smooth[:90]
    assert pskl_j(smooth, prefix, FPS, align="crop") == pytest.approx((0.0, 0.0), abs=1e-12)
    padded = pskl_j(smooth, prefix, FPS, align="pad")
    assert all(np.isfinite(padded)) and min(padded) >= 0.0
    # Padding keeps the jitter of the longer prediction visible.
    assert min(pskl_j(jittery, prefix, FPS)) > 1.0
    with pytest.raises(FavorError, match="pad, crop"):
        pskl_j(smooth, prefix, FPS, align="stretch")  # type: ignore[arg-type]


def test_batches_sum_spectra(smooth: np.ndarray, jittery: np.ndarray) -> None:
    batch = np.stack([smooth, smooth])
    assert pskl_j(batch, smooth, FPS) == pytest.approx((0.0, 0.0), abs=1e-12)
    mixed = pskl_j(np.stack([smooth, jittery]), smooth, FPS)
    assert 0.0 < mixed.pred_to_gt < pskl_j(jittery, smooth, FPS).pred_to_gt


def test_acceleration_of_a_parabola_is_exact() -> None:
    t = np.arange(10) / FPS
    joints = np.zeros((10, 1, 3))
    joints[:, 0, 2] = 0.5 * -9.81 * t**2
    acc = joint_accelerations(joints, FPS)
    assert acc.shape == (8, 1, 3)
    np.testing.assert_allclose(acc[:, 0, 2], -9.81)
    np.testing.assert_allclose(acc[:, 0, :2], 0.0)


def test_spectra_are_distributions_and_kl_is_nonnegative(jittery: np.ndarray) -> None:
    acc = joint_accelerations(jittery, FPS)
    ps = power_spectra(acc)
    assert ps.shape == (4 * 3, acc.shape[0])
    np.testing.assert_allclose(ps.sum(axis=1), 1.0)
    still = power_spectra(np.zeros((8, 1, 3)))
    np.testing.assert_allclose(still, 1.0 / 8)  # no motion: uniform, not NaN
    assert np.all(kl_divergence(ps[::-1], ps) >= 0.0)


def test_input_errors(smooth: np.ndarray) -> None:
    with pytest.raises(FavorError, match="at least 3 frames"):
        pskl_j(smooth[:2], smooth, FPS)
    with pytest.raises(FavorError, match="joints"):
        pskl_j(smooth, smooth[:, :2], FPS)
    with pytest.raises(FavorError, match="fps"):
        pskl_j(smooth, smooth, 0)
