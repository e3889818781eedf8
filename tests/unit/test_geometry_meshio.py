"""Mesh input: every format from data: URIs and scene-relative paths; hostile input refused by field."""

from __future__ import annotations

import base64
import json
import os
import urllib.parse
from pathlib import Path

import numpy as np
import pytest
import trimesh

from favor.errors import FavorError
from favor.geometry.meshio import MeshInputError, check_mesh_shape, load_mesh_shape, mesh_data_uri
from favor.schemas.scene import MeshShape
from favor.schemas.validate import request_from_obj, scene_from_obj
from favor.settings import Limits

pytestmark = pytest.mark.unit

BOX = trimesh.creation.box(extents=(0.1, 0.2, 0.3))


def shape(uri: str, fmt: str = "stl", scale: float | list[float] = 1.0) -> MeshShape:
    return MeshShape(type="mesh", uri=uri, format=fmt, scale=scale)  # type: ignore[arg-type]


def refused(s: MeshShape, base_dir: Path | None = None, limits: Limits | None = None) -> MeshInputError:
    with pytest.raises(MeshInputError) as info:
        check_mesh_shape(s, base_dir, limits)
    return info.value


@pytest.mark.parametrize("fmt", ["glb", "gltf", "obj", "ply", "stl"])
def test_every_format_loads_from_a_data_uri(fmt: str):
    mesh = load_mesh_shape(shape(mesh_data_uri(BOX, fmt), fmt))
    assert len(mesh.faces) == 12
    np.testing.assert_allclose(mesh.extents, [0.1, 0.2, 0.3], atol=1e-6)


def test_percent_encoded_data_uri_and_scale():
    obj_text = BOX.export(file_type="obj")
    uri = "data:model/obj," + urllib.parse.quote(obj_text)
    mesh = load_mesh_shape(shape(uri, "obj", scale=[2.0, 1.0, 0.5]))
    np.testing.assert_allclose(mesh.extents, [0.2, 0.2, 0.15], atol=1e-9)


def test_relative_path_and_cache_returns_independent_copies(tmp_path: Path):
    (tmp_path / "meshes").mkdir()
    BOX.export(tmp_path / "meshes" / "box.ply")
    s = shape("meshes/box.ply", "ply")
    a = load_mesh_shape(s, tmp_path)
    a.apply_translation((1.0, 0.0, 0.0))
    b = load_mesh_shape(s, tmp_path)
    np.testing.assert_allclose(b.bounds[0], [-0.05, -0.1, -0.15], atol=1e-6)


def test_media_type_that_contradicts_the_format_is_refused():
    err = refused(shape(mesh_data_uri(BOX, "glb"), "stl"))
    assert err.field == "format" and "glb" in err.message


def test_size_limit_checked_on_decoded_bytes():
    uri = mesh_data_uri(BOX, "stl")  # binary STL of 12 faces: 684 bytes
    err = refused(shape(uri), limits=Limits(max_mesh_bytes=500))
    assert err.field == "uri" and "limit" in err.message
    check_mesh_shape(shape(uri), None, Limits(max_mesh_bytes=700))


def test_face_limit():
    err = refused(shape(mesh_data_uri(BOX, "stl")), limits=Limits(max_mesh_faces=10))
    assert "12 faces" in err.message


def test_ply_header_declaring_too_many_faces_is_refused_before_parsing():
    header = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
    header += b"property float z\nelement face 999999999\nproperty list uchar int vertex_indices\nend_header\n"
    uri = "data:;base64," + base64.b64encode(header + b"\0" * 64).decode()
    assert "999999999 faces" in refused(shape(uri, "ply")).message


@pytest.mark.parametrize(
    ("uri", "fmt", "words"),
    [
        ("data:;base64,@@@not base64@@@", "stl", "base64"),
        ("data:model/stl;base64", "stl", "no ','"),
        ("data:;base64,", "stl", "no data"),
        ("data:," + urllib.parse.quote("solid x\nthis is not an stl\n"), "stl", "no triangles"),
        ("data:," + urllib.parse.quote("# nothing here\n"), "obj", "no triangles"),
        ("data:;base64," + base64.b64encode(b"glTF\x02\x00\x00\x00garbage").decode(), "glb", "not a readable glb"),
        ("data:," + urllib.parse.quote("v 0 0 0\nv 1 0 0\nv 0 nan 0\nf 1 2 3\n"), "obj", "NaN"),
        (
            "data:," + urllib.parse.quote('{"asset": {"version": "2.0"}, "buffers": [{"uri": "x.bin"}]}'),
            "gltf",
            "x.bin",
        ),
        ("http://example.com/mug.glb", "glb", "scheme 'http'"),
        ("file:///etc/passwd", "obj", "scheme 'file'"),
        ("ftp://x/y.stl", "stl", "scheme 'ftp'"),
    ],
)
def test_hostile_data_is_refused_with_a_message(uri: str, fmt: str, words: str):
    err = refused(shape(uri, fmt), Path("/nonexistent"))
    assert err.field == "uri"
    assert words in err.message


def test_paths_need_a_scene_folder():
    err = refused(shape("mug.stl"), None)
    assert "data: URI" in err.message


@pytest.mark.parametrize("uri", ["/etc/passwd", "C:\\Windows\\x.stl", "C:x.stl", "\\\\server\\share\\x.stl"])
def test_absolute_paths_are_refused(tmp_path: Path, uri: str):
    assert "absolute" in refused(shape(uri), tmp_path).message


def test_dotdot_and_symlinks_may_not_leave_the_folder(tmp_path: Path):
    scene_dir = tmp_path / "scene"
    (scene_dir / "sub").mkdir(parents=True)
    BOX.export(tmp_path / "outside.stl")
    BOX.export(scene_dir / "inside.stl")
    assert "leaves" in refused(shape("../outside.stl"), scene_dir).message
    os.symlink(tmp_path / "outside.stl", scene_dir / "link.stl")
    assert "leaves" in refused(shape("link.stl"), scene_dir).message
    check_mesh_shape(shape("sub/../inside.stl"), scene_dir)  # '..' that stays inside is fine
    assert "not a file" in refused(shape("missing.stl"), scene_dir).message
    assert "not a file" in refused(shape("sub"), scene_dir).message


def test_gltf_external_buffers_resolve_only_inside_the_folder(tmp_path: Path):
    files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(BOX))
    scene_dir = tmp_path / "scene"
    scene_dir.mkdir()
    for name, data in files.items():
        (scene_dir / name).write_bytes(data)
    assert len(load_mesh_shape(shape("model.gltf", "gltf"), scene_dir).faces) == 12

    doc = json.loads(files["model.gltf"])
    doc["buffers"][0]["uri"] = "../secret.bin"
    (tmp_path / "secret.bin").write_bytes(files["gltf_buffer_0.bin"])
    (scene_dir / "evil.gltf").write_text(json.dumps(doc))
    err = refused(shape("evil.gltf", "gltf"), scene_dir)
    assert "leaves" in err.message

    doc["buffers"][0]["uri"] = "http://example.com/buffer.bin"
    (scene_dir / "remote.gltf").write_text(json.dumps(doc))
    assert "not fetched" in refused(shape("remote.gltf", "gltf"), scene_dir).message


def _scene(mesh_shape: dict) -> dict:
    return {
        "schema": "favor.scene/v1",
        "objects": [
            {"id": "table", "category": "table", "static": True, "shape": {"type": "box", "size": [1, 1, 0.7]},
             "position": [0, 0, 0]},
            {"id": "thing", "category": "thing", "shape": mesh_shape, "position": [0, 0, 0.7]},
        ],
    }  # fmt: skip


def test_validation_reports_the_mesh_field():
    with pytest.raises(FavorError) as info:
        scene_from_obj(_scene({"type": "mesh", "uri": "http://example.com/a.glb", "format": "glb"}))
    assert info.value.errors[0].loc == "objects.1.shape.uri"
    with pytest.raises(FavorError) as info:
        request_from_obj({"scene": _scene({"type": "mesh", "uri": "a.glb", "format": "glb"}), "instruction": "x"})
    assert info.value.errors[0].loc == "scene.objects.1.shape.uri"
    assert "data: URI" in info.value.errors[0].msg
    scene_from_obj(_scene({"type": "mesh", "uri": mesh_data_uri(BOX, "glb"), "format": "glb"}))


def test_coordinates_far_from_the_origin_are_refused():
    far = BOX.copy()
    far.apply_translation((5000.0, 0.0, 0.0))  # a millimetre model, say
    assert "metres" in refused(shape(mesh_data_uri(far, "stl"))).message
    err = refused(shape(mesh_data_uri(BOX, "stl"), scale=20000.0))
    assert err.field == "scale"


def test_referenced_files_count_towards_the_size_limit(tmp_path: Path):
    files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(BOX))
    doc = json.loads(files["model.gltf"])
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    doc["buffers"] = [doc["buffers"][0]] * 40  # the same file, referenced again and again
    (tmp_path / "many.gltf").write_text(json.dumps(doc))
    err = refused(shape("many.gltf", "gltf"), tmp_path, Limits(max_mesh_bytes=4000))
    assert "referenced files exceed" in err.message
