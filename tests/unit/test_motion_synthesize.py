"""The in-between motion end to end on a hand-made keyframe document (no keyframe optimizer)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyParams, get_body_model
from favor.errors import FavorError
from favor.geometry.transforms import invert_T
from favor.motion import MotionOptions, synthesize_detailed, synthesize_motion
from favor.motion.examples import keyframe_document, make_case, object_pose
from favor.motion.kinematics import PoseKinematics, transform_of_joint
from favor.pipeline import StageInput, get_stage
from favor.schemas.api import Options
from favor.schemas.motion import Motion

pytestmark = pytest.mark.unit
WRIST = SMPLX_JOINT_NAMES.index("right_wrist")
FAST = MotionOptions().fast()


@pytest.fixture(scope="module")
def case():  # type: ignore[no-untyped-def]
    return make_case()


@pytest.fixture(scope="module")
def synthesis(case):  # type: ignore[no-untyped-def]
    scene, grounding, doc = case
    return synthesize_detailed(scene, grounding, doc, FAST)


def _wrists(motion: Motion) -> np.ndarray:
    model = get_body_model()
    params = BodyParams.from_frames(motion.frames.model_dump(), motion.body.betas)
    with torch.no_grad():
        return transform_of_joint(PoseKinematics(model).pose(params), WRIST).double().numpy()


def test_output_is_a_valid_motion_with_one_grasp_release_pair(synthesis) -> None:  # type: ignore[no-untyped-def]
    m = Motion.model_validate(synthesis.motion.dump())
    assert m.fps == 30 and m.num_frames == len(m.frames.transl) > 100
    assert [(e.type, e.object, e.hand) for e in m.events] == [("grasp", "can", "right"), ("release", "can", "right")]
    grasp, release = (e.frame for e in m.events)
    assert 0 < grasp < release < m.num_frames - 1
    assert m.grounding is not None and m.grounding.steps[0].object == "can"
    names = [p.name for p in synthesis.timeline.phases]
    assert names == [
        "hold",
        "reach",
        "approach",
        "grasp",
        "lift",
        "carry",
        "place",
        "release",
        "retreat",
        "return",
        "hold",
    ]
    for key in ("contact_ratio", "siv_cm3", "max_penetration_mm", "foot_skating_cm_per_s", "max_vertex_speed_m_s"):
        assert key in m.metrics


def test_object_is_static_before_the_grasp_and_exactly_at_its_target_after_the_release(case, synthesis) -> None:  # type: ignore[no-untyped-def]
    _, grounding, _ = case
    m = synthesis.motion
    grasp, release = (e.frame for e in m.events)
    step = grounding["steps"][0]
    track = m.objects["can"]
    assert all(p == step["start_pose"]["position"] for p in track.position[: grasp + 1])
    assert all(p == step["target_pose"]["position"] for p in track.position[release:])
    assert all(q == step["target_pose"]["rotation"] for q in track.rotation[release:])
    lifted = max(p[2] for p in track.position)
    assert lifted > step["start_pose"]["position"][2] + 0.05


def test_carried_object_keeps_the_grasp_relation_to_the_hand(synthesis) -> None:  # type: ignore[no-untyped-def]
    m = synthesis.motion
    grasp, release = (e.frame for e in m.events)
    wrists = _wrists(m)
    rel = [invert_T(wrists[f]) @ object_pose(m, "can", f) for f in range(grasp, release + 1)]
    drift = max(float(np.linalg.norm(r[:3, 3] - rel[0][:3, 3])) for r in rel)
    assert drift < 0.01  # eq. 6 moves it by millimetres at most
    assert m.metrics["hand_object_distance_grasp_mm"] <= 5.0
    assert m.metrics["hand_object_distance_release_mm"] <= 5.0
    assert m.metrics["contact_ratio"] == 1.0


def test_wrist_follows_its_planned_path(synthesis) -> None:  # type: ignore[no-untyped-def]
    targets = np.stack(synthesis.timeline.wrist)
    has = ~np.isnan(targets[:, 0, 3])
    wrists = _wrists(synthesis.motion)
    err = np.linalg.norm(wrists[has, :3, 3] - targets[has, :3, 3], axis=-1)
    assert float(err.max()) < 0.005


def test_feet_stay_planted_and_the_motion_is_plausible(synthesis) -> None:  # type: ignore[no-untyped-def]
    metrics = synthesis.motion.metrics
    assert metrics["foot_skating_cm_per_s"] <= 1.0
    assert abs(metrics["floor_offset_mm"]) <= 20.0
    assert metrics["max_penetration_mm"] <= 10.0
    assert metrics["object_penetration_mm"] <= 5.0
    assert 0.2 < metrics["max_vertex_speed_m_s"] < 3.0


def test_120_fps_keeps_the_timing(case, synthesis) -> None:  # type: ignore[no-untyped-def]
    scene, grounding, doc = case
    fast = synthesize_motion(scene, grounding, doc, MotionOptions(fps=120).fast())
    assert fast.fps == 120
    assert fast.num_frames == pytest.approx(4 * synthesis.motion.num_frames, rel=0.03)
    t30 = [e.frame / 30 for e in synthesis.motion.events]
    t120 = [e.frame / 120 for e in fast.events]
    assert t120 == pytest.approx(t30, abs=0.05)


def test_two_steps_give_two_grasp_release_pairs(case) -> None:  # type: ignore[no-untyped-def]
    scene, grounding, doc = case
    params = BodyParams.from_frames(doc.frames.model_dump(), doc.body.betas)
    step = grounding["steps"][0]
    back = {**step, "start_pose": step["target_pose"], "target_pose": step["start_pose"]}
    g2 = {"program": grounding["program"], "steps": [step, back]}
    # the second step's keys: start at rest, grasp where the first placed, place where the first grasped
    poses = [params.index(0), params.index(1), params.index(2), params.index(0), params.index(2), params.index(1)]
    doc2 = keyframe_document(poses, g2, [("can", "right"), ("can", "right")])
    m = synthesize_motion(scene, g2, doc2, FAST)
    assert [e.type for e in m.events] == ["grasp", "release", "grasp", "release"]
    frames = [e.frame for e in m.events]
    assert frames == sorted(frames)
    assert m.objects["can"].position[-1] == step["start_pose"]["position"]
    assert m.objects["can"].position[frames[1]] == step["target_pose"]["position"]


def test_t_pose_start_option(case) -> None:  # type: ignore[no-untyped-def]
    scene, grounding, doc = case
    m = synthesize_motion(scene, grounding, doc, MotionOptions(start_pose="t-pose").fast())
    assert np.allclose(m.frames.body_pose[0], 0.0, atol=1e-5)
    assert m.metrics["foot_skating_cm_per_s"] <= 1.0


def test_a_keyframe_document_that_does_not_match_the_grounding_is_refused(case) -> None:  # type: ignore[no-untyped-def]
    scene, grounding, doc = case
    two = {"program": "x", "steps": grounding["steps"] * 2}
    with pytest.raises(FavorError) as e:
        synthesize_motion(scene, two, doc, FAST)
    assert e.value.type == "invalid-request"


def test_inbetween_stage_consumes_the_keyframe_stage_output(case) -> None:  # type: ignore[no-untyped-def]
    scene, grounding, doc = case
    inp = StageInput(scene, "move the can", Options(fps=30), job_id="job-1")
    inp.previous = {"grounding": {"grounding": grounding}, "keyframe": {"motion": doc.dump()}}
    out = get_stage("inbetween")(inp)
    m = Motion.model_validate(out["motion"])
    assert m.job_id == "job-1" and len(m.events) == 2
    with pytest.raises(FavorError):
        get_stage("inbetween")(StageInput(scene, "x", Options()))


def test_the_avatar_walks_from_where_the_scene_puts_it_to_its_standing_spot(case) -> None:  # type: ignore[no-untyped-def]
    """scene.human 1.1 m to the side, facing away from the table: the motion starts there and walks over."""
    scene, grounding, doc = case
    start = {"position": [-1.1, -0.9], "yaw": 0.0, "betas": [0.0] * 10}
    away = scene.model_copy(update={"human": scene.human.model_copy(update=start)})
    syn = synthesize_detailed(away, grounding, doc, FAST)
    names = [p.name for p in syn.timeline.phases]
    assert names[:2] == ["hold", "walk"] and names.count("walk") == 1
    model = get_body_model()
    params = BodyParams.from_frames(syn.motion.frames.model_dump(), syn.motion.body.betas)
    kin = PoseKinematics(model)
    with torch.no_grad():
        posed = kin.pose(params)
    pelvis = posed.positions[:, 0].double().numpy()
    assert np.allclose(pelvis[0, :2], start["position"], atol=1e-3)  # where the scene says it starts
    walk = next(p for p in syn.timeline.phases if p.name == "walk")
    assert np.linalg.norm(pelvis[walk.last, :2] - pelvis[walk.last + 1, :2]) < 0.01  # arrives at the spot
    m = syn.motion.metrics
    assert m["foot_skating_cm_per_s"] <= 1.0  # planted feet do not slide while it walks
    assert abs(m["floor_offset_mm"]) <= 20.0
    assert m["max_vertex_speed_m_s"] <= 3.0
    assert m["hand_object_distance_grasp_mm"] <= 5.0
    # the feet really step: each sole leaves the floor during the walk, and both end planted
    with torch.no_grad():
        soles = {
            s: kin.skin(posed, getattr(model.regions, f"{s}_sole")).double().numpy()[..., 2].min(axis=1)
            for s in ("left", "right")
        }
    for side, z in soles.items():
        assert z[walk.first : walk.last + 1].max() > 0.03, side
        assert abs(z[walk.last]) < 0.005, side
