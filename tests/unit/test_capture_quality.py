"""The issue's quality bars, end to end (slow): a synthetic product motion and the three real recordings."""

from __future__ import annotations

from pathlib import Path

import pytest

from favor.body import get_body_model
from favor.capture.evaluate import (
    BOX_RISE_M,
    EVENT_FRAMES,
    JOINT_ERROR_MM,
    REAL_CAPTURES,
    REAL_RMS_MM,
    real_case,
    synthetic_case,
)

pytestmark = [pytest.mark.unit, pytest.mark.slow]

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "c3d"


def test_synthetic_product_motion_within_25_mm_and_3_frames(tmp_path):
    out = synthetic_case(get_body_model("mannequin"), 0, 0, tmp_path)
    assert out["preset"] == "vicon-plug-in-gait"
    assert out["joint_error_mm"] <= JOINT_ERROR_MM
    assert [(e["type"], e["object"]) for e in out["events"]] == [("grasp", "can"), ("release", "can")]
    for found, truth in zip(out["events"], out["events_truth"], strict=True):
        assert abs(found["frame"] - truth["frame"]) <= EVENT_FRAMES
    assert out["passed"]


@pytest.mark.parametrize("name", sorted(REAL_CAPTURES))
def test_real_recording(name):
    if not (DATA / name).is_file():
        pytest.skip(f"{DATA / name} is absent (the shared data folder is not mounted here)")
    out = real_case(DATA / name, REAL_CAPTURES[name])
    assert out["rms_mm"] <= REAL_RMS_MM
    assert out["frames"] == out["frames_expected"]  # no frame lost
    if REAL_CAPTURES[name].get("lift"):
        assert out["box_rise_m"] >= BOX_RISE_M
        assert [e["type"] for e in out["events"]] == ["grasp", "release"]
    assert out["passed"]
