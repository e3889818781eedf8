"""Choose a grasp from the object's geometry: side, top or pinch, with a palm target and a pre-shape.

- ``side``: upright, slender objects (bottles, cans, glasses): the palm against the object's side
  at 45 % of its height, fingers wrapping forward, thumb up.
- ``top``: low or wide objects (bowls, boxes, plates): the palm above the near half of the top,
  palm down, fingers pointing away from the body.
- ``pinch``: small objects (flat and under 8 cm across, or under 5 cm overall: spoons, phones): a top
  approach with the palm higher, so the fingertips close on the object.

The palm frame is the wrist joint's frame: its *normal* is the model's palmar direction and its
*axis* points from the wrist to the middle knuckle.  Targets are world frame, metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from favor.geometry.primitives import world_aabb
from favor.schemas.scene import SceneObject

GraspType = Literal["side", "top", "pinch"]
PALM_GAP = 0.006
"""Palm centre to the object surface at the target, metres (the palm's soft thickness)."""
PINCH_LIFT = 0.035
"""Extra height of the palm over a pinched object, metres."""
PRESHAPE_CURL = {"side": 0.35, "top": 0.2, "pinch": 0.5}
"""Pre-shape: the model's mean hand scaled by ``1 + curl`` (the mean hand is a relaxed, half-closed hand)."""


@dataclass(frozen=True)
class GraspPlan:
    """What the optimizer aims for before contact takes over (world frame)."""

    type: GraspType
    palm_position: np.ndarray
    """``(3,)`` metres: target of the palm centre."""
    palm_normal: np.ndarray
    """``(3,)`` unit: the palm faces this way (into the object)."""
    hand_axis: np.ndarray
    """``(3,)`` unit: wrist to middle knuckle."""
    object_centre: np.ndarray
    """``(3,)`` metres: centre of the object's bounds (gaze target)."""


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def classify(extents: np.ndarray) -> GraspType:
    """Grasp type from world bounds extents ``(3,)`` (x, y, z metres)."""
    width, depth, height = float(max(extents[:2])), float(min(extents[:2])), float(extents[2])
    if (depth < 0.08 and height < 0.03) or max(width, height) < 0.05:
        return "pinch"
    if height >= 1.3 * width and width <= 0.11:
        return "side"
    return "top"


def _turn(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], 0.0])


def plan_grasp(
    obj: SceneObject, shoulder: np.ndarray, side: str, rng: np.random.Generator | None = None, jitter: float = 0.0
) -> GraspPlan:
    """Grasp plan for ``obj`` reached from the ``shoulder`` (world point) of the grasping ``side``.

    Directions follow the horizontal reach direction (shoulder to object), so an object across
    the body is approached the way an arm swings there.

    ``jitter`` (metres) moves the palm target at random along the object, for diverse seeds.
    Left-hand plans mirror the right-hand directions about the body's sagittal plane.
    """
    box = world_aabb(obj)
    extents = box[1] - box[0]
    centre = (box[0] + box[1]) / 2
    f = _unit(np.array([centre[0] - shoulder[0], centre[1] - shoulder[1], 0.0]))
    up = np.array([0.0, 0.0, 1.0])
    kind = classify(extents)
    # medial (toward the body's midline) is left of the reach for a right hand
    medial = 1.0 if side == "right" else -1.0
    noise = rng.uniform(-1.0, 1.0, 3) * jitter if rng is not None and jitter > 0 else np.zeros(3)
    if kind == "side":
        # palm facing medially-forward, fingers wrapping forward, thumb up
        normal = _turn(f, medial * np.radians(60.0))
        axis = _turn(f, -medial * np.radians(30.0))
        radius = 0.5 * float(min(extents[:2]))
        height = box[0, 2] + 0.45 * extents[2] + noise[2] * 0.5
        palm = np.array([centre[0], centre[1], height]) - normal * (radius + PALM_GAP)
    else:
        normal = -up
        axis = f
        top = box[1, 2]
        # over the near part of a wide object, over the centre of a small one
        near = max(0.0, 0.5 * float(abs(extents[:2] @ np.abs(f[:2]))) - 0.06)
        palm = centre - f * near + noise * np.array([1.0, 1.0, 0.0])
        palm[2] = top + PALM_GAP + (PINCH_LIFT if kind == "pinch" else 0.0)
    return GraspPlan(kind, palm, normal, axis, centre)


def preshape(kind: GraspType, hand_mean: np.ndarray, side: str) -> torch.Tensor:
    """``(15, 3)`` hand-pose offsets (added to the mean hand) for the grasp type's pre-shape."""
    mean = np.asarray(hand_mean, dtype=np.float64).reshape(30, 3)
    rows = mean[15:] if side == "right" else mean[:15]
    return torch.as_tensor(rows * PRESHAPE_CURL[kind], dtype=torch.float32)
