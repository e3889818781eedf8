"""Solid intersection volume and the union inside test on bodies built from overlapping cubes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from favor.errors import FavorError
from favor.metrics import points_inside, solid_intersection_volume, winding_numbers

pytestmark = pytest.mark.unit

EDGE = 0.1  # 10 cm cubes: volumes are round numbers of cm^3


def _cube(offset: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    c = trimesh.creation.box(extents=(EDGE, EDGE, EDGE))
    c.apply_translation(offset)
    return c


def _glued(*parts: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Closed parts merged into one vertex/face array, as the mannequin's body mesh is."""
    vertices, faces, n = [], [], 0
    for p in parts:
        vertices.append(p.vertices)
        faces.append(p.faces + n)
        n += len(p.vertices)
    return np.vstack(vertices), np.vstack(faces)


def _grid(lo: tuple[float, float, float], hi: tuple[float, float, float], pitch: float) -> np.ndarray:
    axes = [np.arange(a + pitch / 2, b, pitch) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _ray_crossings(point: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> int:
    """Triangles crossed by the ray from ``point`` along +x (what a parity test counts)."""
    tri = vertices[faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d = np.array([1.0, 0.0, 0.0])
    h = np.cross(d, e2)
    a = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(a) > 1e-12
    s = point - tri[:, 0]
    u = np.einsum("ij,ij->i", s, h) / np.where(ok, a, 1.0)
    q = np.cross(s, e1)
    v = (q @ d) / np.where(ok, a, 1.0)
    t = np.einsum("ij,ij->i", e2, q) / np.where(ok, a, 1.0)
    return int(np.count_nonzero(ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)))


def test_overlap_of_two_glued_cubes_is_inside_although_parity_says_outside() -> None:
    vertices, faces = _glued(_cube(), _cube((EDGE / 2, 0.0, 0.0)))
    overlap = np.array([0.025, 0.011, 0.013])  # in both cubes
    only_second = np.array([0.08, 0.011, 0.013])
    outside = np.array([0.2, 0.011, 0.013])
    # Ray parity: leaving the overlap crosses both cubes' walls, an even count, "outside".
    assert _ray_crossings(overlap, vertices, faces) == 2
    assert _ray_crossings(only_second, vertices, faces) == 1
    np.testing.assert_allclose(
        winding_numbers(np.stack([overlap, only_second, outside]), vertices, faces, exact=True), [2, 1, 0], atol=1e-9
    )
    inside = points_inside(np.stack([overlap, only_second, outside]), vertices, faces)
    assert inside.tolist() == [True, True, False]


def test_siv_of_an_object_half_inside_a_cube_is_exact_on_an_aligned_grid() -> None:
    body = _cube()
    # Object: x in [0, 20] cm, y, z in [-10, 10] cm, 1 cm voxels; inside the body: 5 x 10 x 10 cm.
    voxels = _grid((0.0, -0.1, -0.1), (0.2, 0.1, 0.1), 0.01)
    for exact in (False, True):
        assert solid_intersection_volume(body.vertices, body.faces, voxels, 0.01, exact=exact) == pytest.approx(500.0)


def test_siv_on_a_shifted_grid_is_within_one_voxel_layer() -> None:
    body = _cube()
    pitch = 0.005
    rng = np.random.default_rng(3)
    # Cut body surface: the x = 5 cm face (100 cm^2) and half of the four side faces (200 cm^2).
    layer_cm3 = 300.0 * pitch * 100
    for shift in rng.uniform(0, pitch, size=(3, 3)):
        voxels = _grid((0.0, -0.1, -0.1), (0.2, 0.1, 0.1), pitch) + shift
        voxels = voxels[voxels[:, 0] < 0.2]
        siv = solid_intersection_volume(body.vertices, body.faces, voxels, pitch)
        assert abs(siv - 500.0) <= layer_cm3


def test_siv_counts_the_union_of_overlapping_parts_once() -> None:
    vertices, faces = _glued(_cube(), _cube((EDGE / 2, 0.0, 0.0)))
    voxels = _grid((-0.1, -0.1, -0.1), (0.2, 0.1, 0.1), 0.01)
    # Union 15 x 10 x 10 cm; the sum of the parts (2000) or parity (1000) would be wrong.
    assert solid_intersection_volume(vertices, faces, voxels, 0.01) == pytest.approx(1500.0)


def test_inward_oriented_body_and_far_object() -> None:
    body = _cube()
    flipped = body.faces[:, ::-1]
    voxels = _grid((0.0, -0.1, -0.1), (0.2, 0.1, 0.1), 0.01)
    assert solid_intersection_volume(body.vertices, flipped, voxels, 0.01) == pytest.approx(500.0)
    assert solid_intersection_volume(body.vertices, body.faces, voxels + 1.0, 0.01) == 0.0
    assert solid_intersection_volume(body.vertices, body.faces, np.zeros((0, 3)), 0.01) == 0.0


def test_siv_rejects_bad_input() -> None:
    body = _cube()
    with pytest.raises(FavorError, match="voxel_size"):
        solid_intersection_volume(body.vertices, body.faces, np.zeros((1, 3)), 0.0)
    with pytest.raises(FavorError, match="body_faces"):
        solid_intersection_volume(body.vertices, body.faces + 100, np.zeros((1, 3)), 0.01)
    with pytest.raises(FavorError, match="object_voxel_centres"):
        solid_intersection_volume(body.vertices, body.faces, np.zeros((2, 4)), 0.01)


def test_part_wise_inside_test_matches_the_whole_mesh_winding_and_visits_only_near_parts(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Many closed parts and one open sheet: the part-wise sum gives the whole mesh's answer."""
    import favor.metrics.intersection as intersection

    cubes = [_cube((0.3 * i, 0.0, 0.0)) for i in range(6)]
    sheet = trimesh.Trimesh(vertices=[[0, 0.3, 0], [1.6, 0.3, 0], [0, 0.3, 0.2]], faces=[[0, 1, 2]])
    v, f = _glued(*cubes, sheet)
    rng = np.random.default_rng(3)
    near_first = rng.uniform(-0.08, 0.08, size=(2000, 3))  # around cube 0 only
    everywhere = rng.uniform(v.min(axis=0), v.max(axis=0), size=(4000, 3))
    whole = {
        name: np.abs(intersection._winding(p, v, f, False)) > intersection.INSIDE_WINDING
        for name, p in (("near", near_first), ("everywhere", everywhere))
    }
    faces_seen: list[int] = []
    real_winding = intersection._winding

    def counting(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, exact: bool) -> np.ndarray:
        faces_seen.append(len(faces))
        return real_winding(points, vertices, faces, exact)

    monkeypatch.setattr(intersection, "_winding", counting)
    near = intersection._inside(near_first, v, f, False)
    assert np.array_equal(near, whole["near"]) and near.sum() > 400
    assert sum(faces_seen) == len(cubes[0].faces) + len(sheet.faces)  # cube 0 and the open sheet
    faces_seen.clear()
    assert np.array_equal(intersection._inside(everywhere, v, f, False), whole["everywhere"])
    assert faces_seen == [len(f)]  # most parts needed: one tree over the whole mesh
