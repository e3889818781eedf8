"""Open containers are grasped by their convex hull: inside a thin wall the surface SDF's gradient
flips at the wall's middle, and a hand pressed in that far was pushed on through the wall."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from favor.geometry.primitives import world_mesh
from favor.geometry.sdf import MeshSDF
from favor.keyframes import KeyframeOptions
from favor.keyframes.evaluate import generate_configurations
from favor.keyframes.solve import grasp_keyframes, grasp_shell, object_sdf
from favor.schemas.scene import SceneObject

pytestmark = pytest.mark.unit


def _asset(name: str) -> SceneObject:
    return SceneObject.model_validate(
        {"id": name, "category": name, "shape": {"type": "asset", "name": name}, "position": [0.0, 0.0, 0.0]}
    )


def _gradient(sdf, point: np.ndarray) -> np.ndarray:
    p = torch.tensor(point[None], dtype=torch.float32, requires_grad=True)
    (g,) = torch.autograd.grad(sdf(p).sum(), p)
    return g[0].double().numpy()


def test_a_point_past_the_middle_of_a_glass_wall_is_pushed_out_not_through() -> None:
    glass = _asset("glass")
    surface, shell = MeshSDF(world_mesh(glass)), object_sdf(glass, grasp_type="side")
    # the wall along +x at mid-height: where the surface SDF is negative
    radii = np.linspace(0.0, 0.045, 4501)
    line = np.stack([radii, np.zeros_like(radii), np.full_like(radii, 0.06)], axis=1)
    inside = radii[surface.query(line).sdf < 0]
    r_in, r_out = inside.min(), inside.max()
    assert 0.001 < r_out - r_in < 0.005  # a thin wall
    past_middle = np.array([r_out - 0.7 * (r_out - r_in), 0.0, 0.06])
    assert _gradient(surface, past_middle)[0] < 0  # the surface SDF: on through the wall, into the cavity
    assert _gradient(shell, past_middle)[0] > 0  # the hull's: back out of the outer face
    depth = float(shell(torch.tensor(past_middle[None], dtype=torch.float32))[0])
    assert depth == pytest.approx(-0.7 * (r_out - r_in), abs=3e-4)
    cavity = torch.tensor([[0.0, 0.0, 0.08]])
    assert float(surface(cavity)[0]) > 0 > float(shell(cavity)[0])  # no finger in the glass


def test_open_containers_use_the_hull_unless_wide_and_grasped_from_above() -> None:
    assert grasp_shell(_asset("glass"), "side") and grasp_shell(_asset("pot"), "side")
    # from above: a cup's opening is narrower than the palm, which rests on its rim; the hull's cap
    # over a pot's or a bowl's opening is no surface to hold
    assert grasp_shell(_asset("cup"), "top") and grasp_shell(_asset("mug"), "top")
    assert not grasp_shell(_asset("pot"), "top") and not grasp_shell(_asset("bowl"), "top")
    bottle = _asset("bottle")
    assert not grasp_shell(bottle, "side")
    rng = np.random.default_rng(0)
    points = torch.as_tensor(world_mesh(bottle).bounds.mean(axis=0) + 0.03 * rng.normal(size=(50, 3))).float()
    exact = MeshSDF(world_mesh(bottle))(points).numpy()
    np.testing.assert_allclose(object_sdf(bottle, grasp_type="side")(points).numpy(), exact, atol=1e-7)


def test_the_grasp_sdf_is_exact_near_the_object_and_a_lower_bound_far_from_it() -> None:
    bowl = _asset("bowl")
    exact, grasp = MeshSDF(world_mesh(bowl)), object_sdf(bowl, grasp_type="top")
    rng = np.random.default_rng(1)
    points = torch.as_tensor(world_mesh(bowl).bounds.mean(axis=0) + 0.1 * rng.normal(size=(400, 3))).float()
    e, g = exact(points).numpy(), grasp(points).numpy()
    near = e < 0.05  # within SolveConfig.exact_within_m of the mesh, so of its box
    assert near.sum() > 50 and (~near).sum() > 50
    np.testing.assert_allclose(g[near], e[near], atol=1e-6)
    assert np.all(g[~near] <= e[~near] + 1e-6) and np.all(g[~near] > 0.0)


@pytest.mark.timeout(180)  # one keyframe step: ~4 s on an idle core
def test_a_side_grasp_of_a_glass_holds_it_without_sinking_into_its_wall() -> None:
    # configuration 193 of the evaluation set: with the surface SDF the palm and thumb ended 1.2 mm
    # inside the 2.5 mm wall (half of it) over their whole area, 4.35 cm^3 of solid intersection
    config = generate_configurations(194)[193]
    assert config.label == "glass"
    step = grasp_keyframes(config.scene, config.grounding, KeyframeOptions())[0]
    assert step.grasp_type == "side"
    assert step.metrics.siv_cm3 <= 0.5
    assert step.metrics.contact and step.metrics.hand_object_distance_mm <= 5.0
    assert step.metrics.place_contact
