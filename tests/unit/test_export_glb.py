"""GLB export: the Khronos validator's verdict and a second reader's evaluation of the skeleton."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from favor.body import BodyParams
from favor.errors import FavorError
from favor.export.glb import export_glb
from favor.export.rig import Z_UP_TO_Y_UP, build_rig, motion_body, top_influences
from favor.schemas.scene import Scene
from tests.unit.export_case import can_motion
from tests.unit.gltf_reading import Glb

pytestmark = pytest.mark.unit
ROOT = Path(__file__).resolve().parents[2]
VALIDATOR = ROOT / "scripts" / "validate_gltf.mjs"


def every_shape(scene: Scene) -> Scene:
    """``scene`` with a static object of every shape type (a sphere, a box, assets of the library)."""
    extra = [
        {"id": "orange", "category": "orange", "static": True, "shape": {"type": "sphere", "radius": 0.04},
         "position": [0.3, 0.0, 0.75], "color": [1.0, 0.5, 0.0]},
        {"id": "kettle", "category": "kettle", "static": True, "shape": {"type": "asset", "name": "kettle"},
         "position": [-0.3, 0.1, 0.75]},
        {"id": "rack", "category": "rack", "static": True, "shape": {"type": "asset", "name": "rack", "scale": 0.8},
         "position": [-0.5, -0.1, 0.75], "rotation": [0.9238795, 0.0, 0.0, 0.3826834]},
    ]  # fmt: skip
    doc = scene.model_dump(mode="json", by_alias=True, exclude_none=True)
    return Scene.model_validate(doc | {"objects": doc["objects"] + extra})


@pytest.fixture(scope="module")
def exports() -> dict[str, bytes]:
    scene, motion = can_motion()
    return {
        "plain": export_glb(motion),
        "objects": export_glb(motion, scene),
        "static": export_glb(motion, scene, include_static=True),
        "every_shape": export_glb(motion, every_shape(scene), include_static=True, instruction="tidy up"),
    }


def test_khronos_validator_reports_nothing(exports: dict[str, bytes], tmp_path: Path) -> None:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the Khronos glTF-Validator (npm gltf-validator) needs it")
    files = []
    for name, data in exports.items():
        files.append(tmp_path / f"{name}.glb")
        files[-1].write_bytes(data)
    proc = subprocess.run([node, str(VALIDATOR), *map(str, files)], capture_output=True, text=True, cwd=ROOT)
    reports = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert len(reports) == len(files), proc.stderr
    for report in reports:
        assert (report["errors"], report["warnings"]) == (0, 0), report["messages"][:10]
    assert proc.returncode == 0


def test_validator_catches_a_broken_file(exports: dict[str, bytes], tmp_path: Path) -> None:
    """The check can fail: a GLB whose skin weights no longer sum to 1 gets an error."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the Khronos glTF-Validator (npm gltf-validator) needs it")
    glb = Glb.load(exports["plain"])
    prim = glb.gltf.meshes[0].primitives[0]
    acc = glb.gltf.accessors[prim.attributes.WEIGHTS_0]
    view = glb.gltf.bufferViews[acc.bufferView]
    blob = bytearray(glb.blob)
    weights = np.frombuffer(bytes(blob[view.byteOffset : view.byteOffset + 16 * acc.count]), np.float32).copy()
    blob[view.byteOffset : view.byteOffset + 16 * acc.count] = (weights * 0.5).tobytes()
    glb.gltf.set_binary_blob(bytes(blob))
    path = tmp_path / "broken.glb"
    path.write_bytes(b"".join(glb.gltf.save_to_bytes()))
    proc = subprocess.run([node, str(VALIDATOR), str(path)], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 1
    assert json.loads(proc.stdout.splitlines()[0])["errors"] > 0


def test_round_trip_matches_the_body_model(exports: dict[str, bytes]) -> None:
    scene, motion = can_motion()
    glb = Glb.load(exports["objects"])
    assert len(glb.gltf.nodes) == 55 + 2 + len(motion.objects)  # joints, body, favor_world, objects
    assert len(Glb.load(exports["static"]).gltf.nodes) == 55 + 2 + len(scene.objects)
    assert glb.duration() == pytest.approx(motion.num_frames / motion.fps, abs=1e-6)  # = metrics duration_s
    assert glb.duration() == pytest.approx(motion.metrics["duration_s"], abs=1e-6)

    grasp = next(e for e in motion.events if e.type == "grasp")
    model = motion_body(motion)
    params = BodyParams.from_frames(motion.frames, motion.body.betas, dtype=torch.float64).index(grasp.frame)
    with torch.no_grad():
        out = model(params)
    joints_y_up = out.joints[0].double().numpy() @ Z_UP_TO_Y_UP.T
    world = glb.world_matrices(grasp.frame)
    skin = glb.gltf.skins[0]
    gltf_joints = np.stack([world[n][:3, 3] for n in skin.joints])
    assert np.abs(gltf_joints - joints_y_up).max() < 1e-3  # 1 mm, every SMPL-X joint
    skinned = glb.skinned_vertices(grasp.frame)
    assert np.abs(skinned - out.vertices[0].double().numpy() @ Z_UP_TO_Y_UP.T).max() < 1e-3

    can = world[glb.node_index("can")]
    expected = np.asarray(motion.objects["can"].position[grasp.frame]) @ Z_UP_TO_Y_UP.T
    assert np.abs(can[:3, 3] - expected).max() < 1e-5
    markers = glb.gltf.animations[0].extras["markers"]
    assert [(m["type"], m["object"], m["frame"]) for m in markers] == [
        (e.type, e.object, e.frame) for e in motion.events
    ]
    assert markers[0]["time"] == pytest.approx(grasp.frame / motion.fps)
    assert glb.gltf.scenes[0].extras["favor"]["job_id"] == motion.job_id


def test_skin_keeps_four_renormalized_influences() -> None:
    weights = np.array([[0.5, 0.2, 0.1, 0.1, 0.1, 0.0], [1.0, 0, 0, 0, 0, 0]])
    ids, w = top_influences(weights)
    assert ids.shape == w.shape == (2, 4)
    assert np.allclose(w.sum(axis=1), 1.0)
    assert ids[0, 0] == 0 and w[0, 0] == pytest.approx(0.5 / 0.9)
    assert list(w[1]) == [1.0, 0.0, 0.0, 0.0]
    _, motion = can_motion()
    rig = build_rig(motion_body(motion), motion.body.betas)
    assert rig.weights.shape == (rig.vertices.shape[0], 4)
    assert np.allclose(rig.weights.sum(axis=1), 1.0)


def test_scene_mismatches_are_refused() -> None:
    scene, motion = can_motion()
    with pytest.raises(FavorError) as e:
        export_glb(motion, include_static=True)
    assert e.value.type == "export-scene-mismatch"
    others = Scene.model_validate(
        scene.model_dump(by_alias=True) | {"objects": [o for o in scene.model_dump()["objects"] if o["id"] != "can"]}
    )
    with pytest.raises(FavorError) as e:
        export_glb(motion, others)
    assert e.value.type == "export-scene-mismatch"
