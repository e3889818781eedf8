"""Carrying while walking and the natural free arm (issue 16, items 1 and 3)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyParams, get_body_model
from favor.errors import FavorError
from favor.geometry.transforms import T_from_pose
from favor.keyframes.config import KeyframeOptions
from favor.keyframes.solve import _centre, _posed, carry_spots
from favor.keyframes.standing import ReachModel, ranked_standing_spots
from favor.motion import MotionOptions
from favor.motion.bounds import MotionBounds, check_motion
from favor.motion.examples import make_case
from favor.motion.kinematics import PoseKinematics
from favor.motion.synthesize import synthesize_detailed
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit
DINING = Path(__file__).resolve().parents[2] / "examples" / "dining_room.json"
J = SMPLX_JOINT_NAMES.index


def _dining() -> Scene:
    return Scene.model_validate(json.loads(DINING.read_text()))


def _on_tray(scene: Scene) -> np.ndarray:
    """The candle's pose standing on the tray (the tray's top is 2 cm above the table)."""
    candle, tray = scene.object("candle"), scene.object("tray")
    z = float(candle.position[2]) - 0.9 + 0.75 + 0.02
    return T_from_pose([tray.position[0], tray.position[1], z], candle.rotation)


def test_no_single_spot_reaches_the_candle_and_the_tray_so_the_step_is_split() -> None:
    scene = _dining()
    candle = scene.object("candle")
    T_target = _on_tray(scene)
    points = [_centre(candle), _centre(_posed(candle, T_target))]
    with pytest.raises(FavorError) as e:
        ranked_standing_spots(scene, points, "auto")
    assert e.value.type == "unreachable"
    (grasp, place, hand), *_ = carry_spots(scene, candle, T_target, KeyframeOptions())
    reach = ReachModel()
    assert math.isfinite(reach.lean_needed(grasp, points[0], hand, 0.9))
    assert math.isfinite(reach.lean_needed(place, points[1], hand, 0.75))
    assert math.hypot(grasp.x - place.x, grasp.y - place.y) > 1.5  # from the sideboard round to the table's side


def test_a_target_no_spot_reaches_stays_unreachable() -> None:
    """Carrying does not make everything reachable: the middle of a 5 m table is out of reach from every side."""
    raw = json.loads(DINING.read_text())
    table = next(o for o in raw["objects"] if o["id"] == "table") | {"shape": {"type": "box", "size": [5.0, 5.0, 0.75]}}
    cup = next(o for o in raw["objects"] if o["id"] == "cup") | {"position": [-2.3, 0.0, 0.75]}
    big = Scene.model_validate(raw | {"objects": [table, cup], "human": None})
    cup = big.object("cup")
    with pytest.raises(FavorError) as e:
        carry_spots(big, cup, T_from_pose([0.0, 0.0, 0.75], cup.rotation), KeyframeOptions())
    assert e.value.type == "unreachable"


@pytest.fixture(scope="module")
def carried() -> tuple[Scene, Motion]:
    from favor.motion.stage import rearrange

    scene = _dining()
    return scene, rearrange(scene, "put the candle on the tray")  # gated: raises on a broken bound


def test_the_candle_is_carried_round_the_table_within_every_bound(carried: tuple[Scene, Motion]) -> None:
    scene, motion = carried
    checks = check_motion(scene, motion)
    assert all(c["passed"] for c in checks.values()), {k: c["reason"] for k, c in checks.items() if not c["passed"]}
    grasp = next(e for e in motion.events if e.type == "grasp")
    release = next(e for e in motion.events if e.type == "release")
    model = get_body_model()
    params = BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas)
    kin = PoseKinematics(model, params.betas[0])
    with torch.no_grad():
        posed = kin.pose(params)
    pelvis = posed.positions[:, 0].double().numpy()
    # it walks with the object in hand: grasped at the sideboard, released at the table's side
    assert np.linalg.norm(pelvis[release.frame, :2] - pelvis[grasp.frame, :2]) > 1.5
    # the object's trajectory is continuous and the object stays bound to the hand (eq. 6) the whole way
    track = np.asarray(motion.objects["candle"].position)
    speed = np.linalg.norm(np.diff(track, axis=0), axis=1) * motion.fps
    assert speed.max() < MotionBounds().vertex_speed_m_s
    carried_frames = np.arange(grasp.frame, release.frame + 1)
    wrist = posed.positions[carried_frames, J(f"{grasp.hand}_wrist")].double().numpy()
    R = posed.rotations[carried_frames, J(f"{grasp.hand}_wrist")].double().numpy()
    in_hand = np.einsum("fji,fj->fi", R, track[carried_frames] - wrist)  # the object in the wrist's frame
    assert np.linalg.norm(in_hand - in_hand[0], axis=1).max() < 0.01
    # the hand pose is held while carrying
    hand = np.asarray(getattr(motion.frames, f"{grasp.hand}_hand_pose"))[carried_frames]
    assert np.abs(hand - hand[0]).max() < 1e-4
    # it is held clear of the table and everything on it (the table top is 0.75 m)
    from favor.motion.measure import walking_runs

    walking = np.intersect1d(np.concatenate(walking_runs(pelvis[:, :2], motion.fps)), carried_frames)
    assert len(walking) > 5 * motion.fps and track[walking, 2].min() > 0.85


def test_the_knet_engine_carries_too(carried: tuple[Scene, Motion]) -> None:
    """The shipped KNET decodes the place at the place spot: grasp and place stand 1.5 m+ apart, feet planted."""
    from favor.keyframes.solve import grasp_keyframes

    scene, motion = carried
    assert motion.grounding is not None
    [step] = grasp_keyframes(scene, motion.grounding, KeyframeOptions(engine="knet"))
    assert step.place_spot is not None
    assert math.hypot(step.spot.x - step.place_spot.x, step.spot.y - step.place_spot.y) > 1.5
    with torch.no_grad():
        pelvis = get_body_model()(step.place).joints[0, 0].double().numpy()
    assert math.hypot(pelvis[0] - step.place_spot.x, pelvis[1] - step.place_spot.y) < 0.3
    assert step.metrics.feet_offset_mm < 20.0 and step.metrics.place_contact
    assert step.end_spot == step.place_spot


@pytest.fixture(scope="module")
def walked() -> tuple[Scene, Motion]:
    """The avatar starts 1.6 m back from the table and walks up to it to grasp (both arms hang on the walk)."""
    scene, grounding, doc = make_case()
    back = {"position": [0.3, -2.2], "yaw": math.pi / 2, "betas": [0.0] * 10}
    far = scene.model_copy(update={"human": scene.human.model_copy(update=back)})
    syn = synthesize_detailed(far, grounding, doc, replace(MotionOptions(fps=15).fast(), carry_refine=False))
    return far, syn.motion


def _joints(motion: Motion) -> np.ndarray:
    params = BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas)
    with torch.no_grad():
        return PoseKinematics(get_body_model(), params.betas[0]).pose(params).positions.double().numpy()


def test_the_hanging_arms_counter_swing_while_walking(walked: tuple[Scene, Motion]) -> None:
    from favor.body import facing_yaw
    from favor.motion.measure import walking_runs

    scene, motion = walked
    joints = _joints(motion)
    runs = walking_runs(joints[:, 0, :2], motion.fps)
    assert runs
    frames = np.concatenate(runs)
    yaw = facing_yaw(torch.as_tensor(joints[frames])).numpy()
    forward = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)

    def ahead(joint: str) -> np.ndarray:
        return np.einsum("fi,fi->f", joints[frames, J(joint), :2] - joints[frames, 0, :2], forward)

    for side in ("left", "right"):
        arm, leg = ahead(f"{side}_wrist"), ahead(f"{side}_ankle")
        assert np.corrcoef(arm, leg)[0, 1] < -0.5, side  # the arm goes back as the leg on its side goes forward
    m = motion.metrics
    assert 0.04 < m["free_arm_swing_m"] <= MotionBounds().free_arm_swing_m  # slight, not flung
    assert m["free_wrist_rise_m"] < 0.0  # the free hand hangs below the pelvis
    checks = check_motion(scene, motion)
    assert all(checks[c]["passed"] for c in ("free_arm_height", "free_arm_behind", "free_arm_swing"))


@pytest.mark.parametrize(("axis", "angle", "check"), [(2, 2.6, "free_arm_height"), (1, 1.4, "free_arm_behind")])
def test_a_free_arm_over_the_head_or_flung_behind_fails_its_bound(
    walked: tuple[Scene, Motion], axis: int, angle: float, check: str
) -> None:
    """The bound catches an arm raised over the head (from the T pose, 150 degrees up about the shoulder's
    forward axis) or thrown straight back (80 degrees about the vertical) on a few frames; the motion as
    made passes."""
    from favor.body import facing_yaw

    scene, motion = walked
    free = "left"  # the case grasps with the right hand
    k = J(f"{free}_shoulder") - 1  # body_pose has no pelvis
    bad = None
    for sign in (1.0, -1.0):  # the direction that does it (the other turns the arm into the body)
        pose = np.asarray(motion.frames.body_pose, dtype=np.float64).reshape(motion.num_frames, -1, 3).copy()
        pose[:10, k] = 0.0
        pose[:10, k, axis] = sign * angle
        frames = motion.frames.model_copy(update={"body_pose": pose.reshape(motion.num_frames, -1).tolist()})
        candidate = motion.model_copy(update={"frames": frames})
        joints = _joints(candidate)[:10]
        rel = joints[:, J(f"{free}_wrist")] - joints[:, 0]
        yaw = facing_yaw(torch.as_tensor(joints)).numpy()
        ahead = rel[:, 0] * np.cos(yaw) + rel[:, 1] * np.sin(yaw)
        over_head, behind = rel[:, 2].min() > 0.7, ahead.max() < -0.5
        if (check == "free_arm_height" and over_head) or (check == "free_arm_behind" and behind):
            bad = candidate
            break
    assert bad is not None
    stripped = {key: v for key, v in motion.metrics.items() if not key.startswith("free_")}  # measured again
    assert check_motion(scene, motion.model_copy(update={"metrics": stripped}))[check]["passed"]
    result = check_motion(scene, bad.model_copy(update={"metrics": stripped}))[check]
    assert not result["passed"] and result["reason"]


def test_the_swing_gives_way_where_the_swinging_hand_would_meet_an_obstacle() -> None:
    from favor.body import standing_at
    from favor.geometry.sdf import Primitive, PrimitiveSet
    from favor.geometry.transforms import make_T
    from favor.motion.free_arm import arm_vertex_ids, swing_arms
    from favor.motion.interpolate import interpolate_keys

    model = get_body_model()
    kin = PoseKinematics(model)
    rest = standing_at(model, None, 0.0, 0.0, 0.0)  # facing +x: the right hand hangs at -y
    n = 30
    lead = np.sin(np.linspace(0.0, np.pi, n))

    def track():  # type: ignore[no-untyped-def]
        return interpolate_keys(kin, rest, np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64), np.zeros(n))

    free = track()
    assert swing_arms(kin, free, np.arange(n), lead, ["left", "right"], 0.3) == {"left": 1.0, "right": 1.0}
    with torch.no_grad():
        hand = kin.skin(kin.pose(rest), model.regions.left_hand.vertices)[0].double().numpy()
    # a post just in front of the hanging left hand, where its forward swing goes
    centre = [float(hand[:, 0].max()) + 0.06, float(hand[:, 1].mean()), float(hand[:, 2].mean())]
    post = PrimitiveSet([Primitive("box", make_T(np.eye(3), centre), (0.06, 0.3, 0.3), "post")])
    ids = arm_vertex_ids(kin, "left")
    blocked = track()
    share = swing_arms(kin, blocked, np.arange(n), lead, ["left", "right"], 0.3, post, 0.02)
    assert share["left"] < 1.0 and share["right"] == 1.0  # the arm by the post gives way, the other swings
    with torch.no_grad():
        gap = post(kin.vertices_local(blocked.local, blocked.transl, ids).float()).min()
        gap0 = post(kin.vertices_local(track().local, track().transl, ids).float()).min()
    assert float(gap) >= min(float(gap0), 0.02) - 1e-4
