"""Turns about an object's vertical axis that leave its shape unchanged, and the least-turn target."""

from __future__ import annotations

import math

import numpy as np
import pytest

from favor.geometry.assets import asset_spec
from favor.geometry.symmetry import CONTINUOUS, least_turn, same_rest, z_turns
from favor.schemas.scene import AssetShape, BoxShape, CylinderShape, MeshShape, SphereShape

pytestmark = pytest.mark.unit


def _T(yaw: float, position: tuple[float, float, float] = (0.3, -0.2, 0.9)) -> np.ndarray:
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = position
    return T


def _angle(R: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))))


def test_primitive_symmetries() -> None:
    assert z_turns(CylinderShape(type="cylinder", radius=0.04, height=0.2)) is CONTINUOUS
    assert z_turns(SphereShape(type="sphere", radius=0.04)) is CONTINUOUS
    assert z_turns(BoxShape(type="box", size=[0.1, 0.2, 0.05])) == pytest.approx((0.0, math.pi))
    assert len(z_turns(BoxShape(type="box", size=[0.1, 0.1, 0.05])) or ()) == 4
    assert z_turns(MeshShape(type="mesh", uri="any.obj", format="obj")) == (0.0,)


def test_asset_symmetries_come_from_the_mesh() -> None:
    assert z_turns(AssetShape(type="asset", name="glass")) is CONTINUOUS  # a solid of revolution
    assert z_turns(AssetShape(type="asset", name="cereal_box")) == pytest.approx((0.0, math.pi))
    assert z_turns(AssetShape(type="asset", name="mug")) == (0.0,)  # its handle
    # scaled to a square base, the same box has the quarter turns too
    sx, sy, _ = asset_spec("cereal_box").size
    assert len(z_turns(AssetShape(type="asset", name="cereal_box", scale=[1.0, sx / sy, 1.0])) or ()) == 4


def test_least_turn_keeps_the_rest_and_drops_the_turn_a_symmetry_allows() -> None:
    start, target = _T(0.4), _T(0.4 + math.radians(150))
    glass = AssetShape(type="asset", name="glass")
    turned = least_turn(glass, start, target)
    np.testing.assert_allclose(turned[:3, 3], target[:3, 3])
    assert _angle(start[:3, :3].T @ turned[:3, :3]) < 1e-4  # no turn left
    assert same_rest(glass, target, turned)
    # a box: the half turn, 150 degrees -> 30 degrees
    box = BoxShape(type="box", size=[0.1, 0.2, 0.05])
    assert _angle(start[:3, :3].T @ least_turn(box, start, target)[:3, :3]) == pytest.approx(30.0, abs=1e-6)
    # a mug: nothing to drop
    mug = AssetShape(type="asset", name="mug")
    np.testing.assert_allclose(least_turn(mug, start, target), target)
    assert not same_rest(mug, target, turned)
    # a tilted target: the turn is about the object's own axis, the tilt stays
    tilted = target.copy()
    tilted[:3, :3] = tilted[:3, :3] @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    out = least_turn(glass, start, tilted)
    np.testing.assert_allclose(out[:3, :3] @ [0, 0, 1.0], tilted[:3, :3] @ [0, 0, 1.0], atol=1e-9)
    assert _angle(start[:3, :3].T @ out[:3, :3]) <= _angle(start[:3, :3].T @ tilted[:3, :3]) + 1e-9


def test_same_rest_needs_the_same_position_and_a_symmetry_turn() -> None:
    glass = AssetShape(type="asset", name="glass")
    assert not same_rest(glass, _T(0.0), _T(0.0, (0.3, -0.2, 0.91)))
    tilted = _T(0.0)
    tilted[:3, :3] = [[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]
    assert not same_rest(glass, _T(0.0), tilted)
    box = BoxShape(type="box", size=[0.1, 0.2, 0.05])
    assert same_rest(box, _T(0.2), _T(0.2 + math.pi)) and not same_rest(box, _T(0.2), _T(0.2 + math.pi / 2))


def test_other_half_turn_offers_the_opposite_quarter_turn_of_a_box_only() -> None:
    from favor.geometry.symmetry import other_half_turn

    book = BoxShape(type="box", size=[0.15, 0.22, 0.03])
    start, target = _T(0.0), _T(math.pi / 2)  # a quarter turn to the left ...
    other = other_half_turn(book, start, target)
    assert other is not None
    yaw = math.degrees(math.atan2(other[1, 0], other[0, 0]))
    assert yaw == pytest.approx(-90.0, abs=1e-6)  # ... or a quarter turn to the right: the same rest
    assert same_rest(book, target, other)
    np.testing.assert_allclose(other[:3, 3], target[:3, 3])
    assert other_half_turn(book, start, _T(math.radians(20.0))) is None  # 20° one way, 160° the other
    mug = CylinderShape(type="cylinder", radius=0.04, height=0.1)
    assert other_half_turn(mug, start, target) is None  # no half-turn symmetry to offer (continuous)
    wedge = MeshShape(type="mesh", uri="wedge.obj", format="obj")
    assert other_half_turn(wedge, start, target) is None  # a mesh file: the identity only
