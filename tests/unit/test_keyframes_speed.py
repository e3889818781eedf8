"""What made the keyframe optimizer faster keeps its results: a posed vertex subset is the same skin,
a continued Adam run is one run, the refine's learning rate warms up, and a place the trunk and arm
can hold is solved without moving the legs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from favor.body import get_body_model, standing_at
from favor.geometry.sdf import PrimitiveSet
from favor.keyframes import closing
from favor.keyframes.config import KeyframeOptions
from favor.keyframes.optimize import Scenery, _adam, follow_wrist, wrist_pose

pytestmark = pytest.mark.unit


def test_a_posed_vertex_subset_is_the_same_skin_and_gradient() -> None:
    model = get_body_model()
    params = standing_at(model, None, 0.3, -0.2, 0.7).index([0, 0])
    generator = torch.Generator().manual_seed(0)
    params.body_pose.data += 0.2 * torch.randn(params.body_pose.shape, generator=generator)
    params.right_hand_pose.data += 0.2 * torch.randn(params.right_hand_pose.shape, generator=generator)
    ids = np.array([24255, 3, 5000, 3, 12000])  # any order, repeats allowed
    grads = []
    for subset in (False, True):
        params.body_pose.grad = None
        params.body_pose.requires_grad_(True)
        out = model.forward_vertices(params, ids) if subset else model(params)
        vertices = out.vertices if subset else out.vertices[:, torch.as_tensor(ids)]
        (vertices.square().sum() + out.joints.sum()).backward()
        grads.append((vertices.detach(), params.body_pose.grad.clone()))
    assert torch.equal(grads[0][0], grads[1][0])
    assert torch.allclose(grads[0][1], grads[1][1], atol=1e-6)


def _quadratic(x: torch.Tensor):  # type: ignore[no-untyped-def]
    def objective() -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        loss = ((x - torch.tensor([3.0, -1.0])) * torch.tensor([1.0, 10.0])).square().sum()
        return loss, {"loss": loss}

    return objective


def test_a_continued_adam_run_is_one_run() -> None:
    """The reach's best candidate goes on with the ranking run's moments: no second first-step kick."""
    options = KeyframeOptions(min_iters=100)
    whole = torch.tensor([0.0, 0.0], requires_grad=True)
    _adam([([whole], 0.1)], _quadratic(whole), 10, options)
    parts = torch.tensor([0.0, 0.0], requires_grad=True)
    moments: list[dict[str, torch.Tensor]] = []
    _adam([([parts], 0.1)], _quadratic(parts), 5, options, moments=moments)
    _adam([([parts], 0.1)], _quadratic(parts), 5, options, moments=moments)
    assert torch.allclose(whole, parts, atol=1e-6)
    fresh = torch.tensor([0.0, 0.0], requires_grad=True)
    _adam([([fresh], 0.1)], _quadratic(fresh), 5, options)
    _adam([([fresh], 0.1)], _quadratic(fresh), 5, options)
    assert not torch.allclose(whole, fresh, atol=1e-3)  # a restart is not the same run


def test_the_refine_learning_rate_warms_up() -> None:
    """Adam's first step moves every parameter by the full rate; the refine's starts at a fifth of it."""
    x = torch.tensor([0.0, 0.0], requires_grad=True)
    _adam([([x], 0.1)], _quadratic(x), 1, KeyframeOptions(), warmup=5)
    assert torch.allclose(x.detach().abs(), torch.tensor([0.02, 0.02]), atol=1e-6)


def test_a_place_the_trunk_and_arm_can_hold_leaves_the_legs_where_they_were() -> None:
    model = get_body_model()
    rest = standing_at(model, None, 0.0, 0.0, 0.0)
    target = wrist_pose(model, rest, "right")
    target[:3, 3] += [0.35, -0.05, 0.25]
    start, _ = closing.move_wrist(model, rest, target[:3, 3], "right", steps=30)
    T = wrist_pose(model, start, "right")
    T[:3, 3] += [0.03, 0.04, -0.02]  # a few centimetres on: the arm reaches it
    gaze = torch.as_tensor(T[:3, 3], dtype=torch.float32)
    solution = follow_wrist(model, rest, start, T, Scenery(PrimitiveSet([]), gaze), KeyframeOptions())
    assert solution.terms["place_position_mm"] < 1.0
    assert solution.iterations < 40  # least-squares evaluations, no Adam round (100 iterations)
    for name in ("transl", "global_orient"):
        assert torch.equal(getattr(solution.params, name), getattr(start, name))
    legs = [0, 1, 3, 4, 6, 7, 9, 10]  # hips, knees, ankles, feet rows of body_pose
    assert torch.equal(solution.params.body_pose[0, legs], start.body_pose[0, legs])


def test_hand_surface_samples_see_a_face_cutting_into_an_object_with_its_vertices_outside() -> None:
    """The palm's faces are up to 2 cm across: a convex object bulges into a face's middle unseen by
    the vertices (a vase under a top grasp: 15 cm^3 of solid intersection with no vertex 2 mm deep)."""
    from favor.geometry.sdf import Primitive

    model = get_body_model()
    surface = closing.HandSurface.of(model, "right")
    with torch.no_grad():
        posed = model.forward_vertices(standing_at(model, None, 0.0, 0.0, 0.0), surface.vertices).vertices[0]
    rows = surface.corners
    corners = posed[rows]  # (P, 3, 3)
    longest = (corners - corners[:, [1, 2, 0]]).norm(dim=2).max(dim=1).values
    k = int(torch.argmax(longest))
    a, b, c = corners[k].double().numpy()
    centre = (a + b + c) / 3
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal)
    radius = 0.004
    T = np.eye(4)
    T[:3, 3] = centre - (radius - 0.001) * normal  # the face's middle 1 mm inside a 4 mm ball
    ball = PrimitiveSet([Primitive("sphere", T, (radius,), "ball")])
    assert float(ball(posed).min()) > 0.0  # every vertex outside
    assert float(ball(surface.points(posed)).min()) < -0.0005
