"""Where the avatar stands: from ``scene.human`` or chosen facing the table.

The avatar does not walk in this version, so one floor spot must reach both the grasp and
the place point of a step.  Reach is a sphere of :attr:`KeyframeOptions.reach` around the
grasping shoulder at standing height (a forward lean adds some of it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from favor.errors import FavorError
from favor.geometry.primitives import world_aabb
from favor.schemas.scene import Scene

SHOULDER_HEIGHT = 1.38
"""Shoulder joint height of the default body standing, metres."""
SHOULDER_OFFSET = 0.16
"""Shoulder joint to the body's midline, metres."""
CLEARANCE = 0.2
"""Pelvis to the table edge when the spot is chosen, metres (toes just clear the edge)."""


@dataclass(frozen=True)
class StandingSpot:
    """A floor position of the pelvis and the facing yaw (radians about z, 0 = +x), world frame."""

    x: float
    y: float
    yaw: float
    chosen: bool
    """True when the service chose it (no ``scene.human``)."""

    @property
    def forward(self) -> np.ndarray:
        return np.array([math.cos(self.yaw), math.sin(self.yaw), 0.0])

    @property
    def right(self) -> np.ndarray:
        """The body's right, horizontal unit vector."""
        return np.array([math.sin(self.yaw), -math.cos(self.yaw), 0.0])

    def shoulder(self, side: str) -> np.ndarray:
        sign = 1.0 if side == "right" else -1.0
        return np.array([self.x, self.y, SHOULDER_HEIGHT]) + sign * SHOULDER_OFFSET * self.right

    def reach_distance(self, point: Sequence[float] | np.ndarray, side: str) -> float:
        return float(np.linalg.norm(np.asarray(point, dtype=np.float64) - self.shoulder(side)))


def unreachable(detail: str, **extra: object) -> FavorError:
    return FavorError("unreachable", detail, 422, "Unreachable", extra=dict(extra))


def _support_under(scene: Scene, point: np.ndarray) -> np.ndarray | None:
    """World AABB of the highest static object whose footprint holds ``point`` and whose top is below it."""
    best: np.ndarray | None = None
    for obj in scene.objects:
        if not obj.static:
            continue
        box = world_aabb(obj)
        inside = box[0, 0] - 1e-3 <= point[0] <= box[1, 0] + 1e-3 and box[0, 1] - 1e-3 <= point[1] <= box[1, 1] + 1e-3
        if inside and box[1, 2] <= point[2] + 0.05 and (best is None or box[1, 2] > best[1, 2]):
            best = box
    return best


def _best_side(point: np.ndarray, side: str) -> str:
    return side if side in ("right", "left") else "right"


def candidate_spots(scene: Scene, points: Sequence[np.ndarray]) -> list[StandingSpot]:
    """Spots in front of each side of the table under the first point, facing the table, nearest first."""
    target = np.mean(np.asarray(points, dtype=np.float64), axis=0)
    box = _support_under(scene, np.asarray(points[0], dtype=np.float64))
    if box is None:
        box = np.stack([target - 0.05, target + 0.05])
    lo, hi = box[0], box[1]
    spots: list[StandingSpot] = []
    for axis in (0, 1):
        other = 1 - axis
        for sign in (-1.0, 1.0):
            edge = hi[axis] if sign > 0 else lo[axis]
            pos = np.zeros(2)
            pos[axis] = edge + sign * CLEARANCE
            pos[other] = (
                float(np.clip(target[other], lo[other] + 0.1, hi[other] - 0.1))
                if hi[other] - lo[other] > 0.2
                else target[other]
            )
            # face straight at the table edge (perpendicular), the way people stand at a counter
            facing = np.zeros(2)
            facing[axis] = -sign
            spots.append(StandingSpot(float(pos[0]), float(pos[1]), math.atan2(facing[1], facing[0]), True))
    spots.sort(key=lambda s: float(np.linalg.norm(np.array([s.x, s.y]) - target[:2])))
    return spots


def _blocked(scene: Scene, spot: StandingSpot) -> bool:
    """Whether a static object occupies the body's footprint (a 0.4 x 0.3 m box about the pelvis)."""
    for obj in scene.objects:
        if not obj.static:
            continue
        box = world_aabb(obj)
        if box[0, 2] > 1.5:
            continue
        c = np.array([spot.x, spot.y])
        m = CLEARANCE - 0.02
        if box[0, 0] - m < c[0] < box[1, 0] + m and box[0, 1] - m < c[1] < box[1, 1] + m:
            return True
    return False


def advance_to_table(scene: Scene, spot: StandingSpot, step: float = 0.02, limit: float = 1.5) -> StandingSpot:
    """The spot moved straight ahead (same yaw) until the body's footprint would touch a static object.

    ``scene.human`` is where the avatar starts; when that is too far from the table to reach the
    object, it steps up to the table edge first (a straight step the in-betweening walks).
    """
    last = spot
    for k in range(1, int(limit / step) + 1):
        moved = StandingSpot(
            spot.x + k * step * spot.forward[0], spot.y + k * step * spot.forward[1], spot.yaw, spot.chosen
        )
        if _blocked(scene, moved):
            break
        last = moved
    return last


def choose_standing_spot(
    scene: Scene, points: Sequence[np.ndarray], side: str, reach: float
) -> tuple[StandingSpot, str]:
    """The standing spot and the grasping side for a step whose grasp and place points are ``points``.

    Args:
        scene: the scene (``scene.human`` fixes the spot when present).
        points: ``(3,)`` world points the hand must reach (object centres at grasp and place).
        side: ``right``, ``left`` or ``auto`` (the side whose shoulder is nearer the farther of the points).
        reach: metres from the shoulder.

    Raises:
        FavorError ``unreachable`` when no candidate spot reaches every point.
    """
    pts = [np.asarray(p, dtype=np.float64) for p in points]
    if scene.human is not None:
        given = StandingSpot(
            float(scene.human.position[0]), float(scene.human.position[1]), float(scene.human.yaw), False
        )
        spots = [given, advance_to_table(scene, given)]
    else:
        spots = [s for s in candidate_spots(scene, pts) if not _blocked(scene, s)]
    for spot in spots:
        sides = (
            [side]
            if side in ("right", "left")
            else sorted(("right", "left"), key=lambda s: max(spot.reach_distance(p, s) for p in pts))
        )
        for s in sides:
            if all(spot.reach_distance(p, s) <= reach for p in pts):
                return spot, s
    far = min((max(sp.reach_distance(p, _best_side(p, side)) for p in pts) for sp in spots), default=float("inf"))
    raise unreachable(
        f"no standing spot reaches the object: the nearest is {far:.2f} m from the shoulder, "
        f"the reach is {reach:.2f} m",
        reach_m=reach,
    )
