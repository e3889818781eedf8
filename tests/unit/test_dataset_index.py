"""The dataset index: scan, validation (bad files skipped), 8:1:1 split by name, stability, stats, CLI."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from favor.cli import main
from favor.dataset.index import INDEX_FILE, build_index, load_index, split_of, write_index
from favor.dataset.sequence import SequenceRecord, write_sequence
from favor.dataset.stats import dataset_stats

pytestmark = pytest.mark.unit

SCENE = {"schema": "favor.scene/v1", "objects": [
    {"id": "table", "category": "table", "static": True, "shape": {"type": "box", "size": [1.4, 0.8, 0.75]},
     "position": [0, 0, 0]},
    {"id": "mug_0", "category": "mug", "shape": {"type": "asset", "name": "mug"}, "position": [0.1, 0, 0.75]},
    {"id": "plate_0", "category": "plate", "shape": {"type": "asset", "name": "plate"}, "position": [-0.3, 0, 0.75]},
]}  # fmt: skip


def _record(name: str, frames: int = 30, grounding: bool = True) -> SequenceRecord:
    steps = [{"object": "mug_0", "relation": "on", "reference": "plate_0", "region": None}]
    return SequenceRecord(
        name=name, poses=np.zeros((frames, 165)), trans=np.zeros((frames, 3)), betas=np.zeros(10), fps=30.0,
        object_id="mug_0", scene=json.dumps(SCENE), instruction="put the mug on the plate",
        grounding={"program": "", "steps": steps} if grounding else None,
    )  # fmt: skip


def test_split_is_8_1_1_deterministic_and_by_name():
    names = [f"seq-{i:05d}" for i in range(5000)]
    counts = Counter(split_of(n) for n in names)
    assert abs(counts["train"] / 5000 - 0.8) < 0.02
    assert abs(counts["val"] / 5000 - 0.1) < 0.015 and abs(counts["test"] / 5000 - 0.1) < 0.015
    assert [split_of(n) for n in names[:50]] == [split_of(n) for n in names[:50]]


def test_build_skips_bad_files_and_is_stable_when_a_sequence_is_added(tmp_path):
    for i in range(12):
        write_sequence(tmp_path / f"shard-{i % 2}" / f"s{i}.npz", _record(f"s{i}", frames=30 + i))
    (tmp_path / "shard-0" / "broken.npz").write_bytes(b"not an npz")
    (tmp_path / ".hidden.npz.tmp.npz").write_bytes(b"temp")
    index = build_index(tmp_path)
    assert len(index.sequences) == 12
    assert [s["path"] for s in index.skipped] == ["shard-0/broken.npz"]
    assert "invalid-sequence" in index.skipped[0]["problem"]
    write_index(tmp_path, index)
    before = {e["name"]: e["split"] for e in load_index(tmp_path)["sequences"]}
    write_sequence(tmp_path / "shard-1" / "s99.npz", _record("s99"))
    write_index(tmp_path, build_index(tmp_path))
    after = {e["name"]: e["split"] for e in load_index(tmp_path)["sequences"]}
    assert {k: after[k] for k in before} == before and "s99" in after
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    entry = next(e for e in load_index(tmp_path)["sequences"] if e["name"] == "s3")
    assert entry["path"] == "shard-1/s3.npz" and entry["frames"] == 33 and entry["duration_s"] == 1.1
    assert entry["objects"] == [{"id": "mug_0", "category": "mug"}]
    assert entry["relations"][0]["relation"] == "on"


def test_relations_from_the_instruction_when_no_grounding_is_stored(tmp_path):
    write_sequence(tmp_path / "a.npz", _record("a", grounding=False))
    (entry,) = build_index(tmp_path).sequences
    assert [(r.object, r.relation, r.reference) for r in entry.relations] == [("mug", "on", "plate")]


def test_stats_counts_durations_and_relations(tmp_path):
    for i in range(10):
        write_sequence(tmp_path / f"s{i}.npz", _record(f"s{i}", frames=60))
    write_index(tmp_path, build_index(tmp_path))
    stats = dataset_stats(load_index(tmp_path))
    assert stats["sequences"] == 10 and stats["total_duration_s"] == 20.0 and stats["mean_duration_s"] == 2.0
    assert sum(s["sequences"] for s in stats["splits"].values()) == 10
    assert (
        stats["relations"] == {"on": 10} and stats["objects"] == {"mug": 10} and stats["sources"] == {"synthetic": 10}
    )


def test_cli_build_and_stats(tmp_path, capsys):
    write_sequence(tmp_path / "a.npz", _record("a"))
    (tmp_path / "bad.npz").write_bytes(b"x")
    assert main(["dataset", "build", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sequences"] == 1 and len(out["skipped"]) == 1 and (tmp_path / INDEX_FILE).exists()
    assert main(["dataset", "stats", str(tmp_path)]) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 1


def test_cli_bad_folder_is_a_problem(tmp_path, capsys):
    assert main(["dataset", "build", str(tmp_path / "nope")]) == 2
    assert json.loads(capsys.readouterr().out)["type"].endswith("invalid-request")


def test_atomic_writes_leave_files_others_can_read(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The temp file of an atomic write is 0600 (mkstemp); the published file is 0644 like any other."""
    import os
    import stat

    from favor.dataset.index import write_json_atomic
    from favor.dataset.sequence import write_npz_atomic

    old = os.umask(0o022)
    try:
        for path in (
            write_json_atomic(tmp_path / "a.json", {"x": 1}),
            write_npz_atomic(tmp_path / "b.npz", {"x": np.zeros(2)}),
        ):
            assert stat.S_IMODE(path.stat().st_mode) == 0o644
    finally:
        os.umask(old)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.npz"]  # no temp file left behind
