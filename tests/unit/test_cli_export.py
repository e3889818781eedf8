"""`favor export`: a motion file to GLB / npz / BVH; hostile input is exit 2 with a problem JSON."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from favor.cli import main
from tests.unit.export_case import can_motion
from tests.unit.gltf_reading import Glb

pytestmark = pytest.mark.unit


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, Any]:
    code = main(argv)
    out = capsys.readouterr().out
    return code, json.loads(out) if out.strip() else None


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    scene, motion = can_motion()
    folder = tmp_path_factory.mktemp("cli-export")
    (folder / "motion.json").write_text(motion.model_dump_json(by_alias=True))
    (folder / "scene.json").write_text(scene.model_dump_json(by_alias=True, exclude_none=True))
    return folder / "motion.json", folder / "scene.json"


def test_each_format_is_written(files: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    motion_path, scene_path = files
    _, motion = can_motion()
    code, doc = run(["export", str(motion_path), "-o", str(tmp_path / "m.glb"), "--scene", str(scene_path)], capsys)
    assert code == 0 and doc["format"] == "glb" and doc["num_frames"] == motion.num_frames
    glb = Glb.load((tmp_path / "m.glb").read_bytes())
    assert {"can", "table"} <= {n.name for n in glb.gltf.nodes}  # --scene: meshes and the static scene
    code, _ = run(
        ["export", str(motion_path), "-o", str(tmp_path / "o.glb"), "--scene", str(scene_path), "--no-static"], capsys
    )
    assert code == 0 and "table" not in {n.name for n in Glb.load((tmp_path / "o.glb").read_bytes()).gltf.nodes}
    code, doc = run(["export", str(motion_path), "--format", "npz", "-o", str(tmp_path / "seq.bin")], capsys)
    assert code == 0 and doc["format"] == "npz"
    with np.load(tmp_path / "seq.bin", allow_pickle=False) as z:
        assert z["poses"].shape == (motion.num_frames, 165)
    code, doc = run(["export", str(motion_path), "-o", str(tmp_path / "m.bvh")], capsys)
    assert code == 0 and (tmp_path / "m.bvh").read_text().startswith("HIERARCHY")
    assert doc["bytes"] == (tmp_path / "m.bvh").stat().st_size


@pytest.mark.parametrize(
    ("content", "kind"),
    [
        ("not json", "invalid-motion"),
        ('{"schema": "favor.scene/v1", "objects": []}', "invalid-motion"),
        ('{"schema": "favor.motion/v1", "fps": 30, "num_frames": 2, "frames": {}}', "invalid-motion"),
    ],
)
def test_hostile_motions_are_problems(
    content: str, kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(content)
    code, doc = run(["export", str(bad), "-o", str(tmp_path / "x.glb")], capsys)
    assert code == 2 and doc["type"].endswith("/" + kind)
    assert not (tmp_path / "x.glb").exists()


def test_unknown_extension_and_missing_scene_objects(
    files: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    motion_path, scene_path = files
    code, doc = run(["export", str(motion_path), "-o", str(tmp_path / "m.fbx")], capsys)
    assert code == 2 and doc["type"].endswith("/unsupported-format")
    other = json.loads(scene_path.read_text())
    other["objects"] = [o for o in other["objects"] if o["id"] != "can"]
    (tmp_path / "other.json").write_text(json.dumps(other))
    code, doc = run(
        ["export", str(motion_path), "-o", str(tmp_path / "m.glb"), "--scene", str(tmp_path / "other.json")], capsys
    )
    assert code == 2 and doc["type"].endswith("/export-scene-mismatch")
    code, doc = run(["export", str(tmp_path / "missing.json"), "-o", str(tmp_path / "m.glb")], capsys)
    assert code == 2 and doc["type"].endswith("/invalid-motion")
