"""favor.scene/v1 validation: every malformed scene names the offending field."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from favor.errors import FavorError
from favor.schemas.validate import load_scene, scene_from_bytes, scene_from_obj
from favor.settings import Limits

pytestmark = pytest.mark.unit

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"

GOOD = {
    "schema": "favor.scene/v1",
    "name": "kitchen-01",
    "human": {"position": [0.0, -0.9], "yaw": 1.5708, "betas": [0] * 10},
    "objects": [
        {
            "id": "table",
            "category": "table",
            "static": True,
            "shape": {"type": "box", "size": [1.4, 0.8, 0.75]},
            "position": [0, 0, 0],
            "rotation": [1, 0, 0, 0],
        },
        {
            "id": "bottle_1",
            "category": "wine bottle",
            "description": "green glass",
            "color": [0.1, 0.5, 0.2],
            "shape": {"type": "cylinder", "radius": 0.04, "height": 0.3},
            "position": [0.2, 0.1, 0.75],
            "rotation": [1, 0, 0, 0],
        },
    ],
}


def problem_locs(obj) -> list[str]:
    with pytest.raises(FavorError) as info:
        scene_from_obj(obj)
    err = info.value
    assert err.type == "invalid-scene"
    assert err.status == 422
    body = err.problem()
    assert body["type"].endswith("/invalid-scene")
    return [e["loc"] for e in body.get("errors", [])]


def mutate(fn):
    doc = copy.deepcopy(GOOD)
    fn(doc)
    return doc


def test_design_example_is_valid():
    scene = scene_from_obj(GOOD)
    assert scene.objects[1].shape.type == "cylinder"
    assert scene.human is not None and scene.human.yaw == pytest.approx(1.5708)
    assert scene.dump()["schema"] == "favor.scene/v1"


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.json")), ids=lambda p: p.stem)
def test_examples_are_valid(path):
    scene = load_scene(path)
    assert len(scene.objects) >= 5
    assert any(o.static for o in scene.objects)


def test_at_least_six_examples():
    assert len(list(EXAMPLES.glob("*.json"))) >= 6


@pytest.mark.parametrize(
    ("fn", "loc"),
    [
        (lambda d: d["objects"][1]["shape"].update(radius=-0.1), "objects.1.shape.radius"),
        (lambda d: d["objects"][1]["shape"].update(radius=0), "objects.1.shape.radius"),
        (lambda d: d["objects"][0]["shape"].update(size=[1, 0, 1]), "objects.0.shape.size"),
        (lambda d: d["objects"][0]["shape"].update(size=[1, 1]), "objects.0.shape.size"),
        (lambda d: d["objects"][1]["shape"].update(type="cone"), "objects.1.shape"),
        (lambda d: d["objects"][1].update(id="table"), "objects.1.id"),
        (lambda d: d["objects"][1].update(id="bad id!"), "objects.1.id"),
        (lambda d: d["objects"][1].update(rotation=[1, 1, 0, 0]), "objects.1.rotation"),
        (lambda d: d["objects"][1].update(rotation=[0, 0, 0, 0]), "objects.1.rotation"),
        (lambda d: d["objects"][1].update(position=[0, float("nan"), 0]), "objects.1.position.1"),
        (lambda d: d["objects"][1].update(position=[0, float("inf"), 0]), "objects.1.position.1"),
        (lambda d: d["human"].update(yaw=float("nan")), "human.yaw"),
        (lambda d: d.update(schema="favor.scene/v2"), "schema"),
        (lambda d: d.pop("schema"), "schema"),
        (lambda d: d["objects"][1].update(colour=[1, 0, 0]), "objects.1.colour"),
        (lambda d: d.update(extra=True), "extra"),
        (lambda d: d["objects"][1]["shape"].update(height="tall"), "objects.1.shape.height"),
        (lambda d: d["objects"][0].update(static=False), "objects"),
        (lambda d: d.update(objects=[]), "objects"),
        (lambda d: d["human"].update(betas=[0] * 9), "human.betas"),
        (lambda d: d["objects"][1].update(color=[2, 0, 0]), "objects.1.color.0"),
        (lambda d: d["objects"][1]["shape"].update(type="asset", name="bottle"), "objects.1.shape.radius"),
        (lambda d: d["objects"][1].update(shape={"type": "asset", "name": "no-such-asset"}), "objects.1.shape.name"),
        (
            lambda d: d["objects"][1].update(shape={"type": "mesh", "uri": "/etc/passwd", "format": "obj"}),
            "objects.1.shape.uri",
        ),
        (
            lambda d: d["objects"][1].update(shape={"type": "mesh", "uri": "../x.obj", "format": "obj"}),
            "objects.1.shape.uri",
        ),
        (
            lambda d: d["objects"][1].update(shape={"type": "mesh", "uri": "data:;base64,@@@", "format": "obj"}),
            "objects.1.shape.uri",
        ),
        (
            lambda d: d["objects"][1].update(shape={"type": "mesh", "uri": "http://x/y.obj", "format": "obj"}),
            "objects.1.shape.uri",
        ),
    ],
    ids=[
        "negative-radius",
        "zero-radius",
        "zero-size",
        "short-size",
        "unknown-shape",
        "duplicate-id",
        "bad-id",
        "non-unit-quat",
        "zero-quat",
        "nan",
        "inf",
        "nan-yaw",
        "schema-v2",
        "no-schema",
        "unknown-field",
        "unknown-top-field",
        "string-number",
        "no-support",
        "no-objects",
        "betas-9",
        "color-range",
        "asset-extra-fields",
        "asset-unknown",
        "mesh-absolute",
        "mesh-escape",
        "mesh-bad-base64",
        "mesh-url",
    ],
)
def test_bad_scene_names_the_field(fn, loc):
    assert loc in problem_locs(mutate(fn))


def test_near_unit_quaternion_is_normalized():
    scene = scene_from_obj(mutate(lambda d: d["objects"][1].update(rotation=[1.0005, 0, 0, 0])))
    assert scene.objects[1].rotation == pytest.approx([1, 0, 0, 0], abs=1e-12)


def test_too_many_objects():
    extra = [
        {"id": f"o{i}", "category": "cup", "shape": {"type": "sphere", "radius": 0.02}, "position": [0, 0, 0.75]}
        for i in range(64)
    ]
    assert "objects" in problem_locs(mutate(lambda d: d["objects"].extend(extra)))
    limits = Limits(max_objects=3)
    doc = mutate(lambda d: d["objects"].extend(extra[:2]))
    with pytest.raises(FavorError) as info:
        scene_from_obj(doc, limits=limits)
    assert "limit is 3" in info.value.detail


@pytest.mark.parametrize("data", [b"not json", b"{", b"\xff\xfe\x00", b"[1, 2]", b"null", b'"scene"'])
def test_non_json_or_non_object_is_refused(data):
    with pytest.raises(FavorError) as info:
        scene_from_bytes(data)
    assert info.value.type == "invalid-scene"


def test_deep_nesting_is_refused_without_recursion_error():
    data = "[" * 100_000 + "]" * 100_000
    with pytest.raises(FavorError) as info:
        scene_from_bytes(data)
    assert info.value.type == "invalid-scene"


def test_oversized_document_is_refused():
    with pytest.raises(FavorError) as info:
        scene_from_bytes(json.dumps(GOOD), limits=Limits(max_scene_bytes=100))
    assert "limit is 100 bytes" in info.value.detail


def test_unreadable_file(tmp_path):
    with pytest.raises(FavorError) as info:
        load_scene(tmp_path / "missing.json")
    assert info.value.type == "invalid-scene"
    with pytest.raises(FavorError):
        load_scene(tmp_path)


def test_all_errors_are_reported_at_once():
    doc = mutate(lambda d: (d["objects"][1]["shape"].update(radius=-1), d["objects"][0].update(position=[0, 0])))
    locs = problem_locs(doc)
    assert "objects.1.shape.radius" in locs
    assert "objects.0.position" in locs


def test_mesh_data_uri_and_relative_path(tmp_path):
    import trimesh

    from favor.geometry.meshio import mesh_data_uri

    box = trimesh.creation.box((0.1, 0.1, 0.1))
    uri = mesh_data_uri(box, "stl")
    scene = scene_from_obj(
        mutate(lambda d: d["objects"][1].update(shape={"type": "mesh", "uri": uri, "format": "stl"}))
    )
    assert scene.objects[1].shape.type == "mesh"
    (tmp_path / "meshes").mkdir()
    box.export(tmp_path / "meshes" / "box.ply")
    doc = mutate(lambda d: d["objects"][1].update(shape={"type": "mesh", "uri": "meshes/box.ply", "format": "ply"}))
    (tmp_path / "scene.json").write_text(json.dumps(doc))
    assert load_scene(tmp_path / "scene.json").objects[1].shape.uri == "meshes/box.ply"
    (tmp_path / "meshes" / "broken.ply").write_bytes(b"ply\nformat nonsense\n")
    doc = mutate(lambda d: d["objects"][1].update(shape={"type": "mesh", "uri": "meshes/broken.ply", "format": "ply"}))
    (tmp_path / "scene.json").write_text(json.dumps(doc))
    with pytest.raises(FavorError) as info:
        load_scene(tmp_path / "scene.json")
    assert "objects.1.shape.uri" in [e.loc for e in info.value.errors]


def test_mesh_limits(tmp_path):
    import trimesh

    from favor.geometry.meshio import mesh_data_uri

    sphere = trimesh.creation.icosphere(subdivisions=4)  # 5120 faces
    uri = mesh_data_uri(sphere, "stl")
    doc = mutate(lambda d: d["objects"][1].update(shape={"type": "mesh", "uri": uri, "format": "stl"}))
    with pytest.raises(FavorError) as info:
        scene_from_obj(doc, limits=Limits(max_mesh_faces=1000))
    assert "objects.1.shape.uri" in [e.loc for e in info.value.errors]
    with pytest.raises(FavorError):
        scene_from_obj(doc, limits=Limits(max_mesh_bytes=10_000))
    assert scene_from_obj(doc).objects[1].shape.type == "mesh"
