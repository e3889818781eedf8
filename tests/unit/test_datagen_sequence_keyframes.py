"""Keyframe rows read off dataset sequences (favor.datagen.sequence_keyframes) and KNET's reading of several folders."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from favor.body import get_body_model
from favor.body.poses import standing_at
from favor.datagen.sequence_keyframes import fit_spot, keyframes_from_sequences, sequence_rows
from favor.dataset.index import split_of
from favor.dataset.keyframes import GRASP, PLACE, passes_gates, read_keyframes
from favor.dataset.sequence import read_sequence, write_sequence
from favor.errors import FavorError

pytestmark = pytest.mark.unit
ROOT = Path(__file__).resolve().parents[2]
SEQUENCES = sorted((ROOT / "data" / "synth-f16").rglob("synth-s0-*.npz"))


@pytest.fixture(scope="module")
def model():  # type: ignore[no-untyped-def]
    return get_body_model()


def test_the_spot_is_recovered_from_the_soles(model) -> None:  # type: ignore[no-untyped-def]
    betas = torch.linspace(-1.0, 1.0, 10)
    params = standing_at(model, betas, 0.3, -0.2, 2.5)
    fit = fit_spot(model, params, betas)
    assert (fit.x, fit.y, fit.yaw) == pytest.approx((0.3, -0.2, 2.5), abs=1e-4)
    assert fit.rms_mm < 0.05
    moved = replace(params, transl=params.transl + torch.tensor([[0.0, 0.0, 0.05]]))  # lifted: the plan fit is blind
    assert fit_spot(model, moved, betas).rms_mm < 0.05
    turned = standing_at(model, betas, 0.3, -0.2, 2.5 + np.pi)
    assert fit_spot(model, turned, betas).yaw == pytest.approx(2.5 - np.pi, abs=1e-4)  # wrapped to (-pi, pi]


@pytest.mark.skipif(not SEQUENCES, reason="data/synth-f16 holds no sequences")
def test_a_synthesized_sequence_gives_its_grasp_and_place_within_the_gates(model) -> None:  # type: ignore[no-untyped-def]
    record = read_sequence(SEQUENCES[0])
    rows, info = sequence_rows(model, record, sample=7)
    [pair] = [e for e in record.events if e["type"] == "grasp"]
    assert info["pairs"] == 1 and len(rows) == 2 and max(info["spot_rms_mm"]) < 1.0
    grasp, place = rows
    assert (grasp["kind"], place["kind"]) == (GRASP, PLACE)
    assert grasp["name"] == place["name"] == record.name and grasp["sample"] == 7
    assert grasp["hand"] == (0 if pair["hand"] == "right" else 1)
    g = record.grasp_frame
    np.testing.assert_allclose(grasp["body_pose"], record.poses[g, 3:66].reshape(21, 3), atol=1e-6)
    np.testing.assert_allclose(grasp["object_pose"], record.object_poses[g], atol=1e-6)
    np.testing.assert_allclose(place["object_pose"], record.object_poses[record.release_frame], atol=1e-6)
    assert grasp["grasp_type"] in ("side", "top", "pinch") and grasp["grasp_type"] == place["grasp_type"]
    assert grasp["hand_object_mm"] <= 5.0 and grasp["siv_cm3"] <= 2.0 and np.isnan(place["siv_cm3"])


@pytest.mark.skipif(len(SEQUENCES) < 2, reason="data/synth-f16 holds too few sequences")
def test_a_folder_becomes_named_shards_and_knet_reads_several_folders(model, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    data = tmp_path / "data"
    data.mkdir()
    for p in SEQUENCES[:2]:
        shutil.copy(p, data / p.name)
    bare = read_sequence(SEQUENCES[2 % len(SEQUENCES)])
    write_sequence(data / "bare.npz", replace(bare, name="bare", events=[], grasp_frame=-1, release_frame=-1))
    summary = keyframes_from_sequences(data, tmp_path / "kf")
    assert (summary.sequences, summary.with_rows, summary.keyframes) == (3, 2, 4)
    assert summary.skipped == [{"sequence": "bare.npz", "why": "no grasp and release of an object"}]
    assert (tmp_path / "kf" / "keyframes.json").is_file()
    table = read_keyframes(tmp_path / "kf")
    assert sorted(set(table.name.tolist())) == sorted(p.stem for p in SEQUENCES[:2])
    assert passes_gates(table).all()

    from favor.knet.data import build_arrays, read_many

    both = read_many([tmp_path / "kf", tmp_path / "kf"])
    assert len(both) == 2 * len(table)
    arrays = build_arrays(both.select(np.arange(2)))
    assert arrays.split.tolist() == [split_of(str(n)) for n in both.name[:2]]
    with pytest.raises(FavorError):
        read_many([])


def test_a_missing_folder_is_an_invalid_dataset(tmp_path: Path) -> None:
    with pytest.raises(FavorError, match="not a folder"):
        keyframes_from_sequences(tmp_path / "nowhere", tmp_path / "kf")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FavorError, match="no sequence"):
        keyframes_from_sequences(tmp_path / "empty", tmp_path / "kf")
