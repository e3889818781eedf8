"""Anatomical joint limits: the table, its symmetry, and its sign conventions on the posed body."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyParams, MannequinBody, mirror_params, rest_pose, t_pose
from favor.body.limits import absolute_full_pose, anatomical_limits
from favor.body.regions import mannequin_joint_limits

pytestmark = pytest.mark.unit
J = SMPLX_JOINT_NAMES.index


@pytest.fixture(scope="module")
def model() -> MannequinBody:
    return MannequinBody()


def _joints(model: MannequinBody, **rows: tuple[float, float, float]) -> np.ndarray:
    """Canonical-frame joints (y up, facing +z, left +x) with the given joints' axis-angles (degrees)."""
    params = BodyParams.zeros(1)
    for name, value in rows.items():
        params.body_pose[0, J(name) - 1] = torch.tensor(np.radians(value), dtype=torch.float32)
    with torch.no_grad():
        return model(params).joints[0].double().numpy()


def test_model_limits_are_the_anatomical_table_and_mannequin_ships_placeholders(model: MannequinBody) -> None:
    limits = model.joint_limits
    lower, upper = anatomical_limits(model.hand_mean)
    assert np.array_equal(limits.lower, lower) and np.array_equal(limits.upper, upper)
    assert "AAOS" in limits.source
    assert np.allclose(mannequin_joint_limits().upper, np.pi)  # why the table exists
    knee = J("left_knee")
    assert math.degrees(limits.upper[knee, 0]) == pytest.approx(135.0)
    assert math.degrees(limits.lower[knee, 0]) == pytest.approx(0.0)


def test_rest_t_pose_and_mean_hands_are_inside(model: MannequinBody) -> None:
    limits = model.joint_limits
    for params in (rest_pose(1, yaw=None), t_pose(1, yaw=None)):
        assert float(limits.excess(absolute_full_pose(params, model.hand_mean)).sum()) == 0.0


def test_right_side_is_the_mirror_of_the_left(model: MannequinBody) -> None:
    limits = model.joint_limits
    for name in SMPLX_JOINT_NAMES:
        if not name.startswith("left_"):
            continue
        lo_l, hi_l = limits.lower[J(name)], limits.upper[J(name)]
        lo_r, hi_r = limits.lower[J("right_" + name[5:])], limits.upper[J("right_" + name[5:])]
        assert lo_r[0] == pytest.approx(lo_l[0]) and hi_r[0] == pytest.approx(hi_l[0]), name
        if "thumb" in name:
            continue  # centred on the mean hand, which is only nearly symmetric
        assert np.allclose(lo_r[1:], -hi_l[1:]) and np.allclose(hi_r[1:], -lo_l[1:]), name


def test_a_pose_inside_the_limits_mirrors_to_one_inside(model: MannequinBody) -> None:
    limits = model.joint_limits
    rng = np.random.default_rng(0)
    lower, upper = limits.lower[1:22], limits.upper[1:22]
    pose = BodyParams.zeros(8, dtype=torch.float64)
    pose.body_pose = torch.as_tensor(rng.uniform(lower, upper, size=(8, 21, 3)))
    body = mirror_params(pose).body_pose.numpy()
    assert np.all(body >= lower - 1e-9) and np.all(body <= upper + 1e-9)


@pytest.mark.parametrize("side", ["left", "right"])
def test_flexion_directions_match_the_skeleton(model: MannequinBody, side: str) -> None:
    """Each limit's 'flexion' end really flexes: checked on the posed skeleton (canonical frame)."""
    limits = model.joint_limits
    s = 1.0 if side == "left" else -1.0  # y and z components mirror
    zero = _joints(model)

    def deg(name: str, axis: int, end: str) -> float:
        return math.degrees((limits.upper if end == "upper" else limits.lower)[J(name), axis])

    # knee flexion (+x, upper end) takes the ankle behind the knee
    j = _joints(model, **{f"{side}_knee": (0.8 * deg(f"{side}_knee", 0, "upper"), 0, 0)})
    assert j[J(f"{side}_ankle"), 2] < j[J(f"{side}_knee"), 2] - 0.2
    # hip flexion (-x, lower end) takes the knee forward and up
    j = _joints(model, **{f"{side}_hip": (0.8 * deg(f"{side}_hip", 0, "lower"), 0, 0)})
    assert j[J(f"{side}_knee"), 2] > zero[J(f"{side}_knee"), 2] + 0.25
    # elbow flexion (left -y / right +y) takes the wrist forward
    end = "lower" if side == "left" else "upper"
    j = _joints(model, **{f"{side}_elbow": (0, 0.6 * deg(f"{side}_elbow", 1, end), 0)})
    assert j[J(f"{side}_wrist"), 2] > zero[J(f"{side}_wrist"), 2] + 0.15
    # shoulder elevation (left +z / right -z) raises the elbow above the shoulder
    end = "upper" if side == "left" else "lower"
    j = _joints(model, **{f"{side}_shoulder": (0, 0, 0.8 * deg(f"{side}_shoulder", 2, end))})
    assert j[J(f"{side}_elbow"), 1] > zero[J(f"{side}_shoulder"), 1] + 0.15
    # wrist flexion (left -z / right +z) takes the knuckles to the palm side (down, palms face -y)
    end = "lower" if side == "left" else "upper"
    j = _joints(model, **{f"{side}_wrist": (0, 0, 0.8 * deg(f"{side}_wrist", 2, end))})
    assert j[J(f"{side}_middle1"), 1] < zero[J(f"{side}_middle1"), 1] - 0.04
    # hip abduction (left +z / right -z) takes the knee outwards
    end = "upper" if side == "left" else "lower"
    j = _joints(model, **{f"{side}_hip": (0, 0, 0.8 * deg(f"{side}_hip", 2, end))})
    assert s * (j[J(f"{side}_knee"), 0] - zero[J(f"{side}_knee"), 0]) > 0.1


def test_spine_flexion_bends_forward(model: MannequinBody) -> None:
    limits = model.joint_limits
    rows = {n: (math.degrees(limits.upper[J(n), 0]), 0.0, 0.0) for n in ("spine1", "spine2", "spine3")}
    j, zero = _joints(model, **rows), _joints(model)
    assert j[J("head"), 2] > zero[J("head"), 2] + 0.2  # 80 degrees of thoracolumbar flexion


def test_finger_flexion_closes_towards_the_palm(model: MannequinBody) -> None:
    """The flexion end of an index MCP (left -z, right +z) takes the finger down, to the palm side."""
    limits = model.joint_limits
    mean = np.asarray(model.hand_mean, dtype=np.float64)
    for side, offset in (("left", 0), ("right", 15)):
        field = f"{side}_hand_pose"
        flat, bent = BodyParams.zeros(1), BodyParams.zeros(1)
        getattr(flat, field)[0] = -torch.as_tensor(mean[offset : offset + 15], dtype=torch.float32)
        getattr(bent, field)[0] = getattr(flat, field)[0]
        end = limits.lower if side == "left" else limits.upper
        getattr(bent, field)[0, 0, 2] += 0.8 * float(end[J(f"{side}_index1"), 2])  # absolute 72 degrees
        ids = np.flatnonzero(np.asarray(model.skin_weights)[:, J(f"{side}_index3")] > 0.5)
        with torch.no_grad():
            y_flat = model(flat).vertices[0, ids, 1].double().mean()
            y_bent = model(bent).vertices[0, ids, 1].double().mean()
        assert float(y_bent) < float(y_flat) - 0.03, side


def test_excess_is_zero_inside_and_measures_outside(model: MannequinBody) -> None:
    limits = model.joint_limits
    pose = absolute_full_pose(rest_pose(1, yaw=None, dtype=torch.float64), model.hand_mean)
    assert float(limits.excess(pose).sum()) == 0.0
    knee = J("right_knee")
    pose[0, knee, 0] = -0.3  # hyperextended 17 degrees
    excess = limits.excess(pose)
    assert float(excess[0, knee, 0]) == pytest.approx(0.3 + limits.lower[knee, 0])
    assert float(excess.sum()) == pytest.approx(float(excess[0, knee, 0]))
