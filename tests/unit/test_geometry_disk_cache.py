"""The on-disk cache: a new process reuses voxels and the body's collision sample; a bad cache is skipped."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh

from favor.geometry import disk_cache, voxels
from favor.settings import get_settings

pytestmark = pytest.mark.unit


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):  # type: ignore[no-untyped-def]
    monkeypatch.setenv("FAVOR_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("FAVOR_DISK_CACHE", raising=False)
    get_settings.cache_clear()
    monkeypatch.setattr(disk_cache, "_warned", False)
    voxels.clear_cache()
    yield tmp_path
    voxels.clear_cache()
    get_settings.cache_clear()


def _box() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(0.03, 0.02, 0.01))


def test_voxels_come_back_from_disk_in_a_new_process(cache_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    first = voxels.voxelize(_box())
    files = list((cache_dir / voxels.DISK_KIND).glob("*.npz"))
    assert len(files) == 1
    voxels.clear_cache()  # what a new process starts with

    def refuse(*a, **k):  # type: ignore[no-untyped-def]
        raise AssertionError("recomputed although the disk cache holds the voxels")

    monkeypatch.setattr(voxels, "_fill", refuse)
    again = voxels.voxelize(_box())
    assert np.array_equal(first.centres, again.centres) and again.watertight == first.watertight
    assert not again.centres.flags.writeable


def test_a_damaged_entry_is_recomputed_with_one_warning(cache_dir, caplog) -> None:  # type: ignore[no-untyped-def]
    good = voxels.voxelize(_box())
    (path,) = (cache_dir / voxels.DISK_KIND).glob("*.npz")
    path.write_bytes(b"not a zip file")
    voxels.clear_cache()
    with caplog.at_level(logging.WARNING, logger="favor.geometry.disk_cache"):
        again = voxels.voxelize(_box())
    assert np.array_equal(good.centres, again.centres)
    assert any("cannot read" in r.getMessage() for r in caplog.records)


def test_the_disk_cache_can_be_turned_off(cache_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("FAVOR_DISK_CACHE", "0")
    get_settings.cache_clear()
    assert disk_cache.cache_root() is None
    voxels.voxelize(_box())
    assert not any(cache_dir.rglob("*.npz"))


def test_an_unwritable_cache_only_warns(tmp_path, monkeypatch, caplog) -> None:  # type: ignore[no-untyped-def]
    blocker = tmp_path / "file"
    blocker.write_text("x")  # a file where the cache folder would be
    monkeypatch.setenv("FAVOR_CACHE_DIR", str(blocker))
    get_settings.cache_clear()
    monkeypatch.setattr(disk_cache, "_warned", False)
    voxels.clear_cache()
    try:
        with caplog.at_level(logging.WARNING, logger="favor.geometry.disk_cache"):
            vox = voxels.voxelize(_box())
        assert len(vox.centres) > 0
        assert any("cannot write" in r.getMessage() for r in caplog.records)
    finally:
        voxels.clear_cache()
        get_settings.cache_clear()


def test_the_collision_sample_is_kept_by_content(cache_dir) -> None:  # type: ignore[no-untyped-def]
    from favor.body.regions import COLLISION_DISK_KIND, _collision_sample, farthest_point_sample

    pts = np.random.default_rng(0).normal(size=(500, 3))
    ids = _collision_sample(pts, 32)
    assert np.array_equal(ids, farthest_point_sample(pts, 32))
    assert len(list((cache_dir / COLLISION_DISK_KIND).glob("*.npz"))) == 1
    assert np.array_equal(_collision_sample(pts, 32), ids)
    _collision_sample(pts + 1.0, 32)  # other content, another entry
    assert len(list((cache_dir / COLLISION_DISK_KIND).glob("*.npz"))) == 2
