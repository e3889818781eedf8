"""The motion synthesizer's parts: minimum jerk, fast kinematics, IK, eq. 5 avoidance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyParams, get_body_model, standing_at
from favor.geometry.sdf import Primitive, PrimitiveSet
from favor.geometry.transforms import make_T
from favor.motion.avoidance import Attached, _roughness, avoid_obstacles
from favor.motion.config import MotionOptions, Timing
from favor.motion.ik import arm_chain, solve_chain
from favor.motion.interpolate import interpolate_keys
from favor.motion.kinematics import PoseKinematics
from favor.motion.trajectories import clearance_path, detour_positions, frames_for, minimum_jerk, move_seconds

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
    p = rest.index([0, 0, 0])  # three different poses: the skin's one wide product keeps frames apart
    wave = torch.sin(torch.arange(63.0)).reshape(21, 3)
    p.body_pose = p.body_pose + torch.stack([s * wave for s in (0.2, -0.3, 0.5)])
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


def test_clearance_path_rises_over_an_obstacle_in_the_way() -> None:
    wall = PrimitiveSet([Primitive("box", make_T(np.eye(3), [0.0, 0.0, 0.9]), (0.1, 1.0, 0.2), "wall")])
    a, b = make_T(np.eye(3), [-0.4, 0.0, 0.9]), make_T(np.eye(3), [0.4, 0.0, 0.9])
    pts = np.zeros((1, 3))
    path = clearance_path(wall, a, b, pts, 0.05, 0.5)
    assert 0.15 <= path.height <= 0.3
    assert np.allclose(path.offset, 0.0)  # the 1 m wide wall is cheaper to pass over than around
    assert path.gap >= 0.05
    straight = clearance_path(None, a, b, pts, 0.05, 0.5)
    assert straight.height == 0.0 and np.allclose(straight.offset, 0.0)


def test_clearance_path_pulls_an_object_out_from_under_a_shelf_before_raising_it() -> None:
    """A jar under a board (bottom at 1.15 m) goes onto the board: up alone would hit it from below."""
    board = PrimitiveSet([Primitive("box", make_T(np.eye(3), [0.0, 0.1, 1.165]), (0.8, 0.25, 0.03), "shelf")])
    a = make_T(np.eye(3), [-0.1, 0.1, 0.98])  # the jar's bottom centre, lifted off the sideboard
    b = make_T(np.eye(3), [0.1, 0.1, 1.26])  # above its place on the board
    rng = np.random.default_rng(0)
    ang = rng.uniform(0, 2 * np.pi, 200)
    pts = np.stack([0.03 * np.cos(ang), 0.03 * np.sin(ang), rng.uniform(0.0, 0.1, 200)], axis=1)
    body = np.array([0.0, -0.75])  # the avatar stands in front (-y)
    back = np.array([0.0, -1.0, 0.0])
    path = clearance_path(board, a, b, pts, 0.03, 0.45, back=back, body_xy=body)
    assert path.gap >= 0.03
    assert path.offset[1] < -0.2  # it swerved towards the body
    s = np.linspace(0.0, 1.0, 101)
    centres = detour_positions(a[:3, 3], b[:3, 3], s, path)
    world = torch.as_tensor(centres[:, None] + pts[None], dtype=torch.float32)
    assert float(board(world).min()) > 0.0  # never inside the board, ends included
    assert float(np.linalg.norm(centres[:, :2] - body, axis=1).min()) >= 0.2
    # without the swerve no rise gets it out
    up_only = clearance_path(board, a, b, pts, 0.03, 0.45, max_offset=0.0)
    assert up_only.gap < 0.0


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


def _carried_cube(kin: PoseKinematics, rest: BodyParams) -> tuple[torch.Tensor, np.ndarray]:
    """A 10 cm cube of points held 12 cm out to the right of the hanging right wrist and 8 cm below it: the
    points in the wrist's frame, and the cube's world centre."""
    with torch.no_grad():
        posed = kin.pose(rest)
    R, p = posed.rotations[0, WRIST].double().numpy(), posed.positions[0, WRIST].double().numpy()
    centre = p + np.array([0.12, 0.0, -0.08])  # the body faces +y: its right is +x
    grid = np.stack(np.meshgrid(*[np.linspace(-0.05, 0.05, 5)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    return torch.as_tensor((centre + grid - p) @ R, dtype=torch.float32), centre


def test_obstacle_avoidance_moves_the_body_so_a_carried_object_clears(kin: PoseKinematics, rest: BodyParams) -> None:
    """A board 2 cm into the bottom of an object the wrist carries: the body alone does not touch it, so eq. 5
    without the attached points does nothing; with them the arm lifts the object to the wanted gap."""
    model = get_body_model()
    n = 6
    ids = model.regions.collision_vertices
    points, centre = _carried_cube(kin, rest)
    board_centre = centre + np.array([0.0, 0.0, -0.05 - 0.05 + 0.02])  # top 2 cm above the cube's bottom
    board = PrimitiveSet([Primitive("box", make_T(np.eye(3), board_centre), (0.12, 0.12, 0.1), "board")])

    def track():  # type: ignore[no-untyped-def]
        return interpolate_keys(kin, BodyParams.cat([rest]), np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n))

    gap = torch.full((n,), 0.01)
    alone = avoid_obstacles(kin, track(), np.arange(n), board, ids, {}, MotionOptions(avoid_iters=40))
    assert alone.frames_optimized == 0 and alone.attached_gap_before_m is None
    t = track()
    report = avoid_obstacles(
        kin, t, np.arange(n), board, ids, {}, MotionOptions(avoid_iters=60), Attached(WRIST, points, gap)
    )
    assert report.attached_gap_before_m is not None and report.attached_gap_after_m is not None
    assert report.attached_gap_before_m < -0.025  # 2 cm inside, 1 cm wanted
    assert report.frames_optimized == n
    assert report.attached_gap_after_m > report.attached_gap_before_m + 0.02
    with torch.no_grad():
        posed = kin.pose_rotmats(t.local, t.transl)
        after = board(Attached(WRIST, points, gap).world(posed.rotations, posed.positions))
    assert float(after.min()) > -0.003  # out of the board (within the optimizer's last few millimetres)


def test_obstacle_avoidance_culls_a_carried_object_far_from_everything(kin: PoseKinematics, rest: BodyParams) -> None:
    """The attached points' bounding sphere is the one test per frame: far from every obstacle, nothing runs."""
    model = get_body_model()
    n = 4
    points, centre = _carried_cube(kin, rest)
    far = PrimitiveSet([Primitive("box", make_T(np.eye(3), centre + np.array([1.0, 0.0, 0.0])), (0.1, 0.1, 0.1), "f")])
    track = interpolate_keys(kin, BodyParams.cat([rest]), np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n))
    before = track.local.clone()
    report = avoid_obstacles(
        kin, track, np.arange(n), far, model.regions.collision_vertices, {}, MotionOptions(),
        Attached(WRIST, points, torch.full((n,), 0.05)),
    )  # fmt: skip
    assert report.frames_optimized == 0 and report.vertices_optimized == 0
    assert torch.equal(track.local, before)


def test_roughness_leaves_an_open_end_free() -> None:
    """A constant correction over a run costs its two steps from 0; with the end open only the first."""
    delta = torch.full((5, 2, 3), 0.1)
    closed = float(_roughness(delta, [(0, 4)]))
    opened = float(_roughness(delta, [(0, 4)], open_end=True))
    np.testing.assert_allclose(closed, 2 * 6 * 0.01, rtol=1e-5)
    np.testing.assert_allclose(opened, 6 * 0.01, rtol=1e-5)
    # only the last run is open: an earlier one still eases out before the gap between them
    two = float(_roughness(delta, [(0, 1), (3, 4)], open_end=True))
    np.testing.assert_allclose(two, 3 * 6 * 0.01, rtol=1e-5)


def test_obstacle_avoidance_eases_a_correction_in_and_out_over_time(kin: PoseKinematics, rest: BodyParams) -> None:
    """The body walks sideways past a post that only the middle frames touch: no frame-to-frame jump."""
    model = get_body_model()
    fps, n = 30, 61
    track = interpolate_keys(kin, BodyParams.cat([rest]), np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n))
    shift = torch.zeros(n, 3)
    shift[:, 1] = torch.linspace(-0.45, 0.45, n)  # 1.5 cm a frame along the facing (+y): 0.45 m/s
    track.transl = track.transl + shift.to(track.transl)
    with torch.no_grad():
        wrist = kin.pose(rest).positions[0, WRIST].double().numpy()
    centre = wrist + np.array([-0.055, 0.0, 0.05])  # ~1.5 cm into the forearm as the body passes y = 0
    post = PrimitiveSet([Primitive("box", make_T(np.eye(3), centre), (0.06, 0.03, 0.2), "post")])
    ids = model.regions.collision_vertices
    with torch.no_grad():
        before = kin.vertices_local(track.local, track.transl, ids)
    touching = (post(before).min(dim=1).values < 0).numpy()
    assert 0 < touching.sum() < n // 2  # the premise: only the middle frames touch
    options = MotionOptions(fps=fps, avoid_iters=60)
    report = avoid_obstacles(kin, track, np.arange(n), post, ids, {}, options)
    with torch.no_grad():
        after = kin.vertices_local(track.local, track.transl, ids)
    assert report.depth_before_m > 0.01 and report.depth_after_m < 0.002
    # per-frame vertex speed beyond the walk's own 0.45 m/s (without the smoothness term: ~6 m/s)
    extra = ((after[1:] - after[:-1]) - (before[1:] - before[:-1])).norm(dim=-1) * fps
    assert float(extra.max()) < 2.5, f"a correction jumps between frames: {float(extra.max()):.2f} m/s"


def test_finger_opening_is_held_back_where_the_open_hand_would_enter_a_box(kin: PoseKinematics, rest) -> None:
    """Open (flat) fingers reach lower than curled ones: a box top just above the flat tips stops the opening."""
    from favor.motion.config import FingerLimit
    from favor.motion.fingers import limit_opening

    model = get_body_model()
    ids = model.regions.right_hand.vertices
    n = 9
    track = interpolate_keys(kin, BodyParams.cat([rest]), np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n))
    curl = 1.2 * kin.hand_mean[15:].clone()  # tighter than the mean hand
    flat = -kin.hand_mean[15:].clone()  # offsets that cancel the mean: straight fingers
    ramp = torch.linspace(0, 1, n)[:, None, None]
    track.right_hand[:] = curl + ramp * (flat - curl)  # a hand opening over the stretch
    track.refresh_hands(kin.hand_mean)
    with torch.no_grad():
        open_low = float(kin.vertices_local(track.local[-1:], track.transl[-1:], ids)[..., 2].min())
        curled_low = float(kin.vertices_local(track.local[:1], track.transl[:1], ids)[..., 2].min())
    assert curled_low > open_low + 0.015  # the premise: straight fingers hang lower
    top = open_low + 0.01  # 1 cm above the open tips, still below the curled ones
    box = PrimitiveSet([Primitive("box", make_T(np.eye(3), [0.0, -0.65, top - 0.25]), (3.0, 3.0, 0.5), "table")])
    report = limit_opening(kin, track, np.arange(n), "right", curl, box, ids)
    with torch.no_grad():
        d = box(kin.vertices_local(track.local, track.transl, ids)).min(dim=1).values
    assert report.depth_before_m > 0.008
    assert report.frames_limited > 0
    assert float(-d.min()) <= FingerLimit().margin_m + 1e-4  # no frame sinks into the box any more
    opening = (track.right_hand - curl).flatten(1).norm(dim=1)
    assert float(opening[0]) < 1e-6 and bool((opening[1:] >= opening[:-1] - 1e-6).all())  # still opens, monotonically


def test_ease_jumps_spreads_an_elbow_flip_over_frames_and_leaves_smooth_motion_alone() -> None:
    import roma

    from favor.motion.ik import ease_jumps

    n, elbow = 30, SMPLX_JOINT_NAMES.index("right_elbow")
    angle = torch.linspace(0.0, 0.6, n, dtype=torch.float64)  # a smooth bend, 0.02 rad a frame
    rv = torch.zeros(n, 55, 3, dtype=torch.float64)
    rv[:, elbow, 0] = angle
    rv[15:, elbow, 1] = 1.2  # ... until the IK lands on another branch from frame 15 on
    local = roma.rotvec_to_rotmat(rv)
    active = torch.ones(n, dtype=torch.bool)
    eased, count = ease_jumps(local, [elbow], active, max_step_rad=0.25, radius=4)
    steps = roma.rotmat_geodesic_distance(eased[1:, elbow], eased[:-1, elbow])
    assert count == 1
    assert float(steps.max()) < 0.25  # the 1.2 rad flip now takes 9 frames
    assert torch.allclose(eased[:10], local[:10]) and torch.allclose(eased[20:], local[20:])  # only the window moved
    smooth, none = ease_jumps(roma.rotvec_to_rotmat(rv[:15]), [elbow], active[:15], max_step_rad=0.25, radius=4)
    assert none == 0 and torch.allclose(smooth, roma.rotvec_to_rotmat(rv[:15]))


def test_finger_opening_keeps_out_of_the_table_whatever_it_holds_deep(kin: PoseKinematics, rest) -> None:
    """The curled hand deep in the object it holds (a pen's box) does not license an opening as deep into the
    table under it: each primitive allows what the curl itself reaches into it (g2-069: 17 mm into the table)."""
    from favor.motion.config import FingerLimit
    from favor.motion.fingers import limit_opening

    model = get_body_model()
    ids = model.regions.right_hand.vertices
    n = 9
    track = interpolate_keys(kin, BodyParams.cat([rest]), np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n))
    curl = 1.2 * kin.hand_mean[15:].clone()
    flat = -kin.hand_mean[15:].clone()
    track.right_hand[:] = curl + torch.linspace(0, 1, n)[:, None, None] * (flat - curl)
    track.refresh_hands(kin.hand_mean)
    with torch.no_grad():
        open_low = float(kin.vertices_local(track.local[-1:], track.transl[-1:], ids)[..., 2].min())
        curled = kin.vertices_local(track.local[:1], track.transl[:1], ids)[0].double().numpy()
    top = open_low + 0.01
    held = curled.mean(axis=0)  # a box around the curled hand: it is centimetres inside it
    table = Primitive("box", make_T(np.eye(3), [0.0, -0.65, top - 0.25]), (3.0, 3.0, 0.5), "table")
    pen = Primitive("box", make_T(np.eye(3), held + np.array([0.0, 0.0, 0.01])), (0.06, 0.06, 0.06), "pen")
    both = PrimitiveSet([table, pen])
    with torch.no_grad():
        opened = kin.vertices_local(track.local[-1:], track.transl[-1:], ids)[0]
        pen_curl = float(-PrimitiveSet([pen])(torch.as_tensor(curled, dtype=torch.float32)).min())
        pen_open = float(-PrimitiveSet([pen])(opened).min())
        table_open = float(-PrimitiveSet([table])(opened).min())
    # the premise: the curl is deeper in the held box than the open hand is in it or in the table, so one
    # allowance over both (the deepest the curl reaches into anything) would let the hand open into the table
    assert pen_curl > max(pen_open, table_open) and table_open > 0.008
    limit_opening(kin, track, np.arange(n), "right", curl, both, ids)
    with torch.no_grad():
        d = PrimitiveSet([table])(kin.vertices_local(track.local, track.transl, ids)).min(dim=1).values
    assert float(-d.min()) <= FingerLimit().margin_m + 1e-4  # out of the table in every frame


def test_ease_branch_flips_keeps_the_hand_on_its_target_rotation(kin: PoseKinematics) -> None:
    """A shoulder and an elbow flipping together under a hand that holds its rotation: each joint eased on its
    own geodesic turns the hand by their composition in the window (the held object spun with it); with the
    target rotations the hand holds them through the window."""
    import roma

    from favor.motion.ik import ease_branch_flips

    n = 30
    chain = arm_chain("right")
    shoulder, elbow = SMPLX_JOINT_NAMES.index("right_shoulder"), SMPLX_JOINT_NAMES.index("right_elbow")
    rv = torch.zeros(n, 55, 3, dtype=torch.float64)
    rv[15:, shoulder] = torch.tensor([2.0, 0.0, 0.0], dtype=torch.float64)  # the other branch from frame 15 on
    rv[15:, elbow] = torch.tensor([0.0, 0.0, 2.2], dtype=torch.float64)
    local = roma.rotvec_to_rotmat(rv)
    undo = roma.rotvec_to_rotmat(rv[15:, shoulder]) @ roma.rotvec_to_rotmat(rv[15:, elbow])
    local[15:, WRIST] = undo.transpose(-1, -2)  # the wrist gives the hand the same world rotation on both branches
    transl = torch.zeros(n, 3, dtype=torch.float64)
    target = kin.pose_rotmats(local, transl).rotations[:, WRIST]
    assert float(roma.rotmat_geodesic_distance(target[1:], target[:-1]).max()) < 1e-6
    active = torch.ones(n, dtype=torch.bool)
    options = MotionOptions()
    plain, count = ease_branch_flips(local, chain, active, options)
    held, again = ease_branch_flips(local, chain, active, options, kin=kin, transl=transl, target_rot=target)
    assert count == again == 1
    spun = roma.rotmat_geodesic_distance(kin.pose_rotmats(plain, transl).rotations[:, WRIST], target)
    kept = roma.rotmat_geodesic_distance(kin.pose_rotmats(held, transl).rotations[:, WRIST], target)
    assert float(spun.max()) > 0.3  # per-joint geodesics turn the hand in the window
    assert float(kept.max()) < 1e-5  # the hand keeps its target rotation
    joints = list(chain.joints[:-1])
    assert torch.allclose(held[:, joints], plain[:, joints])  # the chain above the wrist eases as before
    step = options.ik_max_joint_step_rad_s / options.fps
    assert float(roma.rotmat_geodesic_distance(held[1:, joints], held[:-1, joints]).max()) <= step + 1e-6


def test_ease_jumps_widens_the_window_of_a_large_flip() -> None:
    import roma

    from favor.motion.ik import ease_jumps

    n, elbow = 40, SMPLX_JOINT_NAMES.index("right_elbow")
    rv = torch.zeros(n, 55, 3, dtype=torch.float64)
    rv[20:, elbow, 1] = 2.8  # nearly a half turn at once
    windows: list[tuple[int, int]] = []
    eased, count = ease_jumps(roma.rotvec_to_rotmat(rv), [elbow], torch.ones(n, dtype=torch.bool),
                              max_step_rad=0.25, radius=4, windows=windows)  # fmt: skip
    assert count == 1 and len(windows) == 1
    assert windows[0][1] - windows[0][0] > 9  # wider than 2 radius + 1
    assert float(roma.rotmat_geodesic_distance(eased[1:, elbow], eased[:-1, elbow]).max()) <= 0.25 + 1e-9


def _shelf() -> PrimitiveSet:
    """A shelf open towards -y: sides, back, the bottom board (top at 0.768 m) and the one above (bottom at 0.991 m)."""
    boxes = [
        ([0.011, 0.26, 1.0], (0.018, 0.25, 0.5)), ([-0.571, 0.26, 1.0], (0.018, 0.25, 0.5)),
        ([-0.28, 0.381, 1.0], (0.6, 0.008, 0.5)), ([-0.28, 0.26, 0.759], (0.6, 0.25, 0.018)),
        ([-0.28, 0.26, 1.0], (0.6, 0.25, 0.018)), ([-0.28, 0.26, 1.241], (0.6, 0.25, 0.018)),
    ]  # fmt: skip
    return PrimitiveSet([Primitive("box", make_T(np.eye(3), c), d, "shelf") for c, d in boxes])


def _mug_and_hand(rng: np.random.Generator) -> np.ndarray:
    """Samples of a mug (radius 4 cm, 9.5 cm tall, origin at its base) and of the hand holding it from above."""
    ang = rng.uniform(0, 2 * np.pi, 300)
    mug = np.stack([0.04 * np.cos(ang), 0.04 * np.sin(ang), rng.uniform(0.0, 0.095, 300)], axis=1)
    hand = np.column_stack([rng.uniform(-0.05, 0.05, 100), rng.uniform(-0.04, 0.04, 100), rng.uniform(0.1, 0.16, 100)])
    return np.concatenate([mug, hand])


def test_headroom_stops_under_the_board_above_and_not_beside_a_neighbour() -> None:
    from favor.motion.trajectories import headroom

    pts = _mug_and_hand(np.random.default_rng(0))
    inside = make_T(np.eye(3), [-0.28, 0.26, 0.768])  # on the bottom board: 6.3 cm from the hand to the board above
    rise = headroom(_shelf(), inside, pts, 0.08, 0.02)
    assert 0.03 <= rise <= 0.05
    world = torch.as_tensor(pts + inside[:3, 3] + [0.0, 0.0, rise], dtype=torch.float32)
    assert float(_shelf()(world).min()) >= 0.02 - 0.01  # stopped about the margin below the board
    beside = PrimitiveSet([Primitive("box", make_T(np.eye(3), [0.0, 0.065, 0.9]), (0.1, 0.01, 0.3), "box")])
    on_table = make_T(np.eye(3), [0.0, 0.0, 0.75])
    assert headroom(beside, on_table, pts, 0.08, 0.02) == pytest.approx(0.08)  # 1 cm beside it, nothing above
    assert headroom(None, on_table, pts, 0.08, 0.02) == pytest.approx(0.08)


def test_via_path_slides_a_mug_into_a_shelf_compartment_that_no_bulge_enters() -> None:
    from favor.motion.trajectories import via_path

    wall = Primitive("box", make_T(np.eye(3), [0.12, 0.0, 0.85]), (0.1, 1.2, 0.2), "caddy")  # to pass over first
    shelf = PrimitiveSet([*_shelf().primitives, wall])
    pts = _mug_and_hand(np.random.default_rng(1))
    a = make_T(np.eye(3), [0.42, -0.22, 0.83])  # lifted off the table beside the shelf
    b = make_T(np.eye(3), [-0.28, 0.26, 0.808])  # 4 cm above its place on the bottom board
    body = np.array([0.0, -0.59])  # the avatar stands in front of the shelf
    direct = clearance_path(shelf, a, b, pts, 0.05, 0.45, body_xy=body)
    assert direct.gap < 0.0  # one bulge cuts through the board's front edge
    via = via_path(shelf, a, b, pts, 0.05, 0.45, body)
    assert via is not None and via.gap >= 0.0
    assert via.waypoint[2, 3] == pytest.approx(b[2, 3]) and via.waypoint[1, 3] < b[1, 3] - 0.05  # level, in front
    poses = via.poses(a, b, minimum_jerk(np.linspace(0.0, 1.0, 121)))
    assert np.allclose(poses[0], a) and np.allclose(poses[-1], b)
    world = torch.as_tensor(poses[:, None, :3, 3] + pts[None], dtype=torch.float32)
    assert float(shelf(world).min()) > 0.0  # never inside the shelf, between the search's samples too
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert float(steps.max()) < 0.05  # no jump at the waypoint


def test_walk_plan_bows_out_without_sliding_a_planted_foot() -> None:
    from favor.motion.config import Gait
    from favor.motion.walk import plan_walk

    def ankle(x: float, y: float) -> np.ndarray:
        return make_T(np.eye(3), [x, y, 0.08])

    a = {"right": ankle(0.1, 0.0), "left": ankle(-0.1, 0.0)}
    b = {"right": ankle(1.1, 0.0), "left": ankle(0.9, 0.0)}  # 1 m sideways
    gait = Gait()
    away = np.array([0.0, -0.1, 0.0])
    plan = plan_walk(a, b, 30, gait, detour=away)
    assert plan.steps == 2 and plan.num_frames > 0 and plan.progress[-1] == pytest.approx(1.0)
    for side in ("right", "left"):
        T = plan.ankles[side]
        assert np.allclose(T[-1][:3, 3], b[side][:3, 3], atol=1e-9)  # ends on the target foothold
        planted = plan.swing[side] < 1e-9
        both = planted[1:] & planted[:-1]
        moved = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
        assert float(moved[both].max()) < 1e-9  # a planted foot never moves, detour or not
        assert T[:, 2, 3].max() > 0.08 + 0.8 * gait.lift_m  # and a swinging one clears the floor
        assert T[:, 1, 3].min() < -0.05  # its footholds bow out with the walk
    mid = plan.num_frames // 2
    assert plan.pelvis_offset[mid, 1] < -0.05 and np.allclose(plan.pelvis_offset[[0, -1]], 0.0)


def _raise_left_arm(kin: PoseKinematics, rest: BodyParams, n: int):  # type: ignore[no-untyped-def]
    """A track of ``n`` frames raising the left arm forward (shoulder -1.2 rad about y), interpolated."""
    raised = rest.clone()
    body = raised.body_pose.clone()
    body[0, SMPLX_JOINT_NAMES.index("left_shoulder") - 1] = torch.tensor([0.0, -1.2, 0.0], dtype=body.dtype)
    raised.body_pose = body
    s = minimum_jerk(np.linspace(0.0, 1.0, n))
    return interpolate_keys(kin, BodyParams.cat([rest, raised]), np.zeros(n, np.int64), np.ones(n, np.int64), s)


def test_free_arm_is_planned_over_a_box_its_interpolated_swing_passes_through(kin: PoseKinematics, rest) -> None:
    """The free hand's joint-interpolated arc goes through a box that neither end touches: the planned
    wrist path goes around it, the ends stay and the hand does not jump."""
    from favor.motion.free_arm import plan_free_arm
    from favor.motion.phases import PhaseSpan

    model = get_body_model()
    fps, n = 30, 31
    track = _raise_left_arm(kin, rest, n)
    wrist = SMPLX_JOINT_NAMES.index("left_wrist")
    with torch.no_grad():
        arc = kin.pose_rotmats(track.local, track.transl).positions[:, wrist].double().numpy()
    box = PrimitiveSet([Primitive("box", make_T(np.eye(3), arc[n // 2]), (0.07, 0.07, 0.07), "box")])
    hand = model.regions.left_hand.vertices
    start = track.local.clone()
    with torch.no_grad():
        before = box(kin.vertices_local(track.local, track.transl, hand)).min(dim=1).values
    assert float(before.min()) < -0.02 and float(before[0]) > 0.05 and float(before[-1]) > 0.05  # the premise
    reports = plan_free_arm(
        kin, track, [PhaseSpan("carry", 0, 1, n - 1)], lambda ph: "right", lambda ph: box,
        lambda side: model.regions.hand(side).vertices[::8], lambda side: model.regions.hand(side).vertices,
        MotionOptions(fps=fps),
    )  # fmt: skip
    with torch.no_grad():
        after_v = kin.vertices_local(track.local, track.transl, hand)
        after = box(after_v).min(dim=1).values
    assert len(reports) == 1 and reports[0].kept and reports[0].side == "left"
    assert float(after.min()) > 0.0, f"the free hand still enters the box by {-float(after.min()) * 1000:.1f} mm"
    assert torch.equal(track.local[[0, -1]], start[[0, -1]])
    speed = (after_v[1:] - after_v[:-1]).norm(dim=-1).max() * fps
    assert float(speed) < 3.0
    trunk = SMPLX_JOINT_NAMES.index("left_collar")  # the joints before it (legs, spine, neck) stay
    assert torch.equal(track.local[:, :trunk], start[:, :trunk])


def test_free_arm_far_from_obstacles_is_left_alone(kin: PoseKinematics, rest) -> None:
    from favor.motion.free_arm import plan_free_arm
    from favor.motion.phases import PhaseSpan

    model = get_body_model()
    track = _raise_left_arm(kin, rest, 31)
    start = track.local.clone()
    far = PrimitiveSet([Primitive("box", make_T(np.eye(3), np.array([3.0, 3.0, 0.5])), (0.2, 0.2, 0.2), "far")])
    reports = plan_free_arm(
        kin, track, [PhaseSpan("carry", 0, 1, 30)], lambda ph: "right", lambda ph: far,
        lambda side: model.regions.hand(side).vertices[::8], lambda side: model.regions.hand(side).vertices,
        MotionOptions(),
    )  # fmt: skip
    assert reports == [] and torch.equal(track.local, start)


def _carry_case() -> tuple[torch.Tensor, torch.Tensor, PrimitiveSet, torch.Tensor]:
    """A 10 cm box held at the origin: ten hand points 2 mm inside its +x face, five 0.5 mm inside
    its -x face, eighty far away."""
    box = PrimitiveSet([Primitive("box", make_T(np.eye(3), [0.0, 0.0, 0.0]), (0.1, 0.1, 0.1), "held")], torch.float64)
    frames = 12
    rng = np.random.default_rng(5)
    inside = np.column_stack([np.full(10, 0.048), rng.uniform(-0.03, 0.03, (10, 2))])
    shallow = np.column_stack([np.full(5, -0.0495), rng.uniform(-0.03, 0.03, (5, 2))])
    far = rng.uniform(0.12, 0.3, (80, 3)) * rng.choice([-1.0, 1.0], (80, 3))
    pts = torch.as_tensor(np.concatenate([inside, shallow, far]), dtype=torch.float64)
    hand = pts[None].repeat(frames, 1, 1)
    window = torch.ones(frames, dtype=torch.float64)
    window[0] = window[-1] = 0.0
    return torch.eye(4, dtype=torch.float64).repeat(frames, 1, 1), hand, box, window


def test_eq6_culling_gives_the_same_correction_as_every_vertex(monkeypatch: pytest.MonkeyPatch) -> None:
    import favor.motion.carry as carry

    T, hand, box, window = _carry_case()
    o = MotionOptions()
    culled = carry.refine_binding(T, hand, np.eye(4), box, window, iters=20, reg=o.carry_reg, cull_m=o.carry_cull_m)
    full = carry.refine_binding(T, hand, np.eye(4), box, window, iters=20, reg=o.carry_reg, cull_m=math.inf)
    assert culled[3] == full[3] == 10  # the ten inner frames refined
    assert torch.allclose(culled[0], full[0], atol=1e-12)
    assert culled[2] == pytest.approx(full[2])
    # leave out the shallow vertices on the far face: pushing the deep ones out drives them in, the
    # check sees a left-out vertex inside and re-runs with all of them -- the full answer again
    loops: list[int] = []
    real_loop = carry._adam_correction

    def counted(pts: torch.Tensor, *args: object) -> torch.Tensor:
        loops.append(pts.shape[1])
        return real_loop(pts, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(carry, "_adam_correction", counted)
    fallback = carry.refine_binding(T, hand, np.eye(4), box, window, iters=20, reg=o.carry_reg, cull_m=-0.001)
    assert loops == [10, 95]
    assert torch.allclose(fallback[0], full[0], atol=1e-12)


def test_clearance_search_among_many_obstacles_matches_the_search_over_all_of_them() -> None:
    """The search looks only at obstacles within reach; a plain SDF callable sees them all."""
    rng = np.random.default_rng(2)
    clutter = [Primitive("box", make_T(np.eye(3), c), (0.08, 0.08, 0.3), f"c{i}") for i, c in enumerate(
        np.column_stack([rng.uniform(-3, 3, 80), rng.uniform(-3, 3, 80), rng.uniform(0.2, 1.5, 80)])
    )]  # fmt: skip
    wall = Primitive("box", make_T(np.eye(3), [0.5, 0.0, 0.95]), (0.04, 0.6, 0.3), "wall")
    obstacles = PrimitiveSet([*clutter, wall])
    T_a, T_b = make_T(np.eye(3), [0.2, 0.0, 1.0]), make_T(np.eye(3), [0.8, 0.0, 1.0])
    hand = rng.uniform(-0.04, 0.04, (40, 3))
    fast = clearance_path(obstacles, T_a, T_b, hand, 0.05, 0.4)
    every = clearance_path(lambda p: obstacles(p), T_a, T_b, hand, 0.05, 0.4)
    assert len(obstacles.near(T_a[:3, 3] - 0.5, T_b[:3, 3] + 0.5, 0.1)) < len(obstacles)
    assert fast.height == every.height > 0 and np.array_equal(fast.offset, every.offset)
    assert fast.gap == pytest.approx(every.gap)


def test_coarse_then_fine_clearance_search_gives_the_exhaustive_answer() -> None:
    """Random clutter, both when some path keeps the clearance and when none does (least miss)."""
    rng = np.random.default_rng(0)
    missed = 0
    for trial in range(24):
        centres = rng.uniform([-0.2, -0.4, 0.6], [1.0, 0.4, 1.3], (int(rng.integers(1, 8)), 3))
        boxes = [
            Primitive("box", make_T(np.eye(3), c), tuple(rng.uniform(0.03, 0.5, 3)), f"b{i}")
            for i, c in enumerate(centres)
        ]
        obstacles = PrimitiveSet(boxes)
        T_a = make_T(np.eye(3), [0.2, rng.uniform(-0.2, 0.2), 1.0])
        T_b = make_T(np.eye(3), [0.8, rng.uniform(-0.2, 0.2), rng.uniform(0.8, 1.2)])
        hand = rng.uniform(-0.05, 0.05, (100, 3))
        body = {"back": np.array([-1.0, 0.0, 0.0]), "body_xy": np.array([-0.2, 0.0])} if trial % 2 else {}
        fast = clearance_path(obstacles, T_a, T_b, hand, 0.05, 0.4, **body)  # type: ignore[arg-type]
        every = clearance_path(obstacles, T_a, T_b, hand, 0.05, 0.4, coarse=(1, 1), **body)  # type: ignore[arg-type]
        assert (fast.height, tuple(fast.offset)) == (every.height, tuple(every.offset)), trial
        assert fast.gap == pytest.approx(every.gap)
        missed += every.gap < 0.05
    assert 4 <= missed <= 20  # both branches were exercised


def test_the_motion_places_an_object_as_the_keyframes_turned_it_only_by_a_symmetry() -> None:
    from favor.geometry.transforms import T_from_pose
    from favor.motion.examples import make_case
    from favor.motion.steps import read_steps
    from favor.schemas.motion import Grounding

    scene, grounding, doc = make_case()
    target = grounding["steps"][0]["target_pose"]
    quarter = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # a quarter turn about z

    def target_of(position: list[float], rotation: list[float]) -> np.ndarray:
        kf = doc.model_copy(deep=True)
        kf.objects["can"].position[2], kf.objects["can"].rotation[2] = position, rotation
        return read_steps(scene, Grounding.model_validate(grounding), kf)[0].T_target

    # the can (a cylinder) turned about its axis: where the grounding puts it, as the keyframes hold it
    np.testing.assert_allclose(target_of(target["position"], quarter), T_from_pose(target["position"], quarter))
    # elsewhere, or tipped over: the grounding's pose
    grounded = T_from_pose(target["position"], target["rotation"])
    off = [target["position"][0] + 0.05, *target["position"][1:]]
    np.testing.assert_allclose(target_of(off, quarter), grounded)
    tipped = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]
    np.testing.assert_allclose(target_of(target["position"], tipped), grounded)


def test_the_yielding_plan_frees_an_empty_hand_in_the_named_phases_only() -> None:
    """``_free_wrists`` drops the wrist path (NaN) in the named phases where the hand holds nothing."""
    from favor.motion.phases import Timeline
    from favor.motion.synthesize import _free_wrists

    tl = Timeline()
    fingers = np.zeros((3, 15, 3))
    for name, carried in (("reach", None), ("carry", "mug"), ("retreat", None), ("return", None)):
        tl.add(name, 0, 0, 1, np.linspace(0, 1, 3), fingers=fingers, side="right", carried=carried)
    targets = {"right": torch.ones(12, 3), "left": torch.full((12, 3), float("nan"))}
    assert _free_wrists(targets, tl, ()) is targets
    out = _free_wrists(targets, tl, ("reach", "carry", "return"))
    free = torch.isnan(out["right"][:, 0]).numpy()
    # reach and return are freed; the carry keeps its path although it is named (the hand holds the mug)
    assert free.tolist() == [True] * 3 + [False] * 3 + [False] * 3 + [True] * 3
    assert torch.isnan(out["left"]).all() and not torch.isnan(targets["right"]).any()
