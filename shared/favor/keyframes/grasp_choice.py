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
from favor.keyframes.config import GraspConfig
from favor.schemas.scene import SceneObject

GraspType = Literal["side", "top", "pinch"]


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


@dataclass(frozen=True)
class Variation:
    """How a seeded plan departs from the canonical one (seed 0: all zero)."""

    turn: float = 0.0
    """Approach direction turned about the vertical, radians (side: around the object; top: the finger axis)."""
    height: float = 0.0
    """Side grasps: palm height offset as a fraction of the object height."""
    shift: tuple[float, float] = (0.0, 0.0)
    """Top and pinch grasps: palm offset along the reach and across it, metres."""

    @classmethod
    def of_seed(cls, seed: int, config: GraspConfig = GraspConfig()) -> Variation:
        """Seed 0 is the canonical plan; other seeds draw an approach within ``config.max_turn_deg``."""
        if seed == 0:
            return cls()
        rng = np.random.default_rng(seed)
        turn, height, du, dv = rng.uniform(-1.0, 1.0, 4)
        return cls(
            float(np.radians(config.max_turn_deg) * turn), 0.15 * float(height), (0.02 * float(du), 0.02 * float(dv))
        )


def _signed_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (radians, about +z) that turns horizontal ``a`` onto horizontal ``b``."""
    return float(np.arctan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1]))


def place_twist(
    centre: np.ndarray,
    shoulder: np.ndarray,
    T_carry: np.ndarray,
    fraction: float = 0.5,
    config: GraspConfig = GraspConfig(),
) -> float:
    """Turn (radians, about +z) of the grasp approach that splits the carry's turn with the place.

    The object is held rigidly, so the hand arrives at the place turned as the carry ``T_carry``
    ``(4, 4)`` (``T_world_object_target @ inv(T_world_object_start)``) turns the object: a hand that
    approached along the reach at the grasp arrives turned away from the reach by the object's
    turn, which the forearm and the wrist must give.  Approaching the grasp turned back by half of
    it leaves half to each keyframe (at most ``config.max_split_deg``).  The change of reach direction
    between the two points is not split: the trunk turns with the arm for that.

    ``fraction``: the share of the turn the grasp takes (0.5 by default; 1.0 — the whole turn at the
    grasp, at most ``config.max_regrasp_deg`` — is a regrasp for a place that leaves the wrist's range).
    """
    reach = np.array([centre[0] - shoulder[0], centre[1] - shoulder[1], 0.0])
    carried = T_carry[:3, :3] @ _unit(reach)
    if np.linalg.norm(reach) < 1e-6 or np.linalg.norm(carried[:2]) < 1e-6:
        return 0.0
    extra = _signed_angle(carried, reach)
    limit = np.radians(config.max_split_deg if fraction <= 0.5 else config.max_regrasp_deg)
    return float(np.clip(fraction * extra, -limit, limit))


def plan_grasp(
    obj: SceneObject,
    shoulder: np.ndarray,
    side: str,
    rng: np.random.Generator | None = None,
    jitter: float = 0.0,
    seed: int = 0,
    T_carry: np.ndarray | None = None,
    twist_fraction: float = 0.5,
    config: GraspConfig = GraspConfig(),
) -> GraspPlan:
    """Grasp plan for ``obj`` reached from the ``shoulder`` (world point) of the grasping ``side``.

    Directions follow the horizontal reach direction (shoulder to object), so an object across
    the body is approached the way an arm swings there.

    ``seed`` picks a different palm pose on the object surface (:meth:`Variation.of_seed`: the
    approach turned around a side-grasped object or the fingers turned over a top-grasped one,
    the palm higher or lower, shifted on the top), for diverse seeds.  ``T_carry`` ``(4, 4)``: the
    object's move to its target; the approach is turned by :func:`place_twist` so that the place
    needs no more wrist turn than the grasp (``twist_fraction``: the share of the turn the grasp
    takes, see :func:`place_twist`).  ``jitter`` (metres) adds
    a small random move of the palm target drawn from ``rng``.  Left-hand plans mirror the
    right-hand directions about the body's sagittal plane.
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
    var = Variation.of_seed(seed, config)
    T = None if T_carry is None else np.asarray(T_carry, dtype=np.float64)
    twist = 0.0 if T is None else place_twist(centre, shoulder, T, twist_fraction, config)
    if kind == "side":
        # palm facing medially-forward, fingers wrapping forward, thumb up
        f = _turn(f, medial * var.turn + twist)
        normal = _turn(f, medial * np.radians(60.0))
        axis = _turn(f, -medial * np.radians(30.0))
        radius = 0.5 * float(min(extents[:2]))
        height = box[0, 2] + (0.45 + var.height) * extents[2] + noise[2] * 0.5
        palm = np.array([centre[0], centre[1], height]) - normal * (radius + config.palm_gap_m)
    else:
        normal = -up
        axis = _turn(f, medial * var.turn + twist)
        top = box[1, 2]
        # over the near part of a wide object, over the centre of a small one
        near = max(0.0, 0.5 * float(abs(extents[:2] @ np.abs(f[:2]))) - 0.06)
        across = _turn(f, np.pi / 2)
        palm = centre - f * near + noise * np.array([1.0, 1.0, 0.0])
        du, dv = var.shift
        palm = palm + f * du + across * dv
        half = 0.5 * extents[:2]
        palm[:2] = np.clip(palm[:2], centre[:2] - half, centre[:2] + half)
        palm[2] = top + config.palm_gap_m + (config.pinch_lift_m if kind == "pinch" else 0.0)
    return GraspPlan(kind, palm, normal, axis, centre)


def grasp_candidates(
    obj: SceneObject,
    shoulder: np.ndarray,
    side: str,
    seed: int = 0,
    count: int = 4,
    T_carry: np.ndarray | None = None,
    twist_fraction: float = 0.5,
    config: GraspConfig = GraspConfig(),
) -> list[GraspPlan]:
    """``count`` palm-pose candidates for ``seed``: :func:`plan_grasp` with variations
    ``seed * count .. seed * count + count - 1``, so seed 0 holds the canonical plan and every
    seed its own, disjoint set (the optimizer keeps the best of a set; seeds stay diverse).
    ``T_carry``, ``twist_fraction``: the object's move to the place and the share of its turn the
    grasp takes (see :func:`plan_grasp`)."""
    return [
        plan_grasp(
            obj, shoulder, side, seed=seed * count + j, T_carry=T_carry, twist_fraction=twist_fraction, config=config
        )
        for j in range(max(count, 1))
    ]


def preshape(kind: GraspType, hand_mean: np.ndarray, side: str, config: GraspConfig = GraspConfig()) -> torch.Tensor:
    """``(15, 3)`` hand-pose offsets (added to the mean hand) for the grasp type's pre-shape."""
    mean = np.asarray(hand_mean, dtype=np.float64).reshape(30, 3)
    rows = mean[15:] if side == "right" else mean[:15]
    return torch.as_tensor(rows * config.preshape_curl(kind), dtype=torch.float32)
