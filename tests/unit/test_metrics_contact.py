"""Contact metrics against a 10 cm box whose distances are known in closed form."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from favor.errors import FavorError
from favor.metrics import contact_ratio, hand_object_distance, in_contact, min_distance

pytestmark = pytest.mark.unit

HALF = 0.05  # the box spans [-5 cm, 5 cm] on every axis


@pytest.fixture(scope="module")
def box() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(2 * HALF, 2 * HALF, 2 * HALF))


def test_min_distance_to_face_edge_corner_and_from_inside(box: trimesh.Trimesh) -> None:
    points = np.array(
        [
            [HALF + 0.003, 0.0, 0.0],  # 3 mm off the +x face
            [HALF + 0.03, HALF + 0.04, 0.0],  # off the (+x, +y) edge: hypot(3, 4) cm
            [HALF + 0.01, HALF + 0.01, HALF + 0.01],  # off a corner: sqrt(3) cm
            [0.0, 0.0, HALF - 0.002],  # inside, 2 mm below the +z face: unsigned
        ]
    )
    np.testing.assert_allclose(min_distance(points, box), [0.003, 0.05, 0.01 * np.sqrt(3), 0.002], atol=1e-9)


def test_three_millimetres_is_contact_and_eight_is_not(box: trimesh.Trimesh) -> None:
    assert in_contact(np.array([[HALF + 0.003, 0.01, -0.02]]), box)
    assert not in_contact(np.array([[HALF + 0.008, 0.01, -0.02]]), box)
    # The threshold is a parameter: 8 mm is contact under a 1 cm threshold.
    assert in_contact(np.array([[HALF + 0.008, 0.01, -0.02]]), box, threshold=0.01)


def test_a_vertex_deep_inside_the_object_is_contact(box: trimesh.Trimesh) -> None:
    # 5 cm from every face, far beyond 5 mm, but the hand is in the object.
    assert in_contact(np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]), box)


def test_inside_still_works_for_an_object_with_a_hole(box: trimesh.Trimesh) -> None:
    # Scanned objects are rarely watertight; drop the two triangles of the +z face.
    top = np.flatnonzero(np.all(box.vertices[box.faces][:, :, 2] > 0, axis=1))
    holed = trimesh.Trimesh(box.vertices, np.delete(box.faces, top, axis=0), process=False)
    assert not holed.is_watertight
    assert in_contact(np.array([[0.0, 0.0, -0.02]]), holed)
    assert not in_contact(np.array([[0.0, 0.0, HALF + 0.02]]), holed)


def test_vertex_subset_restricts_the_test(box: trimesh.Trimesh) -> None:
    body = np.array([[HALF + 0.003, 0.0, 0.0], [0.5, 0.5, 0.5], [0.6, 0.5, 0.5]])
    assert in_contact(body, box)
    assert not in_contact(body, box, vertex_ids=[1, 2])
    assert in_contact(body, box, vertex_ids=np.array([True, False, False]))
    with pytest.raises(FavorError, match="vertex_ids"):
        in_contact(body, box, vertex_ids=[7])


def test_hand_object_distance(box: trimesh.Trimesh) -> None:
    hand = np.array([[HALF + 0.008, 0.0, 0.0], [HALF + 0.02, 0.0, 0.0]])
    assert hand_object_distance(hand, box) == pytest.approx(0.008, abs=1e-9)
    assert hand_object_distance(np.array([[HALF, 0.0, 0.0]]), box) == pytest.approx(0.0, abs=1e-12)
    # Penetrating: 0, not the distance of the inner vertex to the surface.
    assert hand_object_distance(np.array([[0.0, 0.0, 0.01], [HALF + 0.02, 0.0, 0.0]]), box) == 0.0


def test_contact_ratio_counts_keyframes(box: trimesh.Trimesh) -> None:
    frames = [np.array([[HALF + d, 0.0, 0.0]]) for d in (0.001, 0.004, 0.006, 0.02)]
    assert contact_ratio(in_contact(f, box) for f in frames) == pytest.approx(0.5)
    assert contact_ratio(np.array([True, True, True, False])) == pytest.approx(0.75)
    with pytest.raises(FavorError, match="zero keyframes"):
        contact_ratio([])
    with pytest.raises(FavorError, match="booleans"):
        contact_ratio([0.3, 1.0])


def test_torch_input_and_bad_shapes(box: trimesh.Trimesh) -> None:
    pts = torch.tensor([[HALF + 0.003, 0.0, 0.0]], requires_grad=True)
    assert in_contact(pts, box)
    with pytest.raises(FavorError) as e:
        min_distance(np.zeros((4, 2)), box)
    assert e.value.type == "invalid-metric-input"
    assert "(N, 3)" in e.value.detail
    with pytest.raises(FavorError, match="triangle mesh"):
        min_distance(np.zeros((1, 3)), object())
