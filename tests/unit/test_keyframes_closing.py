"""The closing phase: fingers curl onto the object, the hand moves along the SDF gradient, the arm
carries the wrist exactly, and the wrist rotation is set exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from favor.body import get_body_model, standing_at
from favor.geometry.sdf import Primitive, PrimitiveSet
from favor.keyframes import closing
from favor.keyframes.config import ClosingConfig
from favor.keyframes.optimize import set_wrist_rotation, wrist_pose

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def rest():  # type: ignore[no-untyped-def]
    model = get_body_model()
    return model, standing_at(model, None, 0.0, 0.0, 0.0)


def _sphere(centre: np.ndarray, radius: float) -> PrimitiveSet:
    T = np.eye(4)
    T[:3, 3] = centre
    return PrimitiveSet([Primitive("sphere", T, (radius,), "ball")])


def _curl(model) -> torch.Tensor:  # type: ignore[no-untyped-def]
    return torch.as_tensor(np.asarray(model.hand_mean).reshape(30, 3)[15:], dtype=torch.float32)


def test_a_finger_curls_until_it_touches_and_the_others_keep_their_pose(rest) -> None:  # type: ignore[no-untyped-def]
    model, params = rest
    fingers = closing.FingerSets.of(model, "right")
    curl = _curl(model)
    index = fingers.vertices[0]
    # a small ball 1 mm beyond the index finger's palmar-most vertex when curled 0.8 x the mean hand
    bent = params.clone()
    bent.right_hand_pose = params.right_hand_pose + 0.8 * curl[None]
    with torch.no_grad():
        tip = model(bent).vertices[0, index]
    k = int(torch.argmax(tip[:, 1]))  # the palm faces +y in this stance
    ball = _sphere(tip[k].double().numpy() + np.array([0.0, 0.009, 0.0]), 0.008)
    with torch.no_grad():
        before = float(ball(model(params).vertices[0, index]).min())
    assert before > 0.005
    closed, evaluated = closing.close_fingers(model, params, fingers, curl, ball, "right")
    assert evaluated == ClosingConfig().curl_steps
    with torch.no_grad():
        v = model(closed).vertices[0]
    sdf = ball(v[index])
    assert float(sdf.min()) <= ClosingConfig().touch_mm * 1e-3
    assert float(-sdf.min()) <= ClosingConfig().max_depth_mm * 1e-3
    # every finger either touches now (within the allowed depth) or kept its pose
    for ids, rows in zip(fingers.vertices, fingers.rows, strict=True):
        moved = not torch.equal(closed.right_hand_pose[0, rows], params.right_hand_pose[0, rows])
        d = ball(v[ids])
        assert not moved or (float(d.min()) <= ClosingConfig().touch_mm * 1e-3 and float(-d.min()) <= 1.5e-3)


def test_hand_offset_closes_the_gap_or_lifts_the_hand_out() -> None:
    ball = _sphere(np.zeros(3), 0.05)
    outside = torch.tensor([[0.0, 0.0, 0.06], [0.0, 0.08, 0.0]])
    shift = closing.hand_offset(ball(outside), ball, outside, gap=0.001)
    np.testing.assert_allclose(shift, [0.0, 0.0, -0.009], atol=1e-6)
    # 5 mm inside: out to 1 mm outside (a palm left 1 mm inside over its area is cm^3 of intersection)
    inside = torch.tensor([[0.0, 0.0, 0.045], [0.0, 0.08, 0.0]])
    np.testing.assert_allclose(closing.hand_offset(ball(inside), ball, inside, 0.001), [0, 0, 0.006], atol=1e-6)
    barely = torch.tensor([[0.0, 0.0, 0.0497]])  # 0.3 mm inside is inside too
    np.testing.assert_allclose(closing.hand_offset(ball(barely), ball, barely, 0.001), [0, 0, 0.0013], atol=1e-6)
    touching = torch.tensor([[0.0, 0.0, 0.0505]])
    assert not closing.hand_offset(ball(touching), ball, touching, 0.001).any()


def test_a_hand_sunk_into_a_thin_wall_backs_off_rather_than_sliding_along_it() -> None:
    # a 6 mm wall (a storage box's), its top at z = 0.1; palm points 4 mm below the top, on both sides
    # of the wall's middle: the deepest points' gradients point sideways, both ways
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.05]
    wall = PrimitiveSet([Primitive("box", T, (0.006, 0.2, 0.1), "wall")])
    y = np.linspace(-0.03, 0.03, 13)
    points = torch.tensor(
        np.concatenate([np.stack([np.full_like(y, x), y, np.full_like(y, 0.096)], axis=1) for x in (-0.001, 0.0012)]),
        dtype=torch.float32,
    )
    assert float(wall(points).max()) < 0
    shift = closing.hand_offset(wall(points), wall, points, 0.001, retreat=np.array([0.0, 0.0, 1.0]))
    after = wall(points + torch.as_tensor(shift, dtype=torch.float32))
    assert float(after.min()) >= 0.0  # out, up off the wall's top, not through it
    assert shift[2] > 0.004 and abs(shift[0]) < 1e-6


def test_move_wrist_reaches_the_target_and_leaves_the_legs(rest) -> None:  # type: ignore[no-untyped-def]
    model, params = rest
    T = wrist_pose(model, params, "right")
    goal = T[:3, 3] + np.array([0.03, -0.02, 0.04])
    moved, _ = closing.move_wrist(model, params, goal, "right")
    np.testing.assert_allclose(wrist_pose(model, moved, "right")[:3, 3], goal, atol=3e-4)
    soles = torch.as_tensor(model.regions.soles)
    with torch.no_grad():
        torch.testing.assert_close(model(moved).vertices[0, soles], model(params).vertices[0, soles])


def test_set_wrist_rotation_is_exact_and_keeps_the_wrist_position(rest) -> None:  # type: ignore[no-untyped-def]
    from scipy.spatial.transform import Rotation

    model, params = rest
    before = wrist_pose(model, params, "right")
    R = Rotation.from_rotvec([0.4, -0.9, 0.3]).as_matrix() @ before[:3, :3]
    after = wrist_pose(model, set_wrist_rotation(model, params, R, "right"), "right")
    np.testing.assert_allclose(after[:3, :3], R, atol=1e-5)
    np.testing.assert_allclose(after[:3, 3], before[:3, 3], atol=1e-6)
