"""How far the place keyframe's wrist is from what a rigid carry asks of it (issue 16 item 4).

The object is held rigidly, so the place wrist must take the grasp's hand-to-object transform to
the target: when the target turns a non-symmetric object (a mug's handle, a book, a banana), the
grasp's approach decides whether that wrist is one the arm can give.  Two numbers per step:

- ``follow_deg``: the place's rotation misfit inside the joint limits — how far the trunk, arm and
  wrist, kept in their ranges and out of the static objects, stay from the held wrist rotation
  (``place_rotation_deg`` of :func:`favor.keyframes.optimize.follow_wrist`); the wrist rotation is
  then set exactly, so the wrist leaves its range by about this much;
- ``out_of_range_deg``: how far the final place wrist's axis-angle is outside the anatomical box
  (:mod:`favor.body.limits`), the largest component, degrees;

and ``position_mm``, the place wrist's distance from its held position.  :func:`turned_steps`
picks the steps that turn the moved object (after the symmetry that turns it least), and
:func:`measure_step` solves one and reads the numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from favor.body import SMPLX_JOINT_NAMES, BodyModel
from favor.body.limits import absolute_full_pose
from favor.geometry.symmetry import least_turn
from favor.geometry.transforms import T_from_pose
from favor.keyframes.solve import StepKeyframes

TURNED_DEG = 10.0
"""A step counts as turning the object when its target is turned more than this about the vertical (degrees)."""


@dataclass(frozen=True)
class WristMisfit:
    """The place wrist of one solved step (see the module docstring)."""

    follow_deg: float
    out_of_range_deg: float
    position_mm: float
    turn_deg: float
    """The object's turn from its start to its target about the vertical (after :func:`least_turn`), degrees."""
    regrasps: int = 0
    """Grasps solved again because the first one's place left the wrist's range (``options.regrasp``)."""


def yaw_turn_deg(shape: Any, start: tuple[list[float], list[float]], target: tuple[list[float], list[float]]) -> float:
    """Turn about the vertical (degrees, 0..180) from ``start`` to ``target`` poses ``(position, wxyz)``."""
    T0 = T_from_pose(*start)
    T1 = least_turn(shape, T0, T_from_pose(*target))
    R = T1[:3, :3] @ T0[:3, :3].T
    return abs(math.degrees(math.atan2(R[1, 0], R[0, 0])))


def out_of_range_deg(model: BodyModel, step: StepKeyframes) -> float:
    """Largest component (degrees) by which the place keyframe's grasping wrist is outside its range."""
    j = SMPLX_JOINT_NAMES.index(f"{step.hand}_wrist")
    with torch.no_grad():
        pose = absolute_full_pose(step.place, model.hand_mean)
        excess = model.joint_limits.excess(pose.double())
    return math.degrees(float(excess[0, j].max()))


def measure_step(model: BodyModel, step: StepKeyframes, turn_deg: float) -> WristMisfit:
    """The wrist misfit of a solved step."""
    terms = step.place_solution.terms
    return WristMisfit(
        follow_deg=float(terms.get("place_rotation_deg", 0.0)),
        out_of_range_deg=out_of_range_deg(model, step),
        position_mm=float(terms.get("place_position_mm", 0.0)),
        turn_deg=turn_deg,
        regrasps=int(step.place_solution.terms.get("regrasps", 0.0)),
    )


def distribution(values: list[float]) -> dict[str, float]:
    """``{"p50", "p90", "max", "n"}`` of ``values`` (zeros when empty)."""
    if not values:
        return {"p50": 0.0, "p90": 0.0, "max": 0.0, "n": 0}
    a = np.asarray(values, dtype=np.float64)
    return {
        "p50": round(float(np.percentile(a, 50)), 2),
        "p90": round(float(np.percentile(a, 90)), 2),
        "max": round(float(a.max()), 2),
        "n": len(values),
    }


__all__ = ["TURNED_DEG", "WristMisfit", "distribution", "measure_step", "out_of_range_deg", "yaw_turn_deg"]
