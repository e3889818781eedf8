"""ingest_file / ingest_bytes and ``favor ingest`` on a small synthetic C3D and a favor.motion file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from favor.body import get_body_model
from favor.capture.c3d import write_c3d
from favor.capture.evaluate import joint_error_mm, landmark_markers, swing_motion
from favor.capture.ingest import ingest_bytes, ingest_file, with_motion
from favor.capture.markers import presets
from favor.capture.output import params_of_record, record_motion
from favor.cli import main
from favor.dataset.sequence import read_sequence, write_sequence
from favor.errors import FavorError
from favor.schemas.ingest import IngestOptions
from favor.schemas.motion import Motion

pytestmark = pytest.mark.unit

RATE = 50.0
FRAMES = 91  # 1.8 s -> 55 frames at 30 fps


@pytest.fixture(scope="module")
def body():
    return get_body_model("mannequin")


@pytest.fixture(scope="module")
def capture(body, tmp_path_factory):
    """A Plug-in Gait C3D (labels of the preset, 3 mm noise, 10 % dropped) and its ground truth."""
    pig = presets()["vicon-plug-in-gait"]
    truth = swing_motion(body, FRAMES, RATE)
    pts, _, _ = landmark_markers(body, truth, [m.landmark for m in pig.markers], noise_m=0.003, drop=0.1, seed=1)
    path = tmp_path_factory.mktemp("c3d") / "walk.c3d"
    write_c3d(path, [f"Subject:{m.label}" for m in pig.markers], pts, RATE)
    return path, truth, pts


@pytest.fixture(scope="module")
def result(capture):
    return ingest_file(capture[0], IngestOptions(fps=int(RATE)))


def test_ingest_fits_the_capture_and_reports(body, capture, result):
    _, truth, pts = capture
    report = result.report
    assert report.sequence == "walk"
    assert report.preset == "vicon-plug-in-gait"
    assert report.frames == FRAMES and report.fps == RATE
    assert len(report.markers_used) == len(presets()["vicon-plug-in-gait"].markers)
    assert report.missing_fraction == pytest.approx(float(np.isnan(pts[..., 0]).mean()), abs=1e-6)
    assert report.marker_rms_mm is not None and report.marker_rms_mm < 15.0
    assert report.marker_max_mm is not None and report.marker_max_mm >= report.marker_rms_mm
    assert joint_error_mm(body, params_of_record(result.sequence), truth) < 25.0
    doc = json.loads(report.model_dump_json(by_alias=True))
    assert doc["schema"] == "favor.ingest-report/v1"


def test_sequence_keeps_markers_and_round_trips(result, tmp_path):
    seq = result.sequence
    assert seq.source == "capture" and seq.body_model == "mannequin"
    assert seq.marker_positions is not None and seq.marker_positions.shape == (FRAMES, len(seq.marker_labels), 3)
    back = read_sequence(write_sequence(tmp_path / "walk.npz", seq))
    assert back.marker_labels == seq.marker_labels
    assert np.allclose(back.poses, seq.poses, atol=1e-5)
    motion = record_motion(back)
    assert motion.num_frames == FRAMES


def test_resample_to_30_and_120_fps(capture):
    data = capture[0].read_bytes()
    for fps, frames in ((30, 55), (120, 217)):
        out = ingest_bytes(data, "walk.c3d", IngestOptions(fps=fps, name="w"))
        assert out.report.frames == frames == out.sequence.num_frames
        assert out.report.fps == fps


def test_motion_document_validates(result):
    doc = with_motion(result).motion
    assert doc is not None
    motion = Motion.model_validate(doc)
    assert motion.num_frames == FRAMES and motion.body.model == "mannequin"


def test_motion_json_input_skips_the_fit(result, tmp_path):
    path = tmp_path / "m.json"
    path.write_text(json.dumps(with_motion(result).motion))
    out = ingest_file(path, IngestOptions(fps=25))
    assert out.report.preset is None and out.report.markers_used == []
    assert out.report.marker_rms_mm is None
    assert out.report.frames == 1 + (FRAMES - 1) * 25 // 50


def test_cli_writes_the_sequence_and_prints_the_report(capture, tmp_path, capsys):
    out_dir = tmp_path / "out"
    code = main(["ingest", str(capture[0]), "-o", str(out_dir), "--fps", "25", "--motion", str(tmp_path / "m.json")])
    report = json.loads(capsys.readouterr().out)
    assert code == 0
    assert report["schema"] == "favor.ingest-report/v1" and report["frames"] == 46
    assert read_sequence(out_dir / "walk.npz").num_frames == 46
    Motion.model_validate(json.loads((tmp_path / "m.json").read_text()))


@pytest.mark.parametrize(
    ("payload", "kind"),
    [(b"not a c3d at all, just text", None), (b"", "empty-capture")],
)
def test_bad_input_is_a_problem_and_writes_nothing(tmp_path, capsys, payload, kind):
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(payload)
    out_dir = tmp_path / "out"
    code = main(["ingest", str(bad), "-o", str(out_dir)])
    problem = json.loads(capsys.readouterr().out)
    assert code == 2
    assert problem["type"].endswith(kind) if kind else problem["status"] == 422
    assert not out_dir.exists() or not any(out_dir.iterdir())


def test_unknown_marker_set_and_bad_options(tmp_path, capsys):
    pts = np.random.default_rng(0).normal(size=(20, 8, 3))
    path = tmp_path / "odd.c3d"
    write_c3d(path, [f"Q{i}" for i in range(8)], pts, 100.0)
    with pytest.raises(FavorError) as e:
        ingest_file(path, IngestOptions())
    assert e.value.type == "unknown-marker-set"
    assert main(["ingest", str(path), "-o", str(tmp_path / "o"), "--object", "noequals"]) == 2
    assert "NAME=SHAPE" in json.loads(capsys.readouterr().out)["detail"]


def test_render_motion_shows_an_ingested_sequence_with_its_markers(result, tmp_path, capsys):
    npz = write_sequence(tmp_path / "walk.npz", result.sequence)
    out = tmp_path / "walk.gif"
    code = main(["render-motion", str(npz), "--out", str(out), "--size", "64", "--every", "30"])
    assert code == 0, capsys.readouterr().out
    assert out.stat().st_size > 0 and (tmp_path / "walk_sheet.png").is_file()
    from favor.motion.render_motion import render_motion

    motion = record_motion(result.sequence)
    from favor.capture.output import floor_scene

    floor = floor_scene(tuple(result.sequence.trans[0, :2]), 1.5)
    markers = result.sequence.marker_positions
    render_motion(motion, floor, tmp_path / "m.gif", size=160, every=200, markers=markers)
    render_motion(motion, floor, tmp_path / "n.gif", size=160, every=200)
    from PIL import Image

    def reds(path):  # the markers are the only red in the picture (the body is light blue, the floor grey)
        img = np.asarray(Image.open(path).convert("RGB")).astype(int)
        return int(((img[..., 0] > 150) & (img[..., 1] < 110) & (img[..., 2] < 110)).sum())

    assert reds(tmp_path / "n_sheet.png") == 0
    assert reds(tmp_path / "m_sheet.png") > 30


def test_amass_npz_input_is_resampled(result, tmp_path):
    npz = write_sequence(tmp_path / "amass.npz", result.sequence)
    out = ingest_file(npz, IngestOptions(fps=10))
    assert out.report.preset is None and out.report.frames == 1 + (FRAMES - 1) * 10 // 50
    assert out.sequence.marker_positions is None
    assert np.allclose(out.sequence.poses[1], result.sequence.poses[5], atol=1e-4)  # frame 1 at 10 fps = 5 at 50


def test_object_group_without_markers_is_a_problem(capture, tmp_path, capsys):
    out_dir = tmp_path / "out"
    assert main(["ingest", str(capture[0]), "-o", str(out_dir), "--object", "nothere=box"]) == 2
    assert json.loads(capsys.readouterr().out)["type"].endswith("object-markers")
    assert not out_dir.exists()


def test_eval_ingest_exits_2_below_a_threshold(monkeypatch, capsys):
    import favor.capture.evaluate as evaluate

    for passed, code in ((True, 0), (False, 2)):
        monkeypatch.setattr(evaluate, "evaluate_ingest", lambda *a, passed=passed, **k: {"passed": passed})
        assert main(["eval", "ingest", "--synthetic", "0", "--no-real"]) == code
        assert json.loads(capsys.readouterr().out) == {"passed": passed}
