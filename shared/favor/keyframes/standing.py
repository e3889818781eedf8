"""Where the avatar stands: from ``scene.human`` or chosen facing a table side.

A step is taken from one floor spot that reaches both its grasp and its place point when there is
one; otherwise the avatar grasps from one spot and carries the object to another
(:func:`favor.keyframes.solve.carry_spots`).  :class:`ReachModel` says what a spot reaches: the grasping shoulder swept
by a forward bend at the hips (deeper over a low support), plus the arm.

``scene.human`` is where the avatar *starts* (docs/contracts.md#scene).  The step is taken from the reachable
spot cheapest to get to from there: walking (the start itself costs nothing, the spot straight
ahead at the table edge, or any spot along a side of the supports) plus bending forward, so a
far object is reached by stepping up to the table or around it rather than by a deep bow.  The
step's start keyframe stands at that spot (the in-between motion walks there from ``scene.human``,
:mod:`favor.motion.walk`).  A later step starts where the previous one stood.  Without ``scene.human`` the spot
needing the least bend wins.  No spot reaches -> ``unreachable``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from favor.errors import FavorError
from favor.geometry.primitives import world_aabb
from favor.schemas.scene import Scene
from favor.units import Degrees, Metres, Radians

SHOULDER_HEIGHT = 1.38
"""Shoulder joint height of the default body standing, metres."""
SHOULDER_OFFSET = 0.16
"""Shoulder joint to the body's midline, metres."""
HIP_HEIGHT = 0.9
"""Height of the forward bend's pivot (between the hip joints and the pelvis joint), metres."""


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


@dataclass(frozen=True)
class SpotSearch:
    """Which standing spots are tried and how they are ranked (``KeyframeOptions.spots``)."""

    clearance_m: Metres = 0.2
    """Pelvis to the table edge when the spot is chosen (toes just clear the edge); the body's half-width
    in the footprint test is this less 2 cm."""
    edge_step_m: Metres = 0.1
    """Spacing of the candidate spots along a table side."""
    yaw_turns_rad: tuple[Radians, ...] = (0.0, 0.4, -0.4)
    """Candidate facings relative to square-on to the side (people also stand at an angle)."""
    turn_cost_m: Metres = 0.3
    """Walking-distance equivalent of turning one radian when ordering spots by distance."""
    sidestep_factor: float = 2.0
    """A step sideways (relative to the start's facing) counts this many times its length."""
    lean_cost_m: Metres = 1.0
    """Walking-distance equivalent of bending one radian forward (a 0.3 m step beats a 17 degree bow)."""
    nearness_cost: float = 0.1
    """Without a start spot: cost per metre between the pelvis and the points (a tie-break among easy spots)."""
    alternative_m: Metres = 0.2
    """:func:`ranked_standing_spots` lists spots at least this far (floor) from every cheaper one."""


@dataclass(frozen=True)
class ReachModel:
    """What a body standing at a spot reaches with its palm (metres, radians).

    The shoulder follows a forward bend of the trunk about a pivot at :data:`HIP_HEIGHT` by up to
    ``max_lean`` (the hips going back by ``hip_shift_m`` x sin(lean) to keep the balance), and the
    palm reaches ``arm_m`` from the shoulder.  A bend over a support is limited by the support's
    top: ``max_lean_low_deg`` at or below ``low_top_m``, ``max_lean_high_deg`` at or above ``high_top_m``,
    linear between.  Calibrated against the optimizer (``docs/keyframes.md``): from the pelvis it
    reaches ~0.89 m forward at 0.5 m height (coffee table; the optimizer keeps contact to 0.8 m
    and loses the feet at 0.95 m) and ~0.95 m at counter and desk heights (the optimizer keeps
    contact at 0.95 m).
    """

    arm_m: Metres = 0.65
    """The palm's reach from the shoulder."""
    max_lean_low_deg: Degrees = 90.0
    """Deepest forward bend over a support at or below ``low_top_m``."""
    max_lean_high_deg: Degrees = 60.0
    """Deepest forward bend over a support at or above ``high_top_m``."""
    low_top_m: Metres = 0.55
    """Support top height at and below which ``max_lean_low_deg`` holds."""
    high_top_m: Metres = 0.85
    """Support top height at and above which ``max_lean_high_deg`` holds."""
    hip_shift_m: Metres = 0.1
    """The hips go back by this times sin(lean) as the trunk bends (the balance)."""

    def max_lean(self, support_top: float) -> float:
        t = float(np.clip((support_top - self.low_top_m) / (self.high_top_m - self.low_top_m), 0.0, 1.0))
        low, high = math.radians(self.max_lean_low_deg), math.radians(self.max_lean_high_deg)
        return low + t * (high - low)

    def lean_needed(self, spot: StandingSpot, point: np.ndarray, side: str, support_top: float) -> float:
        """The smallest forward bend (radians) at which ``point`` is within ``arm_m`` of the shoulder; inf if none."""
        leans = np.linspace(0.0, self.max_lean(support_top), 31)
        shoulders = self.shoulders(spot, side, leans)
        ok = np.flatnonzero(np.linalg.norm(shoulders - np.asarray(point, dtype=np.float64), axis=1) <= self.arm_m)
        return float(leans[ok[0]]) if ok.size else float("inf")

    def shoulders(self, spot: StandingSpot, side: str, leans: np.ndarray) -> np.ndarray:
        """``(N, 3)`` world shoulder positions of ``side`` bent forward by ``leans`` ``(N,)`` radians."""
        sign = 1.0 if side == "right" else -1.0
        rise = SHOULDER_HEIGHT - HIP_HEIGHT
        forward = -self.hip_shift_m * np.sin(leans) + rise * np.sin(leans)
        up = HIP_HEIGHT + rise * np.cos(leans)
        base = np.array([spot.x, spot.y, 0.0]) + sign * SHOULDER_OFFSET * spot.right
        return base + forward[:, None] * spot.forward + up[:, None] * np.array([0.0, 0.0, 1.0])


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


def _support_top(scene: Scene, point: np.ndarray) -> float:
    box = _support_under(scene, point)
    return float(box[1, 2]) if box is not None else float(point[2])


def _supports(scene: Scene, points: Sequence[np.ndarray]) -> list[np.ndarray]:
    """World AABBs of the supports under the points (every static object's when none is under one)."""
    boxes: list[np.ndarray] = []
    for p in points:
        box = _support_under(scene, p)
        if box is not None and not any(np.allclose(box, b) for b in boxes):
            boxes.append(box)
    if not boxes:
        boxes = [world_aabb(o) for o in scene.objects if o.static and world_aabb(o)[0, 2] < 0.3]
    return boxes


def candidate_spots(
    scene: Scene, points: Sequence[np.ndarray], search: SpotSearch = SpotSearch()
) -> list[StandingSpot]:
    """Spots along every side of the supports under the points, facing the side (and turned a little).

    Pelvis ``search.clearance_m`` from the edge, every ``search.edge_step_m`` along it; unordered.
    """
    spots: list[StandingSpot] = []
    for box in _supports(scene, points):
        lo, hi = box[0], box[1]
        for axis in (0, 1):
            other = 1 - axis
            along = np.arange(lo[other], hi[other] + 1e-9, search.edge_step_m)
            along = np.unique(np.concatenate([along, [hi[other], 0.5 * (lo[other] + hi[other])]]))
            for sign in (-1.0, 1.0):
                edge = hi[axis] if sign > 0 else lo[axis]
                facing = np.zeros(2)
                facing[axis] = -sign
                square = math.atan2(facing[1], facing[0])
                for a in along:
                    pos = np.zeros(2)
                    pos[axis] = edge + sign * search.clearance_m
                    pos[other] = a
                    for turn in search.yaw_turns_rad:
                        spots.append(StandingSpot(float(pos[0]), float(pos[1]), square + turn, True))
    return spots


def _footprints(scene: Scene, search: SpotSearch = SpotSearch()) -> np.ndarray:
    """``(K, 4)`` ``[x_min, x_max, y_min, y_max]`` of the static objects below 1.5 m, grown by the body's
    half-width (``search.clearance_m - 0.02``): a pelvis strictly inside one is blocked."""
    m = search.clearance_m - 0.02
    rows = []
    for obj in scene.objects:
        if not obj.static:
            continue
        box = world_aabb(obj)
        if box[0, 2] > 1.5:
            continue
        rows.append([box[0, 0] - m, box[1, 0] + m, box[0, 1] - m, box[1, 1] + m])
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


def _blocked(scene: Scene, spot: StandingSpot, footprints: np.ndarray | None = None) -> bool:
    """Whether a static object occupies the body's footprint (a box of +-0.18 m about the pelvis).

    ``footprints``: :func:`_footprints` of ``scene``, when the caller tests many spots.
    """
    f = _footprints(scene) if footprints is None else footprints
    inside = (f[:, 0] < spot.x) & (spot.x < f[:, 1]) & (f[:, 2] < spot.y) & (spot.y < f[:, 3])
    return bool(inside.any())


def advance_to_table(
    scene: Scene, spot: StandingSpot, step: float = 0.02, limit: float = 1.5, search: SpotSearch = SpotSearch()
) -> StandingSpot:
    """The spot moved straight ahead (same yaw) until the body's footprint would touch a static object.

    ``scene.human`` is where the avatar starts; when that is too far from the table to reach the
    object, it steps up to the table edge first (a straight step the in-betweening walks).
    """
    last = spot
    footprints = _footprints(scene, search)
    for k in range(1, int(limit / step) + 1):
        moved = StandingSpot(
            spot.x + k * step * spot.forward[0], spot.y + k * step * spot.forward[1], spot.yaw, spot.chosen
        )
        if _blocked(scene, moved, footprints):
            break
        last = moved
    return last


def _turn(a: float, b: float) -> float:
    return abs(math.remainder(a - b, math.tau))


def _walk(a: StandingSpot, b: StandingSpot, search: SpotSearch) -> float:
    """Walking-distance order of going from ``a`` to ``b``: floor distance (sideways counts double) plus turning."""
    d = np.array([b.x - a.x, b.y - a.y, 0.0])
    ahead, sideways = float(d @ a.forward), float(d @ a.right)
    return math.hypot(ahead, search.sidestep_factor * sideways) + search.turn_cost_m * _turn(a.yaw, b.yaw)


def _sides(side: str) -> list[str]:
    return [side] if side in ("right", "left") else ["right", "left"]


def choose_standing_spot(
    scene: Scene,
    points: Sequence[np.ndarray],
    side: str,
    reach: ReachModel | None = None,
    *,
    start: StandingSpot | None = None,
    spots: SpotSearch | None = None,
) -> tuple[StandingSpot, str]:
    """The cheapest of :func:`ranked_standing_spots` (raises ``unreachable`` when there is none)."""
    return ranked_standing_spots(scene, points, side, reach, start=start, spots=spots)[0]


def ranked_standing_spots(
    scene: Scene,
    points: Sequence[np.ndarray],
    side: str,
    reach: ReachModel | None = None,
    *,
    start: StandingSpot | None = None,
    spots: SpotSearch | None = None,
) -> list[tuple[StandingSpot, str]]:
    """Standing spots and grasping sides for a step whose grasp and place points are ``points``, cheapest first.

    The first is the step's spot; the others are alternatives for when the optimizer cannot
    finish from it (each at least ``spots.alternative_m`` from every cheaper one).

    Args:
        scene: the scene; ``scene.human`` is where the avatar starts unless ``start`` says otherwise.
        points: ``(3,)`` world points the hand must reach (object centres at grasp and place).
        side: ``right``, ``left`` or ``auto`` (the side needing the smaller bend; the nearer shoulder on a tie).
        reach: what a spot reaches (:class:`ReachModel` by default).
        start: where the avatar stands before the step (a previous step's spot); ``scene.human`` when None.
        spots: which spots are tried and how they are ranked (:class:`SpotSearch` by default).

    Among the spots that reach (the start itself, the start moved straight ahead to the table edge,
    the candidates along every support side), the cheapest: walking distance from the start
    (turns included) plus ``spots.lean_cost_m`` per radian of forward bend; without any start, the
    bend plus a small cost of distance to the points.  Spots whose footprint a static object
    occupies are skipped.

    Raises:
        FavorError ``unreachable`` when no spot reaches every point.
    """
    model = reach or ReachModel()
    search = spots or SpotSearch()
    pts = [np.asarray(p, dtype=np.float64) for p in points]
    tops = [_support_top(scene, p) for p in pts]
    if start is None and scene.human is not None:
        start = StandingSpot(
            float(scene.human.position[0]), float(scene.human.position[1]), float(scene.human.yaw), False
        )

    def effort(spot: StandingSpot, s: str) -> float:
        return max(model.lean_needed(spot, p, s, top) for p, top in zip(pts, tops, strict=True))

    def best_side(spot: StandingSpot) -> tuple[float, str]:
        options = [(effort(spot, s), max(spot.reach_distance(p, s) for p in pts), s) for s in _sides(side)]
        e, _, s = min(options)
        return e, s

    footprints = _footprints(scene, search)
    candidates = [s for s in candidate_spots(scene, pts, search) if not _blocked(scene, s, footprints)]
    centre = np.mean(pts, axis=0)
    ordered = ([start, advance_to_table(scene, start, search=search)] if start is not None else []) + candidates
    scored: list[tuple[float, int, StandingSpot, str]] = []
    for k, spot in enumerate(ordered):
        e, s = best_side(spot)
        if not math.isfinite(e):
            continue
        if start is not None:
            cost = _walk(start, spot, search) + search.lean_cost_m * e
        else:
            cost = search.lean_cost_m * e + search.nearness_cost * math.hypot(spot.x - centre[0], spot.y - centre[1])
        scored.append((cost, k, spot, s))
    # the first spot of the cheapest cost (within 1e-9) leads, in candidate order: the start, then
    # the start at the table edge, then the candidates
    first = None
    for c in scored:
        if first is None or c[0] < first[0] - 1e-9:
            first = c
    scored.sort(key=lambda c: (c is not first, c[0], c[1]))
    ranked: list[tuple[StandingSpot, str]] = []
    for _, _, spot, s in scored:
        if all(math.hypot(spot.x - o.x, spot.y - o.y) >= search.alternative_m for o, _ in ranked):
            ranked.append((spot, s))
    if ranked:
        return ranked
    tried = [start] if start is not None else []
    tried += candidates
    far = min((max(sp.reach_distance(p, s) for p in pts) for sp in tried for s in _sides(side)), default=float("inf"))
    raise unreachable(
        f"no standing spot reaches the object: from the best of {len(tried)} spots a point is {far:.2f} m "
        f"from the shoulder; a standing body reaches {model.arm_m:.2f} m from the shoulder bent forward by at most "
        f"{math.degrees(model.max_lean(min(tops))):.0f} degrees",
        reach_m=model.arm_m,
    )
