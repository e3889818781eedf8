"""The motion synthesizer's parts: minimum jerk, fast kinematics, IK, eq. 5 avoidance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyParams, get_body_model, standing_at
from favor.geometry.sdf import Primitive, PrimitiveSet
from favor.geometry.transforms import make_T
from favor.motion.avoidance import avoid_obstacles
from favor.motion.config import MotionOptions, Timing
from favor.motion.ik import arm_chain, solve_chain
from favor.motion.interpolate import interpolate_keys
from favor.motion.kinematics import PoseKinematics
from favor.motion.trajectories import clearance_height, frames_for, minimum_jerk, move_seconds

pytestmark = pytest.mark.unit
WRIST = SMPLX_JOINT_NAMES.index("right_wrist")


@pytest.fixture(scope="module")
def kin() -> PoseKinematics:
    return PoseKinematics(get_body_model())


@pytest.fixture(scope="module")
def rest() -> BodyParams:
    return standing_at(get_body_model(), None, 0.0, -0.65, math.pi / 2)


def test_minimum_jerk_starts_and_ends_at_rest_and_is_symmetric() -> None:
    tau = np.linspace(0, 1, 101)
    s = minimum_jerk(tau)
    assert s[0] == 0.0 and s[-1] == pytest.approx(1.0)
    assert np.allclose(s + s[::-1], 1.0)
    v = np.diff(s)
    assert v[0] < 1e-4 and v[-1] < 1e-4 and v.max() == pytest.approx(1.875 / 100, rel=0.02)


def test_durations_grow_with_distance_and_frames_scale_with_fps() -> None:
    t = Timing()
    assert move_seconds(0.1, t) < move_seconds(0.5, t) < move_seconds(0.9, t)
    assert frames_for(1.0, 120) == 4 * frames_for(1.0, 30)


def test_fast_kinematics_matches_the_body_model(kin: PoseKinematics, rest: BodyParams) -> None:
    model = get_body_model()
    p = rest.clone()
    p.body_pose = p.body_pose + 0.2 * torch.sin(torch.arange(63.0)).reshape(1, 21, 3)
    with torch.no_grad():
        ref = model(p)
        posed = kin.pose(p)
        ids = model.regions.collision_vertices
        v = kin.skin(posed, ids)
    assert torch.allclose(posed.positions, ref.joints, atol=1e-5)
    assert torch.allclose(posed.rotations, ref.joint_rotmats, atol=1e-5)
    assert float((v - ref.vertices[:, ids]).norm(dim=-1).max()) < 1e-3


def test_arm_ik_puts_the_wrist_on_its_target(kin: PoseKinematics, rest: BodyParams) -> None:
    local = kin.local_rotmats(rest)
    posed = kin.pose(rest)
    start = posed.positions[:, WRIST]
    target = start + torch.tensor([[0.05, 0.35, 0.25]])
    res = solve_chain(kin, local, rest.transl, arm_chain("right"), target, None, iters=10)
    reached = kin.pose_rotmats(res.local, rest.transl).positions[:, WRIST]
    assert float((reached - target).norm()) < 1e-3
    assert float(res.position_error.max()) < 1e-3


def test_clearance_arc_rises_over_an_obstacle_in_the_way() -> None:
    wall = PrimitiveSet([Primitive("box", make_T(np.eye(3), [0.0, 0.0, 0.9]), (0.1, 1.0, 0.2), "wall")])
    a, b = make_T(np.eye(3), [-0.4, 0.0, 0.9]), make_T(np.eye(3), [0.4, 0.0, 0.9])
    pts = np.zeros((1, 3))
    h = clearance_height(wall, a, b, pts, 0.05, 0.5)
    assert 0.15 <= h <= 0.3
    assert clearance_height(None, a, b, pts, 0.05, 0.5) == 0.0


def test_obstacle_avoidance_pushes_the_arm_out_of_a_box(kin: PoseKinematics, rest: BodyParams) -> None:
    model = get_body_model()
    n = 6
    track = interpolate_keys(kin, BodyParams.cat([rest]), np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n))
    with torch.no_grad():
        elbow = kin.pose(rest).positions[0, SMPLX_JOINT_NAMES.index("right_elbow")].double().numpy()
    # a post 2 cm into the upper arm from the outside (the body's right is -x here)
    centre = elbow + np.array([-0.06, 0.0, 0.0])
    post = PrimitiveSet([Primitive("box", make_T(np.eye(3), centre), (0.06, 0.3, 0.3), "post")])
    ids = model.regions.collision_vertices
    with torch.no_grad():
        before = float(post(kin.vertices_local(track.local, track.transl, ids)).min())
    report = avoid_obstacles(kin, track, np.arange(n), post, ids, {}, MotionOptions(avoid_iters=40))
    with torch.no_grad():
        after = float(post(kin.vertices_local(track.local, track.transl, ids)).min())
    assert before < -0.005
    assert report.frames_optimized == n and 0 < report.vertices_optimized < len(ids)
    assert after > before + 0.005
    assert report.depth_after_m < report.depth_before_m
