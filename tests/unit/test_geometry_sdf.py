"""Signed distances: exact analytic primitives (positive outside), scene obstacle sets, mesh SDF."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from favor.geometry.meshio import mesh_data_uri
from favor.geometry.primitives import box_mesh, sphere_mesh
from favor.geometry.sdf import MeshSDF, PrimitiveSet, object_primitives, sdf_box, sdf_cylinder, sdf_sphere
from favor.geometry.transforms import T_from_pose
from favor.schemas.scene import AssetShape, Scene, SceneObject

pytestmark = pytest.mark.unit

S = np.sqrt(0.5)


def t(*rows: list[float]) -> torch.Tensor:
    return torch.tensor(rows, dtype=torch.float64)


def test_box_exact_inside_faces_edges_corners():
    # 2 × 2 × 2 box on the origin: centre (0, 0, 1)
    p = t([0, 0, 1], [0, 0, 0.25], [3, 0, 1], [2, 2, 1], [2, 2, 3], [0.5, 0.5, 1.9])
    np.testing.assert_allclose(sdf_box(p, [2, 2, 2]).numpy(), [-1, -0.25, 2, np.sqrt(2), np.sqrt(3), -0.1], atol=1e-12)


def test_box_in_a_world_pose():
    T = T_from_pose([1.0, 0.0, 0.5], [S, 0, 0, S])  # 4 m long in its x, turned to lie along world y
    p = t([1.0, 2.5, 1.0], [1.6, 0.0, 1.0], [1.0, 0.0, 0.4])
    np.testing.assert_allclose(sdf_box(p, [4, 1, 1], T).numpy(), [0.5, 0.1, 0.1], atol=1e-12)


def test_cylinder_exact():
    # radius 1, height 2 on the origin
    p = t([0, 0, 1], [3, 0, 1], [2, 0, 3], [0, 0, 4], [0.5, 0, 1.9], [0, 0.2, 0.05])
    np.testing.assert_allclose(sdf_cylinder(p, 1.0, 2.0).numpy(), [-1, 2, np.sqrt(2), 2, -0.1, -0.05], atol=1e-12)
    lying = T_from_pose([0, 0, 1], [S, S, 0, 0])  # axis turned onto −y
    np.testing.assert_allclose(sdf_cylinder(t([0, -1, 3]), 1.0, 2.0, lying).numpy(), [1.0], atol=1e-12)


def test_sphere_rests_on_its_origin():
    p = t([0, 0, 3], [0, 0, 1], [2, 0, 1])
    np.testing.assert_allclose(sdf_sphere(p, 1.0).numpy(), [1, -1, 1], atol=1e-12)


@pytest.mark.parametrize("fn", [lambda p: sdf_box(p, [0.3, 0.2, 0.1]), lambda p: sdf_cylinder(p, 0.1, 0.3),
                                lambda p: sdf_sphere(p, 0.1)])  # fmt: skip
def test_gradients_are_unit_and_finite_everywhere(fn):
    g = torch.Generator().manual_seed(0)
    p = (torch.rand(2000, 3, generator=g, dtype=torch.float64) - 0.5) * 0.8 + torch.tensor([0, 0, 0.1])
    p = torch.cat([p, torch.tensor([[0.0, 0.0, 0.05], [0.0, 0.0, 0.1], [0.0, 0.0, 0.0]], dtype=torch.float64)])
    p.requires_grad_(True)
    fn(p).sum().backward()
    assert torch.isfinite(p.grad).all()
    norms = p.grad[:-3].norm(dim=-1)
    assert ((norms - 1).abs() < 1e-9).float().mean() > 0.99  # eikonal almost everywhere


def test_analytic_box_matches_mesh_distance_in_any_pose():
    T = T_from_pose([0.3, -0.2, 0.7], [0.9, 0.1, -0.3, 0.2] / np.linalg.norm([0.9, 0.1, -0.3, 0.2]))
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.5, 0.5, (3000, 3)) + np.array([0.3, -0.2, 0.8])
    analytic = sdf_box(torch.tensor(pts), [0.4, 0.25, 0.15], T).numpy()
    mesh = MeshSDF(box_mesh([0.4, 0.25, 0.15]), T).query(pts).sdf
    np.testing.assert_allclose(analytic, mesh, atol=1e-9)


SCENE = Scene.model_validate({
    "schema": "favor.scene/v1",
    "objects": [
        {"id": "table", "category": "table", "static": True, "shape": {"type": "box", "size": [1.4, 0.8, 0.75]},
         "position": [0, 0, 0]},
        {"id": "pillar", "category": "pillar", "static": True, "shape": {"type": "cylinder", "radius": 0.1,
         "height": 2.0}, "position": [1.0, 0, 0]},
        {"id": "globe", "category": "globe", "static": True, "shape": {"type": "sphere", "radius": 0.1},
         "position": [-0.5, 0, 0.75]},
        {"id": "shelf", "category": "shelf", "static": True, "shape": {"type": "asset", "name": "shelf"},
         "position": [0.3, 0.2, 0.75]},
        {"id": "mug", "category": "mug", "shape": {"type": "cylinder", "radius": 0.04, "height": 0.1},
         "position": [0, -0.2, 0.75]},
    ],
})  # fmt: skip


def test_primitive_set_is_the_minimum_over_static_obstacles_and_batches():
    prims = PrimitiveSet.from_scene(SCENE, dtype=torch.float64)
    assert set(prims.owners) == {"table", "pillar", "globe", "shelf"}
    assert prims.owners.count("shelf") == 6  # sides, back and three boards
    p = t([0, -0.3, 1.0], [0, 0, 0.5], [1.0, 0.5, 1.0], [-0.5, 0, 0.9], [0, -0.2, 0.8])
    d = prims(p).numpy()
    np.testing.assert_allclose(d[:4], [0.25, -0.25, 0.4, -0.05], atol=1e-9)
    assert abs(d[4] - 0.05) < 1e-9  # the mug is not an obstacle: 5 cm above the table
    per = prims.per_primitive(p)
    assert per.shape == (5, len(prims))
    batched = prims(p.expand(3, -1, -1))
    assert batched.shape == (3, 5) and torch.allclose(batched[1], prims(p))


def test_primitive_set_tiers_are_open_and_gradients_flow():
    prims = PrimitiveSet.from_scene(SCENE, dtype=torch.float64)
    # between the shelf's bottom board (top at 0.768) and its middle board (bottom at 0.991): free space
    p = torch.tensor([[0.3, 0.2, 0.85]], dtype=torch.float64, requires_grad=True)
    d = prims(p)
    assert 0.05 < d.item() < 0.09
    d.sum().backward()
    np.testing.assert_allclose(p.grad.numpy(), [[0.0, 0.0, 1.0]], atol=1e-9)


def test_primitive_set_options_and_empty():
    everything = PrimitiveSet.from_scene(SCENE, static_only=False, exclude=["shelf"])
    assert "mug" in everything.owners and "shelf" not in everything.owners
    assert everything(torch.zeros(4, 3)).dtype == torch.float32
    empty = PrimitiveSet([])
    assert torch.isinf(empty(torch.zeros(2, 7, 3))).all() and empty(torch.zeros(2, 7, 3)).shape == (2, 7)


def test_mesh_and_asset_objects_use_boxes_in_their_frame():
    raw = box_mesh([0.2, 0.1, 0.4])
    raw.apply_translation((0.05, 0.0, -0.2))  # the file's origin is not at the bottom centre
    thing = SceneObject.model_validate({
        "id": "thing", "category": "thing", "position": [1.0, 0.0, 0.75], "rotation": [S, 0, 0, S],
        "shape": {"type": "mesh", "uri": mesh_data_uri(raw, "ply"), "format": "ply"},
    })  # fmt: skip
    (prim,) = object_primitives(thing)
    assert prim.kind == "box"
    np.testing.assert_allclose(prim.dims, [0.2, 0.1, 0.4], atol=1e-6)
    np.testing.assert_allclose(prim.T_world_centre[:3, 3], [1.0, 0.05, 0.75], atol=1e-6)  # turned 90° about z
    bottle = thing.model_copy(update={"shape": AssetShape(type="asset", name="bottle", scale=2.0)})
    (prim,) = object_primitives(bottle)
    np.testing.assert_allclose(prim.T_world_centre[:3, 3], [1.0, 0.0, 0.75 + 0.25], atol=1e-9)
    assert len(object_primitives(bottle.model_copy(update={"shape": AssetShape(type="asset", name="bowl")}))) == 5


def test_mesh_sdf_sphere_sign_distance_and_gradient():
    r = 0.1
    centre = np.array([0.2, 0.1, 0.8])
    # turned 90° about x, the sphere's centre (0, 0, r) in its frame lands at (0, −r, 0) from the origin
    field = MeshSDF(sphere_mesh(r), T_from_pose(centre + np.array([0, r, 0]), [S, S, 0, 0]))
    rng = np.random.default_rng(2)
    dirs = rng.standard_normal((500, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    radii = rng.uniform(0.02, 0.3, (500, 1))
    pts = centre + dirs * radii
    q = field.query(pts)
    np.testing.assert_allclose(q.sdf, radii[:, 0] - r, atol=1.5e-3)  # a 2562-vertex icosphere
    assert ((q.sdf < 0) == (radii[:, 0] < r - 2e-3)).mean() > 0.99
    p = torch.tensor(pts.reshape(5, 100, 3), requires_grad=True)
    d = field(p)
    assert d.shape == (5, 100)
    d.sum().backward()
    cos = (p.grad.reshape(-1, 3).numpy() * dirs).sum(axis=1)
    assert (cos > 0.99).mean() > 0.98  # the gradient points radially outwards, inside and out
    np.testing.assert_allclose(np.linalg.norm(p.grad.reshape(-1, 3).numpy(), axis=1), 1.0, atol=1e-9)


def test_mesh_sdf_exact_within_keeps_every_value_inside_the_box_and_the_sign_outside():
    """``exact_within=0``: points inside the mesh's box get the exact SDF, the rest a positive lower bound, so
    the deepest point (what a penetration depth reads) is the same as the exact query's."""
    centre = np.array([0.1, -0.2, 0.9])
    exact = MeshSDF(sphere_mesh(0.1), T_from_pose(centre, [1, 0, 0, 0]))
    culled = MeshSDF(sphere_mesh(0.1), T_from_pose(centre, [1, 0, 0, 0]), exact_within=0.0)
    rng = np.random.default_rng(3)
    pts = centre + np.array([0, 0, 0.1]) + rng.uniform(-0.15, 0.15, (400, 3))
    a, b = exact.query(pts).sdf, culled.query(pts).sdf
    box = np.all(np.abs(pts - centre - np.array([0, 0, 0.1])) <= 0.1, axis=1)
    assert 20 < box.sum() < 380 and (a < 0).any()
    np.testing.assert_allclose(b[box], a[box], atol=1e-12)
    assert (b[~box] > 0).all() and (b[~box] <= a[~box] + 1e-12).all()  # a lower bound, outside for certain
    assert b.min() == a.min()


def test_mesh_sdf_moves_without_rebuilding():
    field = MeshSDF(box_mesh([0.2, 0.2, 0.2]))
    assert field.query(np.array([[0.0, 0.0, 0.1]])).sdf[0] == pytest.approx(-0.1)
    field.set_pose(T_from_pose([1.0, 0.0, 0.0], [1, 0, 0, 0]))
    assert field.query(np.array([[0.0, 0.0, 0.1]])).sdf[0] == pytest.approx(0.9)


def test_primitive_set_bounds_hold_every_inside_point_and_are_tight():
    from favor.geometry.sdf import Primitive
    from favor.geometry.transforms import make_T

    turn = np.array([[np.cos(0.6), -np.sin(0.6), 0.0], [np.sin(0.6), np.cos(0.6), 0.0], [0.0, 0.0, 1.0]])
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(0.4), -np.sin(0.4)], [0.0, np.sin(0.4), np.cos(0.4)]])
    prims = PrimitiveSet(
        [
            Primitive("box", make_T(turn, [0.3, 0.0, 0.7]), (0.8, 0.4, 0.05), "table"),
            Primitive("cylinder", make_T(tilt, [-0.2, 0.5, 0.9]), (0.05, 0.3, 0.0), "bottle"),
            Primitive("sphere", make_T(np.eye(3), [0.0, -0.4, 1.2]), (0.1, 0.0, 0.0), "ball"),
        ],
        torch.float64,
    )
    lo, hi = prims.bounds()
    rng = np.random.default_rng(0)
    pts = rng.uniform(lo - 0.3, hi + 0.3, size=(200_000, 3))
    d = prims(torch.as_tensor(pts)).numpy()
    outside_box = ~np.all((pts >= lo) & (pts <= hi), axis=1)
    assert d[outside_box].min() > 0  # nothing outside the box is inside a primitive
    inside = pts[d < 0]
    assert np.all(inside.min(axis=0) - lo < 0.02) and np.all(hi - inside.max(axis=0) < 0.02)  # and it is tight
    empty_lo, empty_hi = PrimitiveSet([]).bounds()
    assert np.all(empty_lo > empty_hi)


def test_primitive_set_near_keeps_every_distance_up_to_the_margin():
    from favor.geometry.sdf import Primitive
    from favor.geometry.transforms import make_T

    rng = np.random.default_rng(1)
    prims = PrimitiveSet(
        [
            Primitive("box", make_T(np.eye(3), c), (0.1, 0.1, 0.1), f"b{i}")
            for i, c in enumerate(rng.uniform(-2, 2, (60, 3)))
        ],
        torch.float64,
    )
    lo, hi, margin = np.array([-0.5, -0.5, -0.5]), np.array([0.5, 0.5, 0.5]), 0.3
    sub = prims.near(lo, hi, margin)
    assert 0 < len(sub) < len(prims)
    pts = torch.as_tensor(rng.uniform(lo, hi, (50_000, 3)))
    full, part = prims(pts).numpy(), sub(pts).numpy()
    close = full <= margin
    assert close.any() and np.array_equal(full[close], part[close])
    assert np.all(part[~close] > margin)
