"""The dataset sequence file (docs/contracts.md#dataset-sequence): round trip, validation, atomic writes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from favor.dataset.sequence import SequenceRecord, read_sequence, write_sequence
from favor.errors import FavorError

pytestmark = pytest.mark.unit


def _record(frames: int = 12) -> SequenceRecord:
    rng = np.random.default_rng(0)
    poses = rng.normal(0, 0.3, (frames, 165)).astype(np.float32)
    trans = rng.normal(0, 1, (frames, 3)).astype(np.float32)
    obj = np.tile(np.eye(4), (frames, 1, 1))
    obj[:, :3, 3] = trans + 0.5
    return SequenceRecord(
        name="seq-1",
        poses=poses,
        trans=trans,
        betas=np.arange(10, dtype=np.float32) / 10,
        fps=30.0,
        object_id="mug",
        object_poses=obj,
        grasp_frame=3,
        release_frame=9,
        scene=json.dumps({"schema": "favor.scene/v1"}),
        instruction="put the mug on the plate",
        events=[{"frame": 3, "type": "grasp", "object": "mug", "hand": "right"}],
    )


def test_round_trip_keeps_every_field(tmp_path):
    rec = _record()
    path = write_sequence(tmp_path / "seq-1.npz", rec)
    back = read_sequence(path)
    np.testing.assert_allclose(back.poses, rec.poses)
    np.testing.assert_allclose(back.object_poses, rec.object_poses, atol=1e-6)
    assert (back.grasp_frame, back.release_frame, back.object_id) == (3, 9, "mug")
    assert back.instruction == rec.instruction and back.events == rec.events
    assert back.fps == 30.0 and back.num_frames == 12 and back.duration_s == pytest.approx(0.4)


def test_float16_storage_is_compact_and_close(tmp_path):
    rec = _record(300)
    small = write_sequence(tmp_path / "a.npz", rec, dtype=np.float16)
    big = write_sequence(tmp_path / "b.npz", rec, dtype=np.float64)
    assert small.stat().st_size < big.stat().st_size / 2
    np.testing.assert_allclose(read_sequence(small).poses, rec.poses, atol=2e-3)


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("poses", np.zeros((12, 156), np.float32), "poses must be"),
        ("trans", np.zeros((11, 3), np.float32), "trans must be"),
        ("grasp_frame", 12, "grasp_frame"),
        ("fps", float("nan"), "fps"),
    ],
)
def test_bad_records_are_refused(field, value, words):
    kwargs = _record().__dict__ | {field: value}
    with pytest.raises(FavorError, match=words) as e:
        SequenceRecord(**kwargs)
    assert e.value.type == "invalid-sequence"


def test_not_an_npz_is_a_problem(tmp_path):
    bad = tmp_path / "x.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(FavorError) as e:
        read_sequence(bad)
    assert e.value.type == "invalid-sequence"


def test_a_failed_write_leaves_nothing(tmp_path, monkeypatch):
    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(OSError):
        write_sequence(tmp_path / "s.npz", _record())
    assert list(tmp_path.iterdir()) == []
