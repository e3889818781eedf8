"""``favor eval inbetween --on-sequences``: the engines in-between a dataset's own keyframes (the paper's protocol)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from favor.body import get_body_model
from favor.dataset.index import build_index, split_of, write_index
from favor.dataset.sequence import read_sequence
from favor.eval.inbetween import run_sequence_eval, sequence_keyframes

pytestmark = pytest.mark.unit
ROOT = Path(__file__).resolve().parents[2]
SEQUENCES = sorted((ROOT / "data" / "synth-f16").rglob("synth-s0-*.npz"))


@pytest.mark.skipif(not SEQUENCES, reason="data/synth-f16 holds no sequences")
def test_a_sequences_keyframes_are_its_spot_grasp_and_release() -> None:
    model = get_body_model()
    record = read_sequence(SEQUENCES[0])
    got = sequence_keyframes(record, model)
    assert got is not None
    scene, grounding, doc = got
    assert doc.num_frames == 3 and [e.type for e in doc.events] == ["grasp", "release"]
    g, r = record.grasp_frame, record.release_frame
    np.testing.assert_allclose(
        np.reshape(doc.frames.body_pose[1], (21, 3)), record.poses[g, 3:66].reshape(21, 3), atol=1e-6
    )
    np.testing.assert_allclose(
        np.reshape(doc.frames.body_pose[2], (21, 3)), record.poses[r, 3:66].reshape(21, 3), atol=1e-6
    )
    assert doc.frames.body_pose[0] != doc.frames.body_pose[1]  # the start is the rest pose at the spot
    assert grounding["steps"][0]["object"] == record.object_id and scene.object(record.object_id)
    bare = read_sequence(SEQUENCES[0])
    bare.grounding = None
    assert sequence_keyframes(bare, model) is None


@pytest.mark.skipif(not SEQUENCES, reason="data/synth-f16 holds no sequences")
def test_the_synthesizer_on_its_own_keyframes_is_the_float32_reference(tmp_path: Path) -> None:
    shutil.copy(SEQUENCES[0], tmp_path / SEQUENCES[0].name)
    write_index(tmp_path, build_index(tmp_path))
    split = split_of(SEQUENCES[0].stem)
    report = run_sequence_eval(("synth",), tmp_path, split=split, progress=False)
    assert report["protocol"] == "sequences" and report["reference"]["sequences"] == 1 and report["skipped"] == []
    synth = report["engines"]["synth"]
    assert synth["total"] == 1 and synth["fallback_rate"] == 0.0
    floor = synth["pskl_j_resynth"]
    assert floor["0g"]["gt_to_pred"] == pytest.approx(0.0, abs=1e-9)  # the reference is these very motions
    stored = synth["pskl_j"]["0g"]
    assert stored["n_pred"] == stored["n_ref"] == 1 and stored["gt_to_pred"] > 0.0  # float16 storage is not
    # the upper-body columns read the same two sets over the 13 upper joints only
    assert synth["pskl_j_resynth_upper"]["gp"]["gt_to_pred"] == pytest.approx(0.0, abs=1e-9)
    assert synth["pskl_j_upper"]["0g"]["gt_to_pred"] != stored["gt_to_pred"]


SHORT = ROOT / "data" / "synth-f16" / "shard-0001" / "synth-s0-000131.npz"


@pytest.mark.skipif(not SHORT.is_file(), reason="data/synth-f16 lacks synth-s0-000131")
def test_a_rollout_that_arrives_at_once_still_gives_every_phase_a_frame() -> None:
    """synth-s0-000131's carry is so short that INET arrived within two frames; the place phase was empty
    and the object's landing ramp raised IndexError."""
    from favor.motion.stage import _engine_motion
    from favor.pipeline import StageInput
    from favor.schemas.api import Options

    got = sequence_keyframes(read_sequence(SHORT), get_body_model())
    assert got is not None
    scene, grounding, doc = got
    inp = StageInput(scene, "", Options(inbetween_engine="inet"))
    inp.previous = {"grounding": {"grounding": grounding}, "keyframe": {"motion": doc.model_dump(by_alias=True)}}
    motion = _engine_motion(inp, enforce=False)
    assert motion.generator is not None and motion.generator.inbetween is not None
    assert motion.generator.inbetween.engine == "inet"
    release = next(e.frame for e in motion.events if e.type == "release")
    track = motion.objects[grounding["steps"][0]["object"]]
    target = grounding["steps"][0]["target_pose"]["position"]
    np.testing.assert_allclose(track.position[release], target, atol=1e-6)  # it lands on its target
