"""KNET's data: the feature round trip, the training frame's consistency with serving, reading, gating, splits."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from favor.body import get_body_model
from favor.datagen.keyframes import PARTS_DIR
from favor.datagen.sample import sample_name
from favor.dataset.index import split_of
from favor.dataset.keyframes import passes_gates, write_shard
from favor.errors import FavorError
from favor.knet import data as D
from favor.knet import features as F
from favor.knet.train import StandingFrameBody, signed_distance
from tests.unit.knet_rows import synthetic_table


@pytest.fixture(scope="module")
def table():
    return synthetic_table(samples=4, seed=3, failing=1)


@pytest.fixture(scope="module")
def arrays(table, tmp_path_factory):
    return D.build_arrays(table, cache=tmp_path_factory.mktemp("cache") / "features.npz")


def test_decode_of_pose_target_reproduces_the_keyframe(table) -> None:
    model = get_body_model()
    for i, problem in enumerate(F.problems_from_table(table)):
        params = F.params_from_table(table, i)
        pose = F.pose_target(model, problem, params)
        back = F.decode(model, problem, pose[None])
        err = (model(back).vertices - model(params).vertices).abs().max().item()
        assert err < 1e-4, (i, problem.hand, err)


def test_training_frame_body_matches_serving_decode(table, arrays) -> None:
    """The vertices the losses see (S frame, from the 6D pose) are decode()'s world vertices seen from S."""
    model = get_body_model()
    ids = np.arange(0, model.num_vertices, 97)
    frame = StandingFrameBody(model, ids)
    rows = np.flatnonzero(passes_gates(table))
    for j, i in enumerate(rows):
        problem = F.problems_from_table(table, np.asarray([i]))[0]
        rh, _, _ = F.right_handed(problem)
        world = model(F.decode(model, rh, arrays.poses[j][None])).vertices[0, ids].double().numpy()
        R_S = F.frame_rotation(rh.spot.yaw)
        in_s = (world - np.array([rh.spot.x, rh.spot.y, 0.0])) @ R_S
        ours = frame.vertices(torch.as_tensor(arrays.poses[j][None]), torch.as_tensor(arrays.betas[j][None]))
        assert np.abs(ours[0].double().numpy() - in_s).max() < 1e-4


def test_object_samples_are_on_the_object_in_s(table, arrays) -> None:
    rows = np.flatnonzero(passes_gates(table))
    for j, i in enumerate(rows):
        problem = F.problems_from_table(table, np.asarray([i]))[0]
        cond = F.condition(problem)
        centre = cond[F.CONDITION_SLICES["centre"]]
        pts = arrays.points[j]
        assert np.abs((pts.max(0) + pts.min(0)) / 2 - centre).max() < 0.01  # the box centre, in S
        assert np.allclose(np.linalg.norm(arrays.normals[j], axis=1), 1.0, atol=1e-4)
        # a point pushed out along its normal is outside (positive), pushed in is inside
        p, n = torch.as_tensor(pts[None]), torch.as_tensor(arrays.normals[j][None])
        sp = torch.as_tensor(arrays.spacing[j : j + 1])
        out = signed_distance(p[:, :50] + 0.004 * n[:, :50], p, n, sp)
        inside = signed_distance(p[:, :50] - 0.004 * n[:, :50], p, n, sp)
        # (near an edge of a small box a point pushed in can be nearer another face: most, not all)
        assert (out > 0.002).float().mean() > 0.9 and (inside < -0.002).float().mean() >= 0.8


def test_only_rows_within_the_gates_and_both_kinds(table, arrays) -> None:
    assert len(arrays) == len(table) - 1 == int(passes_gates(table).sum())
    assert set(arrays.kind.tolist()) == {0, 1} and set(arrays.hand.tolist()) == {0, 1}
    assert arrays.conditions.shape == (len(arrays), F.CONDITION_DIM) and arrays.poses.shape == (len(arrays), F.POSE_DIM)


def test_split_is_by_sample_and_deterministic(table, arrays, tmp_path) -> None:
    for s, name in zip(arrays.sample, arrays.split, strict=True):
        assert name == split_of(sample_name(0, int(s)))
    again = D.build_arrays(table, cache=tmp_path / "other.npz")
    assert np.array_equal(again.split, arrays.split) and again.digest() == arrays.digest()
    names = [D.split_of_sample(0, i) for i in range(2000)]
    share = {k: names.count(k) / len(names) for k in ("train", "val", "test")}
    assert 0.76 < share["train"] < 0.84 and 0.07 < share["val"] < 0.13 and 0.07 < share["test"] < 0.13
    assert names == [D.split_of_sample(0, i) for i in range(2000)]


def test_the_cache_is_used_and_a_damaged_one_recomputed(table, monkeypatch, tmp_path) -> None:
    cache = tmp_path / "f.npz"
    first = D.build_arrays(table, cache=cache)

    def boom(*a: object) -> None:
        raise AssertionError("recomputed a cached row")

    with monkeypatch.context() as m:
        m.setattr(D, "row_features", boom)
        cached = D.build_arrays(table, cache=cache)
    assert cached.digest() == first.digest() and np.array_equal(cached.points, first.points)
    cache.write_bytes(b"garbage")
    assert D.build_arrays(table, cache=cache).digest() == first.digest()


def test_read_all_takes_shards_and_unpacked_parts(table, tmp_path) -> None:
    import json

    shard = table.select(table.sample < 2)
    write_shard(tmp_path / "keyframes-0000.npz", shard, np.asarray([0, 1]))
    (tmp_path / PARTS_DIR).mkdir()
    rest = table.select(table.sample >= 1)  # sample 1 is in the shard too: the shard wins
    lines = []
    for s in sorted(set(rest.sample.tolist())):
        part = rest.select(rest.sample == s)
        rows = [{c: (getattr(part, c)[k].tolist() if hasattr(getattr(part, c)[k], "tolist") else getattr(part, c)[k])
                 for c in part.row_columns()} for k in range(len(part))]  # fmt: skip
        lines.append(json.dumps({"index": s, "scene": "{}", "rows": rows}))
    (tmp_path / PARTS_DIR / "keyframes-0000.jsonl").write_text("\n".join(lines) + "\n{torn")
    got = D.read_all(tmp_path)
    assert sorted(got.sample.tolist()) == sorted(table.sample.tolist())
    with pytest.raises(FavorError):
        D.read_all(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FavorError):
        D.read_all(tmp_path / "empty")
