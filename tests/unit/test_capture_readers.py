"""Capture readers: C3D through ezc3d, AMASS-style .npz, favor.motion/v1; bad input is a FavorError."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from favor.body import BodyParams, get_body_model
from favor.capture.c3d import write_c3d
from favor.capture.readers import BodyCapture, CaptureLimits, read_capture
from favor.capture.types import MarkerCapture
from favor.errors import FavorError

pytestmark = pytest.mark.unit

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "c3d"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real captures not found at {DATA} (../shared/data)")


def _positions(frames: int = 60, markers: int = 5, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-1.0, 1.0, (frames, markers, 3)) + np.array([0.0, 0.0, 1.0])
    pos[10:25, 1] = np.nan  # a run of missing samples
    return pos


@pytest.fixture()
def small_c3d(tmp_path: Path) -> tuple[Path, np.ndarray]:
    pos = _positions()
    path = tmp_path / "small.c3d"
    write_c3d(path, ["Subj:LASI", "Subj:RASI", "C7", "T10", "box:a"], pos, 120.0)
    return path, pos


def test_round_trip_keeps_positions_labels_prefixes_and_rate(small_c3d: tuple[Path, np.ndarray]) -> None:
    path, pos = small_c3d
    cap = read_capture(path)
    assert isinstance(cap, MarkerCapture)
    assert cap.labels == ("LASI", "RASI", "C7", "T10", "a")
    assert cap.prefixes == ("Subj", "Subj", "", "", "box")
    assert cap.rate_hz == 120.0 and cap.up_axis == "z" and cap.source == "c3d"
    np.testing.assert_array_equal(np.isnan(cap.positions), np.isnan(pos))
    np.testing.assert_allclose(cap.positions, pos, atol=1e-6)  # float32 millimetres in the file
    same = read_capture(path.read_bytes(), "upload.c3d")
    assert isinstance(same, MarkerCapture)
    np.testing.assert_array_equal(same.positions, cap.positions)


@pytest.mark.parametrize("units", ["mm", "cm", "m"])
def test_units_are_read_from_the_file(tmp_path: Path, units: str) -> None:
    pos = _positions()
    write_c3d(tmp_path / "u.c3d", ["A", "B", "C", "D", "E"], pos, 100.0, units=units)
    cap = read_capture(tmp_path / "u.c3d")
    assert isinstance(cap, MarkerCapture)
    np.testing.assert_allclose(cap.positions, pos, atol=1e-6)


def test_y_up_files_are_turned_to_z_up_unless_told(tmp_path: Path) -> None:
    pos = _positions()
    write_c3d(tmp_path / "y.c3d", ["A", "B", "C", "D", "E"], pos, 100.0, up="y")
    cap = read_capture(tmp_path / "y.c3d")
    assert isinstance(cap, MarkerCapture) and cap.up_axis == "y"
    np.testing.assert_allclose(cap.positions, pos, atol=1e-6)
    raw = read_capture(tmp_path / "y.c3d", up="z")  # the caller overrides the file
    assert isinstance(raw, MarkerCapture)
    np.testing.assert_allclose(raw.positions[..., 1], pos[..., 2], atol=1e-6)


def test_a_silent_file_gets_its_up_axis_from_the_markers_spread(tmp_path: Path) -> None:
    import ezc3d

    rng = np.random.default_rng(5)
    body = rng.uniform([-0.2, -0.15, 0.0], [0.2, 0.15, 1.7], (30, 12, 3))  # 1.7 m tall, z up
    body[3:9, 4] = np.nan
    body[10] = np.nan  # a frame with nothing seen
    for up in ("y", "z"):
        write_c3d(tmp_path / f"{up}.c3d", [f"M{i}" for i in range(12)], body, 100.0, up=up)
        c3d = ezc3d.c3d(str(tmp_path / f"{up}.c3d"))
        del c3d["parameters"]["POINT"]["Y_SCREEN"]
        c3d.write(str(tmp_path / f"{up}.c3d"))
        cap = read_capture(tmp_path / f"{up}.c3d")
        assert isinstance(cap, MarkerCapture) and cap.up_axis == up and "Y_SCREEN" in cap.warnings[0]
        np.testing.assert_allclose(cap.positions, body, atol=1e-6)


def test_zero_points_and_negative_residuals_are_missing(tmp_path: Path) -> None:
    import ezc3d

    pos = _positions()
    write_c3d(tmp_path / "z.c3d", ["A", "B", "C", "D", "E"], pos, 100.0)
    c3d = ezc3d.c3d(str(tmp_path / "z.c3d"))
    points = c3d["data"]["points"]
    points[:3, 2, 5:8] = 0.0  # exact zeros: a system's "not seen"
    c3d["data"]["points"] = points
    residuals = c3d["data"]["meta_points"]["residuals"]
    residuals[0, 3, 40:44] = -1.0
    c3d["data"]["meta_points"]["residuals"] = residuals
    c3d.write(str(tmp_path / "z.c3d"))
    cap = read_capture(tmp_path / "z.c3d")
    assert isinstance(cap, MarkerCapture)
    assert np.isnan(cap.positions[5:8, 2]).all() and np.isnan(cap.positions[40:44, 3]).all()
    assert cap.visible[:, 0].all() and cap.visible.sum() == pos.shape[0] * 5 - 15 - 3 - 4


def test_more_than_255_labels(tmp_path: Path) -> None:
    pos = np.random.default_rng(1).normal(size=(4, 300, 3))
    write_c3d(tmp_path / "many.c3d", [f"M{i}" for i in range(300)], pos, 100.0)
    cap = read_capture(tmp_path / "many.c3d")
    assert isinstance(cap, MarkerCapture)
    assert cap.labels[299] == "M299" and cap.num_markers == 300


def test_hostile_bytes_are_errors_never_crashes(small_c3d: tuple[Path, np.ndarray]) -> None:
    data = small_c3d[0].read_bytes()
    types = set()
    # the data end 320 bytes before the file does (padding to a 512-byte block)
    for cut in (0, 3, 100, 511, 512, 1024, 1500, len(data) // 2, len(data) - 400):
        with pytest.raises(FavorError) as err:
            read_capture(data[:cut], "cut.c3d")
        types.add(err.value.type)
    assert types <= {"invalid-capture", "truncated-capture", "empty-capture"} and "truncated-capture" in types
    rng = np.random.default_rng(0)
    for _ in range(6):  # flipped bytes in the header and parameters: an error or a readable file
        corrupt = bytearray(data)
        for i in rng.integers(0, 1536, 12):
            corrupt[i] = int(rng.integers(0, 256))
        try:
            read_capture(bytes(corrupt), "flip.c3d", limits=CaptureLimits(parse_timeout_s=2.0))
        except FavorError as e:
            assert e.status == 422 and e.type in {
                "invalid-capture",
                "truncated-capture",
                "empty-capture",
                "unlabelled-capture",
                "capture-too-large",
                "unknown-capture-format",
            }


def _read_in_pool_worker(path: str) -> tuple[int, str]:
    try:
        cap = read_capture(path)
        return cap.num_frames, "ok"
    except FavorError as e:
        return 0, e.type


def test_a_pool_worker_reads_through_a_subprocess(small_c3d: tuple[Path, np.ndarray], tmp_path: Path) -> None:
    import multiprocessing

    cut = tmp_path / "cut.c3d"
    cut.write_bytes(small_c3d[0].read_bytes()[:3000])
    with multiprocessing.get_context("fork").Pool(1) as pool:  # pool workers are daemonic: no forked children
        assert pool.map(_read_in_pool_worker, [str(small_c3d[0]), str(cut)]) == [(60, "ok"), (0, "truncated-capture")]
    from favor.capture.c3d import _parse, _parse_in_subprocess

    direct, isolated = _parse(str(small_c3d[0])), _parse_in_subprocess(str(small_c3d[0]), 5.0)
    assert direct["labels"] == isolated["labels"] and np.array_equal(
        direct["points"], isolated["points"], equal_nan=True
    )
    (tmp_path / "junk.c3d").write_bytes(b"\x02\x50" + b"\xff" * 2000)
    with pytest.raises(FavorError) as err:
        _parse_in_subprocess(str(tmp_path / "junk.c3d"), 5.0)
    assert err.value.type == "invalid-capture"


@pytest.mark.parametrize(
    ("data", "name", "kind"),
    [
        (b"hello, I am not a capture", "notes.txt", "unknown-capture-format"),
        (b"\x00\x01" * 600, "fake.c3d", "invalid-capture"),
        (b"", "empty.c3d", "empty-capture"),
        (b'{"schema": "favor.scene/v1"}', "scene.json", "unknown-capture-format"),
        (b"PK\x03\x04garbage", "x.npz", "invalid-capture"),
    ],
)
def test_bad_input_types(data: bytes, name: str, kind: str) -> None:
    with pytest.raises(FavorError) as err:
        read_capture(data, name)
    assert err.value.type == kind and err.value.status == 422


def test_zero_frames_no_labels_and_limits(tmp_path: Path) -> None:
    write_c3d(tmp_path / "empty.c3d", ["A", "B"], np.zeros((0, 2, 3)), 100.0)
    with pytest.raises(FavorError) as err:
        read_capture(tmp_path / "empty.c3d")
    assert err.value.type == "empty-capture"
    write_c3d(tmp_path / "nolabels.c3d", ["", ""], _positions(markers=2), 100.0)
    with pytest.raises(FavorError) as err:
        read_capture(tmp_path / "nolabels.c3d")
    assert err.value.type == "unlabelled-capture"
    write_c3d(tmp_path / "ok.c3d", ["A", "B"], _positions(markers=2), 100.0)
    for limits in (CaptureLimits(max_bytes=1000), CaptureLimits(max_frames=59), CaptureLimits(max_markers=1)):
        with pytest.raises(FavorError) as err:
            read_capture(tmp_path / "ok.c3d", limits=limits)
        assert err.value.type == "capture-too-large" and err.value.status == 422


def _npz(poses: np.ndarray, **extra: object) -> bytes:
    buf = io.BytesIO()
    frames = poses.shape[0]
    fields = {"poses": poses, "trans": np.tile([0.1, 0.2, 0.9], (frames, 1)), "betas": np.arange(16) * 0.1,
              "mocap_framerate": np.array(120.0), **extra}  # fmt: skip
    np.savez(buf, **fields)  # type: ignore[arg-type]
    return buf.getvalue()


def test_amass_npz_smplx_and_smplh() -> None:
    rng = np.random.default_rng(2)
    poses = rng.normal(scale=0.2, size=(7, 165))
    cap = read_capture(_npz(poses, gender=np.array("female")), "seq.npz")
    assert isinstance(cap, BodyCapture) and cap.num_frames == 7 and cap.rate_hz == 120.0 and cap.gender == "female"
    np.testing.assert_allclose(cap.params.full_pose().reshape(7, 165).numpy(), poses, atol=1e-6)
    np.testing.assert_allclose(cap.betas, np.arange(10) * 0.1)
    smplh = rng.normal(scale=0.2, size=(7, 156))
    cap_h = read_capture(_npz(smplh), "seq.npz")
    assert isinstance(cap_h, BodyCapture)
    full = cap_h.params.full_pose().numpy()
    np.testing.assert_allclose(full[:, 25:].reshape(7, 90), smplh[:, 66:], atol=1e-6)  # hands
    assert np.all(full[:, 22:25] == 0) and any("SMPL-H" in w for w in cap_h.warnings)
    with pytest.raises(FavorError) as err:
        read_capture(_npz(rng.normal(size=(7, 100))), "bad.npz")
    assert err.value.type == "invalid-capture"
    buf = io.BytesIO()
    np.savez(buf, poses=poses)
    with pytest.raises(FavorError) as err:
        read_capture(buf.getvalue(), "bad.npz")
    assert "mocap_framerate" in err.value.detail


def test_npz_bombs_and_pickles_are_refused() -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, poses=np.zeros((40_000, 165)), trans=np.zeros((40_000, 3)), mocap_framerate=30.0)
    assert len(buf.getvalue()) < 200_000  # small on the wire, 53 MB unpacked
    with pytest.raises(FavorError) as err:
        read_capture(buf.getvalue(), "bomb.npz", limits=CaptureLimits(max_frames=10_000))
    assert err.value.type == "capture-too-large"
    buf = io.BytesIO()
    np.savez(buf, poses=np.array([{"a": 1}], dtype=object), trans=np.zeros((1, 3)), mocap_framerate=30.0)
    with pytest.raises(FavorError) as err:
        read_capture(buf.getvalue(), "pickle.npz")
    assert err.value.type == "invalid-capture"
    gendered = _npz(np.zeros((2, 165)), gender=np.array(b"male"))
    cap = read_capture(gendered, "g.npz")
    assert isinstance(cap, BodyCapture) and cap.gender == "male"


def test_y_up_npz_is_turned_exactly() -> None:
    body = get_body_model("mannequin")
    poses = np.random.default_rng(3).normal(scale=0.3, size=(3, 165))
    cap_y = read_capture(_npz(poses), "y.npz", up="y", body=body)
    cap_z = read_capture(_npz(poses), "z.npz", up="z")
    assert isinstance(cap_y, BodyCapture) and isinstance(cap_z, BodyCapture)
    joints_y = body(cap_y.params).joints.numpy()  # with the file's betas (0.0 .. 0.9)
    joints_z = body(cap_z.params).joints.numpy()  # the file's own (y-up) frame, untouched
    turned = np.stack([joints_z[..., 0], -joints_z[..., 2], joints_z[..., 1]], axis=-1)
    np.testing.assert_allclose(joints_y, turned, atol=1e-5)


def test_motion_json_reads_as_body_parameters() -> None:
    params = BodyParams.zeros(4)
    params.transl[:, 2] = 0.9
    doc = {"schema": "favor.motion/v1", "fps": 30, "num_frames": 4, "frames": params.to_frames(),
           "body": {"model": "mannequin", "betas": [0.5] + [0.0] * 9}}  # fmt: skip
    cap = read_capture(json.dumps(doc).encode(), "m.json")
    assert isinstance(cap, BodyCapture) and cap.source == "motion" and cap.rate_hz == 30.0
    assert cap.num_frames == 4 and cap.betas[0] == 0.5
    torch.testing.assert_close(cap.params.transl, params.transl)
    doc["num_frames"] = 5
    with pytest.raises(FavorError) as err:
        read_capture(json.dumps(doc).encode(), "m.json")
    assert err.value.type == "invalid-capture"


@needs_data
@pytest.mark.parametrize(
    ("name", "frames", "markers", "rate", "prefixes"),
    [
        ("ezc3d-Qualisys.c3d", 340, 55, 200.0, {""}),
        ("ezc3d-Vicon.c3d", 580, 51, 100.0, {"Daphnee", "boite"}),
        ("pyc3d-my-motion.c3d", 450, 26, 50.0, {""}),
    ],
)
def test_real_recordings(name: str, frames: int, markers: int, rate: float, prefixes: set[str]) -> None:
    cap = read_capture(DATA / name)
    assert isinstance(cap, MarkerCapture)
    assert cap.positions.shape == (frames, markers, 3) and cap.rate_hz == rate and set(cap.prefixes) == prefixes
    heights = np.nanmedian(cap.positions[..., 2])
    assert 0.0 < heights < 2.0  # metres, z up
    assert 0.0 < 1 - cap.visible.mean() < 0.05 or cap.visible.all()
