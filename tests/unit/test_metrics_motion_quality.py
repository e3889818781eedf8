"""Foot skating, penetration depth, vertex speed and floor offset on motions with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from favor.errors import FavorError
from favor.metrics import floor_offset, foot_skating, max_vertex_speed, penetration_depth

pytestmark = pytest.mark.unit

FPS = 30


def _sliding(speed_m_s: float, height: float, frames: int = 31) -> np.ndarray:
    """(T, 3) a point moving along +x at ``speed_m_s`` at a fixed height (z-up)."""
    t = np.arange(frames) / FPS
    return np.stack([speed_m_s * t, np.zeros_like(t), np.full_like(t, height)], axis=-1)


def _box_sdf(points: np.ndarray) -> np.ndarray:
    """Exact SDF of the box [-0.5, 0.5] x [-0.5, 0.5] x [0, 0.75] m (a table), positive outside."""
    centre, half = np.array([0.0, 0.0, 0.375]), np.array([0.5, 0.5, 0.375])
    q = np.abs(points - centre) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def test_a_foot_sliding_at_one_cm_per_second_on_the_floor() -> None:
    s = foot_skating(_sliding(0.01, 0.0), FPS)
    assert s.cm_per_s == pytest.approx(1.0)
    assert s.cm_per_frame == pytest.approx(1.0 / FPS)
    assert s.planted_fraction == pytest.approx(1.0)
    assert s.skating_fraction is None


def test_a_lifted_foot_is_not_counted_however_fast() -> None:
    both = np.stack([_sliding(0.01, 0.0), _sliding(1.0, 0.10)], axis=1)  # (T, 2, 3)
    s = foot_skating(both, FPS)
    assert s.cm_per_s == pytest.approx(1.0)
    assert s.planted_fraction == pytest.approx(0.5)
    assert foot_skating(_sliding(1.0, 0.10), FPS).cm_per_s == 0.0


def test_only_planted_steps_count_when_a_foot_lifts_mid_motion() -> None:
    track = _sliding(0.03, 0.0)
    track[16:, 2] = 0.05  # lifted after frame 15: 15 planted steps of 30
    s = foot_skating(track, FPS, contact_height=0.02)
    assert s.cm_per_s == pytest.approx(3.0)
    assert s.planted_fraction == pytest.approx(0.5)
    # With a higher contact height the lifted part is "planted" too.
    assert foot_skating(track, FPS, contact_height=0.06).planted_fraction == pytest.approx(1.0)


def test_velocity_threshold_and_floor_height() -> None:
    track = _sliding(0.01, 0.80)  # on a floor at 0.8 m
    assert foot_skating(track, FPS).planted_fraction == 0.0
    s = foot_skating(track, FPS, floor_height=0.8, velocity_threshold=0.005)
    assert s.cm_per_s == pytest.approx(1.0)
    assert s.skating_fraction == pytest.approx(1.0)
    assert foot_skating(track, FPS, floor_height=0.8, velocity_threshold=0.02).skating_fraction == 0.0


def test_penetration_depth_into_a_table() -> None:
    points = np.array([[0.0, 0.0, 0.74], [0.2, 0.0, 0.80], [0.49, 0.0, 0.3]])  # 1 cm, outside, 1 cm
    assert penetration_depth(points, _box_sdf) == pytest.approx(0.01)
    assert penetration_depth(points[1:2], _box_sdf) == 0.0
    motion = np.stack([points + np.array([0.0, 0.0, dz]) for dz in (0.1, -0.02, 0.0)])  # (T, N, 3)
    assert penetration_depth(motion, _box_sdf) == pytest.approx(0.03)
    assert penetration_depth(motion, _box_sdf, chunk_size=1) == pytest.approx(0.03)
    with pytest.raises(FavorError, match="one distance per point"):
        penetration_depth(points, lambda p: np.zeros(len(p) + 1))


def test_max_vertex_speed_of_linear_motion() -> None:
    t = np.arange(20) / FPS
    moving = np.stack([2.0 * t, 0 * t, 0 * t], axis=-1)  # 2 m/s
    still = np.zeros_like(moving)
    vertices = np.stack([still, moving], axis=1)  # (T, 2, 3)
    assert max_vertex_speed(vertices, FPS) == pytest.approx(2.0)
    assert max_vertex_speed(vertices, 60) == pytest.approx(4.0)
    assert max_vertex_speed(vertices[:1], FPS) == 0.0


def test_floor_offset_is_the_median_lowest_sole_point() -> None:
    frames = 30
    soles = np.zeros((frames, 2, 3))
    soles[:, 0, 2] = 0.01  # standing foot 1 cm above the floor
    soles[:, 1, 2] = 0.15  # the other foot lifted
    soles[10:13, :, 2] += 0.3  # a short jump: both feet up
    assert floor_offset(soles) == pytest.approx(0.01)
    assert floor_offset(soles - [0.0, 0.0, 0.03]) == pytest.approx(-0.02)
    assert floor_offset(soles[0], floor_height=0.01) == pytest.approx(0.0)
    with pytest.raises(FavorError, match="up_axis"):
        floor_offset(soles, up_axis=3)
