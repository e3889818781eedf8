"""Shape meshes in the object frame (bottom-centre origin) and in the world; exact world bounds."""

from __future__ import annotations

import numpy as np
import pytest

from favor.geometry.meshio import mesh_data_uri
from favor.geometry.primitives import box_mesh, shape_mesh, world_aabb, world_mesh
from favor.schemas.scene import SceneObject

pytestmark = pytest.mark.unit

S = np.sqrt(0.5)


def obj(shape: dict, position=(0.0, 0.0, 0.0), rotation=(1.0, 0.0, 0.0, 0.0)) -> SceneObject:
    return SceneObject.model_validate(
        {"id": "o", "category": "thing", "shape": shape, "position": list(position), "rotation": list(rotation)}
    )


@pytest.mark.parametrize(
    ("shape", "bounds", "volume"),
    [
        ({"type": "box", "size": [0.2, 0.4, 0.6]}, [[-0.1, -0.2, 0.0], [0.1, 0.2, 0.6]], 0.048),
        ({"type": "cylinder", "radius": 0.05, "height": 0.3}, [[-0.05, -0.05, 0.0], [0.05, 0.05, 0.3]],
         np.pi * 0.05**2 * 0.3),
        ({"type": "sphere", "radius": 0.1}, [[-0.1, -0.1, 0.0], [0.1, 0.1, 0.2]], 4 / 3 * np.pi * 0.1**3),
    ],
)  # fmt: skip
def test_primitives_start_at_z_zero_and_are_watertight(shape: dict, bounds, volume: float):
    mesh = shape_mesh(obj(shape).shape)
    assert mesh.is_watertight
    np.testing.assert_allclose(mesh.bounds, bounds, atol=2e-3)
    assert mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-12)
    assert mesh.volume == pytest.approx(volume, rel=0.01)


def test_mesh_shapes_keep_their_frame():
    raw = box_mesh([0.1, 0.1, 0.1])
    raw.apply_translation((0.0, 0.0, -0.05))  # the author centred it instead
    mesh = shape_mesh(obj({"type": "mesh", "uri": mesh_data_uri(raw, "ply"), "format": "ply", "scale": 2.0}).shape)
    np.testing.assert_allclose(mesh.bounds, [[-0.1, -0.1, -0.1], [0.1, 0.1, 0.1]], atol=1e-6)


def test_world_mesh_applies_the_pose():
    o = obj({"type": "box", "size": [0.4, 0.1, 0.2]}, position=(1.0, 2.0, 0.75), rotation=(S, 0.0, 0.0, S))
    np.testing.assert_allclose(world_mesh(o).bounds, [[0.95, 1.8, 0.75], [1.05, 2.2, 0.95]], atol=1e-9)


@pytest.mark.parametrize(
    "shape",
    [{"type": "box", "size": [0.4, 0.1, 0.2]}, {"type": "cylinder", "radius": 0.1, "height": 0.5},
     {"type": "sphere", "radius": 0.1}],
)  # fmt: skip
def test_world_aabb_is_exact_in_a_tilted_pose(shape: dict):
    q = np.array([0.9, 0.3, -0.2, 0.25])
    o = obj(shape, position=(0.3, -0.1, 0.8), rotation=tuple(q / np.linalg.norm(q)))
    exact = world_aabb(o)
    dense = world_mesh(o).vertices  # the mesh's vertices lie on the true surface
    assert (exact[0] <= dense.min(axis=0) + 1e-9).all() and (exact[1] >= dense.max(axis=0) - 1e-9).all()
    np.testing.assert_allclose(exact, [dense.min(axis=0), dense.max(axis=0)], atol=3e-3)


def test_lying_cylinder_aabb():
    o = obj({"type": "cylinder", "radius": 0.1, "height": 0.5}, rotation=(S, 0.0, S, 0.0))  # axis onto +x
    np.testing.assert_allclose(world_aabb(o), [[0.0, -0.1, -0.1], [0.5, 0.1, 0.1]], atol=1e-12)
