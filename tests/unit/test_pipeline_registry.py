"""Named pipelines in :mod:`favor.pipeline` and the ingest stage's helpers (no Redis, no fitting)."""

from __future__ import annotations

import base64
import hashlib
import io
import struct

import numpy as np
import pytest

from favor import pipeline
from favor.capture.stage import c3d_header_frames, check_frames, stage_output
from favor.capture.types import IngestResult
from favor.dataset.sequence import SequenceRecord, read_sequence
from favor.errors import FavorError
from favor.pipeline import CaptureInput, ExportInput, StageInput
from favor.schemas.api import RearrangeRequest
from favor.schemas.captures import CaptureRequest, capture_request_from_obj, options_from_obj
from favor.schemas.exports import ExportRequest
from favor.schemas.ingest import IngestReport

pytestmark = pytest.mark.unit

SCENE = {
    "schema": "favor.scene/v1",
    "objects": [
        {
            "id": "table",
            "category": "table",
            "static": True,
            "shape": {"type": "box", "size": [1, 1, 0.7]},
            "position": [0, 0, 0],
        },
        {"id": "cup", "category": "cup", "shape": {"type": "sphere", "radius": 0.05}, "position": [0, 0, 0.75]},
    ],
}


def capture_request(data: bytes, name: str = "walk.c3d", **options: object) -> dict[str, object]:
    return {"filename": name, "size": len(data), "sha256": hashlib.sha256(data).hexdigest(), "options": options}


def test_each_pipeline_has_its_request_model_and_stages() -> None:
    assert set(pipeline.PIPELINES) == {"rearrange", "ingest", "export"}
    rearrange, ingest = pipeline.get_pipeline("rearrange"), pipeline.get_pipeline("ingest")
    export = pipeline.get_pipeline("export")
    assert export.stages == ("export",) and export.request_model is ExportRequest and export.payload
    assert rearrange.stages == pipeline.ORDER == ("grounding", "keyframe", "inbetween")
    assert rearrange.request_model is RearrangeRequest and not rearrange.payload
    assert ingest.stages == ("ingest",) and ingest.request_model is CaptureRequest and ingest.payload
    every = [s for p in pipeline.PIPELINES.values() for s in p.stages]
    assert len(every) == len(set(every)), "a stage name (a stream) belongs to one pipeline"
    for p in pipeline.PIPELINES.values():
        for s in p.stages:
            assert pipeline.pipeline_of(s) is p
    with pytest.raises(KeyError, match="pipelines are rearrange, ingest, export"):
        pipeline.get_pipeline("nope")
    with pytest.raises(KeyError, match="unknown stage"):
        pipeline.pipeline_of("render")


def test_register_refuses_a_stage_of_no_pipeline_and_names_the_known_ones() -> None:
    with pytest.raises(ValueError, match="grounding, keyframe, inbetween, ingest, export"):
        pipeline.register("render")


def test_stage_names_are_per_pipeline_and_ingest_is_absent_without_its_library() -> None:
    assert set(pipeline.stage_names()) <= set(pipeline.ORDER)
    assert pipeline.stage_names() == pipeline.stage_names("rearrange")
    from favor.capture.stage import library_present

    if not library_present():
        assert pipeline.stage_names("ingest") == ()
        with pytest.raises(KeyError, match="not available"):
            pipeline.get_stage("ingest")
    else:
        assert pipeline.stage_names("ingest") == ("ingest",)


def test_registered_ingest_stage_is_returned_by_get_stage(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(pipeline.STAGES, "ingest", lambda inp: {"got": len(inp.data)})
    assert pipeline.stage_names("ingest") == ("ingest",)
    assert pipeline.get_stage("ingest")(CaptureInput(CaptureRequest(**capture_request(b"abc")), b"abc")) == {"got": 3}


def test_each_pipeline_builds_its_own_stage_input_from_a_stored_request() -> None:
    rearrange = pipeline.get_pipeline("rearrange").build_input(
        {"scene": SCENE, "instruction": "put the cup on the table"}, "j1", None
    )
    assert isinstance(rearrange, StageInput) and rearrange.instruction == "put the cup on the table"
    data = b"FAKE-CAPTURE frames=3"
    inp = pipeline.get_pipeline("ingest").build_input(capture_request(data, fps=60), "j2", data)
    assert isinstance(inp, CaptureInput) and inp.data == data and inp.job_id == "j2"
    assert inp.request.options.fps == 60 and inp.request.filename == "walk.c3d"
    with pytest.raises(FavorError) as gone:
        pipeline.get_pipeline("ingest").build_input(capture_request(data), "j3", None)
    assert gone.value.type == "job-expired" and gone.value.status == 410
    with pytest.raises(FavorError) as bad:
        pipeline.get_pipeline("ingest").build_input({"scene": SCENE, "instruction": "x"}, "j4", data)
    assert bad.value.type == "invalid-request"
    export = pipeline.get_pipeline("export")
    exp = export.build_input({"format": "glb", "include_static": True, "scene": SCENE}, "j5", b"{}")
    assert isinstance(exp, ExportInput) and exp.motion == b"{}" and exp.request.include_static
    assert exp.request.scene is not None and exp.request.scene.objects[1].id == "cup"
    with pytest.raises(FavorError) as bad:
        export.build_input({"format": "obj"}, "j6", b"{}")
    assert bad.value.type == "invalid-request" and bad.value.errors[0].loc == "format"
    with pytest.raises(FavorError) as gone:
        export.build_input({"format": "bvh"}, "j7", None)
    assert gone.value.type == "job-expired"


def test_capture_options_errors_name_the_field() -> None:
    with pytest.raises(FavorError) as e:
        options_from_obj({"fps": 0, "up": "x"})
    locs = {err.loc for err in e.value.errors}
    assert locs == {"options.fps", "options.up"} and e.value.status == 422
    with pytest.raises(FavorError) as e:
        options_from_obj({"colour": "red"})
    assert e.value.errors[0].loc == "options.colour" and "unknown field" in e.value.errors[0].msg
    with pytest.raises(FavorError) as e:
        options_from_obj([1, 2])
    assert e.value.errors[0].loc == "options"
    with pytest.raises(FavorError) as e:
        capture_request_from_obj({**capture_request(b"x"), "filename": "../etc/passwd"})
    assert e.value.errors[0].loc == "filename"


def c3d_header(first: int, last: int, order: str = "<") -> bytes:
    head = bytearray(512)
    head[0], head[1] = 2, 0x50
    struct.pack_into(order + "HH", head, 6, first, last)
    return bytes(head)


def test_c3d_header_frames_and_the_frame_limit() -> None:
    assert c3d_header_frames(c3d_header(1, 1000)) == 1000
    assert c3d_header_frames(c3d_header(1, 1000, ">")) == 1000
    assert c3d_header_frames(b"not a c3d file" * 100) is None
    assert c3d_header_frames(c3d_header(1, 10)[:100]) is None
    data = c3d_header(1, 5000) + b"\0" * 512
    inp = CaptureInput(CaptureRequest(**capture_request(data)), data, max_frames=4000)
    with pytest.raises(FavorError) as e:
        check_frames(inp)
    assert e.value.type == "capture-too-long" and e.value.extra == {"frames": 5000, "max_frames": 4000}
    inp.max_frames = 5000
    check_frames(inp)  # at the limit: accepted
    inp.max_frames = None
    check_frames(inp)


def test_stage_output_puts_the_motion_first_and_the_sequence_as_its_npz_bytes() -> None:
    n = 4
    record = SequenceRecord(
        name="walk",
        poses=np.full((n, 165), 0.25, np.float32),
        trans=np.arange(n * 3, dtype=np.float32).reshape(n, 3),
        betas=np.zeros(10, np.float32),
        fps=30.0,
        source="capture",
    )
    report = IngestReport(
        sequence="walk",
        frames=n,
        fps=30.0,
        preset="vicon-plug-in-gait",
        markers_used=["LASI"],
        missing_fraction=0.1,
        marker_rms_mm=4.0,
        marker_max_mm=9.0,
        events=[],
        objects=[],
        warnings=[],
    )
    motion = {"schema": "favor.motion/v1", "fps": 30, "num_frames": n}
    out = stage_output(IngestResult(report, record, motion))
    assert list(out) == ["motion", "report", "sequence"]
    assert out["report"]["schema"] == "favor.ingest-report/v1" and out["report"]["frames"] == n
    seq = out["sequence"]
    npz = base64.b64decode(seq["data"])
    assert seq["bytes"] == len(npz) and seq["media_type"] == "application/octet-stream"
    with np.load(io.BytesIO(npz), allow_pickle=False) as z:
        assert z["poses"].shape == (n, 165) and float(z["mocap_framerate"]) == 30.0
        np.testing.assert_allclose(z["trans"], record.trans)
    assert "motion" not in stage_output(IngestResult(report, record, None))


def test_stage_output_sequence_reads_back_with_the_dataset_reader(tmp_path: object) -> None:
    from pathlib import Path

    n = 3
    record = SequenceRecord(
        name="s", poses=np.zeros((n, 165)), trans=np.zeros((n, 3)), betas=np.ones(10), fps=120.0, source="capture"
    )
    report = IngestReport(
        sequence="s",
        frames=n,
        fps=120.0,
        preset=None,
        markers_used=[],
        missing_fraction=0,
        marker_rms_mm=None,
        marker_max_mm=None,
        events=[],
        objects=[],
        warnings=[],
    )
    path = Path(str(tmp_path)) / "s.npz"
    path.write_bytes(base64.b64decode(stage_output(IngestResult(report, record, None))["sequence"]["data"]))
    back = read_sequence(path)
    assert back.fps == 120.0 and back.num_frames == n and back.source == "capture"
    np.testing.assert_allclose(back.betas, 1.0)


def test_c3d_header_frames_reads_a_file_written_by_ezc3d(tmp_path: object) -> None:
    from pathlib import Path

    ezc3d = pytest.importorskip("ezc3d")
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = ["LASI", "RASI", "C7"]
    points = np.ones((4, 3, 321))
    points[:3] = np.random.default_rng(0).uniform(0, 1000, (3, 3, 321))
    c["data"]["points"] = points
    path = Path(str(tmp_path)) / "t.c3d"
    c.write(str(path))
    assert c3d_header_frames(path.read_bytes()) == 321


@pytest.mark.parametrize("spec", ["/etc/passwd", "lab.json", "no-such-preset"])
def test_the_ingest_stage_never_takes_a_marker_map_path(spec: str) -> None:
    pytest.importorskip("favor.capture.markers")
    from favor.capture.stage import check_markers

    data = b"x"
    inp = CaptureInput(CaptureRequest(**capture_request(data, markers=spec)), data)
    with pytest.raises(FavorError) as e:
        check_markers(inp)
    assert e.value.type == "unknown-marker-set" and e.value.status == 422
    assert "vicon-plug-in-gait" in e.value.extra["presets"]
    for ok in ("auto", "AUTO", "Vicon-Plug-In-Gait", {"schema": "favor.marker-map/v1"}):
        check_markers(CaptureInput(CaptureRequest(**capture_request(data, markers=ok)), data))


def test_stage_imports_run_with_the_gc_paused_then_frozen_and_restore_its_state() -> None:
    """The cold-start measure (docs/motion.md "Cold start"): no collection during the stage imports,
    their objects frozen afterwards, the collector's on/off state as it was."""
    import gc

    was = gc.isenabled()
    try:
        for start in (True, False):
            gc.enable() if start else gc.disable()
            before = gc.get_freeze_count()
            with pipeline._imports_outside_gc():
                assert not gc.isenabled()
                kept = [object() for _ in range(3)], {"a": [1]}  # tracked objects made during the imports
            assert gc.isenabled() is start
            assert gc.get_freeze_count() >= before + 1
            del kept
        with pytest.raises(RuntimeError), pipeline._imports_outside_gc():  # a failing import restores it too
            raise RuntimeError("boom")
        assert gc.isenabled() is False
    finally:
        gc.unfreeze()
        gc.enable() if was else gc.disable()


def test_the_cli_freezes_the_gc_at_exit_once(monkeypatch: pytest.MonkeyPatch) -> None:
    import atexit
    import gc

    from favor import cli

    calls: list[object] = []
    monkeypatch.setattr(atexit, "register", calls.append)
    monkeypatch.setattr(cli, "_exit_registered", False)
    cli._quick_exit()
    cli._quick_exit()
    assert calls == [gc.freeze]
