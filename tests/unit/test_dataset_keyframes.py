"""Keyframe shards (favor.dataset.keyframes) and the keyframe sample run (favor.datagen.keyframes).

The run's pack/resume logic is tested with a fake sampler behind ``KeyframeSampleConfig.sampler``; one
real sample runs the product's grounding and keyframe optimizer end to end.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from favor.datagen.keyframes import (
    FAILURES_FILE,
    PARTS_DIR,
    KeyframeResult,
    KeyframeSampleConfig,
    generate_keyframes,
    keyframe_sample,
)
from favor.dataset.keyframes import (
    GRASP,
    PLACE,
    SHARD_SIZE,
    KeyframeTable,
    passes_gates,
    read_keyframes,
    read_shard,
    shard_files,
    write_shard,
)
from favor.errors import FavorError

_SCENE = json.dumps({"schema": "favor.scene/v1", "objects": []})
_OBJECT = json.dumps({"id": "mug", "shape": {"type": "box", "size": [0.08, 0.08, 0.1]}, "position": [0.5, 0, 0.8]})


def _row(index: int, kind: int, hand_object_mm: float = 1.0) -> dict:
    rng = np.random.default_rng([index, kind])
    return {
        "sample": index, "step": 0, "kind": kind, "hand": index % 2, "spot": [0.1 * index, -1.0, 0.5],
        "betas": rng.normal(size=10).tolist(), "global_orient": rng.normal(size=3).tolist(),
        "transl": [0.1 * index, -1.0, 0.02], "body_pose": rng.normal(size=(21, 3)).tolist(),
        "left_hand_pose": rng.normal(size=(15, 3)).tolist(), "right_hand_pose": rng.normal(size=(15, 3)).tolist(),
        "object_pose": np.eye(4).tolist(), "support_height": 0.75, "grasp_type": "side", "object": _OBJECT,
        "hand_object_mm": hand_object_mm, "siv_cm3": 0.1 if kind == GRASP else math.nan,
        "static_penetration_mm": 0.0, "seconds": 1.0, "iterations": 100, "scene_index": 0,
    }  # fmt: skip


def _fake(seed: int, index: int, config: KeyframeSampleConfig) -> KeyframeResult:
    if index % 7 == 3:
        return KeyframeResult(index, ok=False, problem="unreachable", detail="fake")
    far = 9.0 if index % 5 == 4 else 1.0
    return KeyframeResult(index, ok=True, rows=[_row(index, GRASP, far), _row(index, PLACE)], scene=_SCENE)


def test_shard_round_trip_keeps_positions_precise_and_poses_compact(tmp_path):
    table = KeyframeTable.from_rows([_row(1, GRASP), _row(1, PLACE), _row(2, GRASP)], [_SCENE], seed=3)
    path = write_shard(tmp_path / "keyframes-0000.npz", table, np.array([1, 2]))
    back, samples = read_shard(path)
    assert samples.tolist() == [1, 2] and back.seed == 3 and len(back) == 3
    np.testing.assert_array_equal(back.transl, table.transl)  # float32 columns exact
    np.testing.assert_allclose(back.body_pose, table.body_pose, atol=5e-3)  # float16 storage
    assert not np.array_equal(back.body_pose, table.body_pose)
    assert back.object[0] == _OBJECT and back.grasp_type.tolist() == ["side"] * 3
    assert np.isnan(back.siv_cm3[1]) and passes_gates(back).tolist() == [True, True, True]


def test_bad_tables_and_files_are_invalid_keyframes(tmp_path):
    rows = [_row(1, GRASP)]
    rows[0]["kind"] = 5
    with pytest.raises(FavorError, match="kind and hand"):
        KeyframeTable.from_rows(rows, [_SCENE])
    bad = _row(1, GRASP)
    bad["transl"] = [math.inf, 0, 0]
    with pytest.raises(FavorError, match="non-finite"):
        KeyframeTable.from_rows([bad], [_SCENE])
    (tmp_path / "keyframes-0000.npz").write_bytes(b"not a zip")
    with pytest.raises(FavorError) as e:
        read_keyframes(tmp_path)
    assert e.value.type == "invalid-keyframes"
    with pytest.raises(FavorError, match="no keyframes"):
        read_keyframes(tmp_path / "empty")


def test_run_packs_shards_logs_failures_and_resumes(tmp_path):
    config = KeyframeSampleConfig(sampler=_fake)
    first = generate_keyframes(tmp_path, 12, seed=4, config=config, progress=False)
    failed = [i for i in range(12) if i % 7 == 3]
    assert first.generated == 12 - len(failed) and first.failed == len(failed)
    assert first.keyframes == 2 * first.generated
    assert first.passed == first.keyframes - sum(1 for i in range(12) if i % 5 == 4 and i % 7 != 3)
    assert [p.name for p in shard_files(tmp_path)] == ["keyframes-0000.npz"]
    assert not list((tmp_path / PARTS_DIR).iterdir())  # packed at the end of the run
    table = read_keyframes(tmp_path)
    assert sorted(set(table.sample.tolist())) == [i for i in range(12) if i not in failed]
    logged = [json.loads(line)["index"] for line in (tmp_path / FAILURES_FILE).read_text().splitlines()]
    assert logged == failed
    assert len(read_keyframes(tmp_path, passed_only=True)) == first.passed

    # a larger count continues: nothing redone, the shard extended in place
    second = generate_keyframes(tmp_path, 20, seed=4, config=config, progress=False)
    assert second.existing == first.generated and second.skipped_failed == len(failed)
    assert second.generated + second.failed == 8
    assert len(set(read_keyframes(tmp_path).sample.tolist())) == first.generated + second.generated

    # another seed in the same folder is refused
    with pytest.raises(FavorError, match="another seed"):
        generate_keyframes(tmp_path, 5, seed=5, config=config, progress=False)


def test_a_killed_run_keeps_its_finished_samples(tmp_path):
    """Samples appended to the part file before a crash are packed by the next run, not made again."""
    config = KeyframeSampleConfig(sampler=_fake)
    parts = tmp_path / PARTS_DIR
    parts.mkdir(parents=True)
    done = _fake(4, 0, config)
    line = json.dumps({"index": 0, "scene": done.scene, "rows": done.rows})
    (parts / "keyframes-0000.jsonl").write_text(line + "\n" + line[:40])  # a torn last line from the kill
    made: list[int] = []

    def counting(seed: int, index: int, cfg: KeyframeSampleConfig) -> KeyframeResult:
        made.append(index)
        return _fake(seed, index, cfg)

    summary = generate_keyframes(tmp_path, 3, seed=4, config=KeyframeSampleConfig(sampler=counting), progress=False)
    assert made == [1, 2] and summary.existing == 1
    assert sorted(set(read_keyframes(tmp_path).sample.tolist())) == [0, 1, 2]


def test_shards_split_at_the_shard_size(tmp_path):
    config = KeyframeSampleConfig(sampler=lambda s, i, c: _fake(s, i if i % 7 != 3 else i + 1, c))
    n = SHARD_SIZE + 3
    generate_keyframes(tmp_path, n, seed=0, config=config, progress=False)
    names = [p.name for p in shard_files(tmp_path)]
    assert names == ["keyframes-0000.npz", "keyframes-0001.npz"]
    assert read_shard(tmp_path / names[1])[1].min() >= SHARD_SIZE


def test_invalid_run_arguments(tmp_path):
    for kwargs in ({"count": 0}, {"count": 2, "jobs": 0}, {"count": 2, "seed": -1}):
        with pytest.raises(FavorError) as e:
            generate_keyframes(tmp_path, progress=False, **kwargs)
        assert e.value.type == "invalid-request"


@pytest.mark.timeout(300)
def test_one_real_sample_has_a_grasp_and_a_place_within_the_gates():
    res = keyframe_sample(0, 2)
    assert res.ok, (res.problem, res.detail)
    table = KeyframeTable.from_rows(res.rows, [res.scene])
    assert table.kind.tolist() == [GRASP, PLACE]
    assert passes_gates(table).all()
    assert table.iterations.min() > 0 and (table.seconds > 0).all()
    # the place row holds the object where the grounding put it: not where it started
    assert np.linalg.norm(table.object_pose[0][:3, 3] - table.object_pose[1][:3, 3]) > 0.02


def test_sigterm_packs_what_was_finished(tmp_path):
    """``kill`` (SIGTERM) stops a run like Ctrl-C: the finished samples are packed into their shard."""
    import os
    import signal

    def killed_at_two(seed: int, index: int, cfg: KeyframeSampleConfig) -> KeyframeResult:
        if index == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return _fake(seed, index, cfg)

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        generate_keyframes(tmp_path, 6, seed=1, config=KeyframeSampleConfig(sampler=killed_at_two), progress=False)
    assert signal.getsignal(signal.SIGTERM) is before  # the run's handler is gone again
    assert sorted(set(read_keyframes(tmp_path).sample.tolist())) == [0, 1]
    assert not list((tmp_path / PARTS_DIR).iterdir())


def test_rows_are_named_and_a_shard_without_names_gets_the_generators(tmp_path):
    from favor.dataset.index import sample_name

    named = _row(2, GRASP) | {"name": "ezc3d-Vicon"}
    table = KeyframeTable.from_rows([_row(1, GRASP), named], [_SCENE], seed=3)
    assert table.name.tolist() == [sample_name(3, 1), "ezc3d-Vicon"]  # a row without a name is sample 1 of seed 3
    path = write_shard(tmp_path / "keyframes-0000.npz", table, np.array([1, 2]))
    assert read_shard(path)[0].name.tolist() == [sample_name(3, 1), "ezc3d-Vicon"]
    # a shard written before the column existed
    with np.load(path, allow_pickle=False) as z:
        old = {k: z[k] for k in z.files if k != "name"}
    np.savez_compressed(tmp_path / "keyframes-0001.npz", **old)
    assert read_shard(tmp_path / "keyframes-0001.npz")[0].name.tolist() == [sample_name(3, 1), sample_name(3, 2)]
