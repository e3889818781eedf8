"""Grasp refine (eq. 1-3 on the grasp frame) and the hand binding between grasp and release."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from favor.body import get_body_model, standing_at
from favor.capture.refine import grasp_pairs, refine_and_bind, refine_grasp, wrist_transforms
from favor.capture.types import CaptureEvent, TrackedObject
from favor.geometry.transforms import invert_T

pytestmark = pytest.mark.unit
FRAMES = 8


@pytest.fixture(scope="module")
def setup():
    body = get_body_model("mannequin")
    params = standing_at(body, None, 0.0, 0.0, 0.0).index([0] * FRAMES).clone()
    params.transl[:, 0] += torch.linspace(0.0, 0.3, FRAMES)  # the body (and the hand) moves 30 cm
    palm = body.regions.right_hand.anchor_vertices
    with torch.no_grad():
        centre = body.forward_vertices(params.index(2), palm).vertices[0].double().mean(dim=0).numpy()
    poses = np.tile(np.eye(4), (FRAMES, 1, 1))
    poses[:, :3, 3] = centre - np.array([0.0, 0.0, 0.05])  # a box around the palm: the hand is inside it
    box = TrackedObject("box", {"type": "box", "size": [0.08, 0.08, 0.1]}, poses, ("a", "b", "c"), 1.0)
    return body, params, box


def test_refine_reduces_penetration(setup):
    body, params, box = setup
    _, info = refine_grasp(body, params, "right", box, 2)
    assert info.depth_before_mm > 1.0
    assert info.depth_after_mm < info.depth_before_mm


def test_object_is_bound_to_the_wrist_from_grasp_to_release(setup):
    body, params, box = setup
    events = [CaptureEvent(2, "grasp", "box", "right"), CaptureEvent(6, "release", "box", "right")]
    assert grasp_pairs(events) == [(events[0], events[1])]
    new_params, (bound,), infos = refine_and_bind(body, params, [box], events)
    assert len(infos) == 1
    wrist = wrist_transforms(body, new_params, "right")
    rel = [invert_T(wrist[t]) @ bound.poses[t] for t in range(2, 7)]
    assert all(np.allclose(r, rel[0], atol=1e-5) for r in rel)
    assert np.allclose(bound.poses[2], box.poses[2], atol=1e-6)  # the grasp frame keeps the tracked pose
    assert bound.poses[6, 0, 3] - box.poses[6, 0, 3] == pytest.approx(0.3 * 4 / 7, abs=1e-3)  # carried along
    assert np.allclose(bound.poses[:2], box.poses[:2]) and np.allclose(bound.poses[7], box.poses[7])
    assert np.allclose(box.poses[6], setup[2].poses[6])  # the input is untouched


def test_a_grasp_without_release_binds_nothing():
    events = [CaptureEvent(2, "grasp", "box", "right"), CaptureEvent(6, "release", "box", "left")]
    assert grasp_pairs(events) == []
