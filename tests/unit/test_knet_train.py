"""KNET's training loop: a few steps on a handful of rows lower the loss; seeded runs repeat; resuming continues."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from favor.errors import FavorError
from favor.knet.data import build_arrays
from favor.knet.model import load_knet, read_checkpoint
from favor.knet.train import TrainConfig, train
from tests.unit.knet_rows import synthetic_table

TINY = {"hidden": 64, "blocks": 1, "bps_embed": 16, "dropout": 0.0}


@pytest.fixture(scope="module")
def arrays():
    a = build_arrays(synthetic_table(samples=5, seed=1, failing=0))
    a.split[:] = "train"  # a handful of rows: train on all, validate on the first two
    a.split[:2] = "val"
    return a


def _cfg(**kw: object) -> TrainConfig:
    base = {"minutes": 10.0, "threads": 1, "batch": 4, "min_epoch_steps": 6, "lr": 3e-3, "kl_anneal_steps": 10,
            "body_vertices": 40, "hand_vertices": 40, "model": TINY, "seed": 0}  # fmt: skip
    return TrainConfig(**(base | kw))  # type: ignore[arg-type]


def test_a_few_steps_lower_the_loss(arrays, tmp_path: Path) -> None:
    state = train(arrays, tmp_path, _cfg(max_epochs=4), progress=False, log=lambda m: None)
    h = state["history"]
    assert len(h) == 4 and state["step"] == 24
    assert h[-1]["train_loss"] < 0.7 * h[0]["train_loss"]
    assert {"val_vertex_mm", "val_hand_vertex_mm", "val_kl", "val_contact_share"} <= set(h[-1])
    knet, _ = load_knet(tmp_path)
    assert not knet.training and state["best_metrics"]["epoch"] in range(4)


def test_seeded_runs_repeat_and_resume_continues_the_same_run(arrays, tmp_path: Path) -> None:
    full = train(arrays, tmp_path / "a", _cfg(max_epochs=2), progress=False, log=lambda m: None)
    train(arrays, tmp_path / "b", _cfg(max_epochs=1), progress=False, log=lambda m: None)
    resumed = train(arrays, tmp_path / "b", _cfg(max_epochs=2), progress=False, log=lambda m: None)
    assert resumed["step"] == full["step"] == 12
    for k, v in full["model"].items():
        assert torch.equal(v, resumed["model"][k]), k
    other = train(arrays, tmp_path / "c", _cfg(max_epochs=2, seed=1), progress=False, log=lambda m: None)
    assert any(not torch.equal(v, other["model"][k]) for k, v in full["model"].items())


def test_a_checkpoint_of_other_data_is_refused(arrays, tmp_path: Path) -> None:
    train(arrays, tmp_path, _cfg(max_steps=2), progress=False, log=lambda m: None)
    assert read_checkpoint(tmp_path)["step"] == 2
    other = arrays.select(np.arange(len(arrays)) != 3)
    with pytest.raises(FavorError) as e:
        train(other, tmp_path, _cfg(max_steps=2), progress=False, log=lambda m: None)
    assert e.value.type == "invalid-checkpoint"
    with pytest.raises(FavorError):
        read_checkpoint(tmp_path / "nothing")
