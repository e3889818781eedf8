"""Target poses for every relation of docs/contracts.md#relations: candidates, constraints, the naturalness score.

For one step the solver (1) picks the surface the object will rest on (the
reference's top for ``on``, its floor for ``in``, the reference's support for
``next_to`` / ``left_of`` / … , the named support for ``at``), (2) lays a grid
of candidate origins (rings at increasing gaps around the reference for the
side relations) for the object's current yaw and a quarter turn, (3) keeps the
candidates that are collision-free with :attr:`clearance_m` to every other
object, statically stable (centre of mass over the surface, 5 mm inside its
edge), contained where the relation asks for it, satisfy the relation's gap and
direction limits, and are reachable from a standing spot, (4) sorts them by
:func:`score` and (5) confirms the best with the physics check.

Score (lower is better; docs/grounding.md):
``on``/``in``: distance of the centre of mass from the surface's centre / surface
radius + overhang fraction; side relations: gap / limit (+ angle off the asked
direction / 45°, + 1 for a gap under :data:`HAND_ROOM_M`, too narrow for the
releasing fingers); ``at``: distance from the region's anchor / support size.
All add ``0.5 × walk / 0.6 m`` (steps the avatar must take to reach it),
``0.2 × travel / 1 m`` (how far the object moves) and 0.05 for turning a box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import Polygon

from favor.errors import FavorError
from favor.grounding.parts import is_top_part, part_surface, resolve_part
from favor.grounding.physics import PhysicsCheck, PhysicsResult
from favor.grounding.solids import Solid, World, convex_hull, polygons_at, yaw_quat_wxyz
from favor.keyframes.standing import HIP_HEIGHT, SHOULDER_HEIGHT
from favor.keyframes.standing import SHOULDER_OFFSET as KEY_SHOULDER_OFFSET

STABILITY_MARGIN = 0.005
GAP_LIMIT = {"next_to": 0.15, "left_of": 0.30, "right_of": 0.30, "in_front_of": 0.30, "behind": 0.30}
BETWEEN_LINE_M = 0.03
"""The centre of an object put between X and Y is within this of the line between their centres
(docs/contracts.md#relations)."""
HAND_ROOM_M = 0.03
"""A hand sets the object down and lets go beside its reference: fingers wrapped round the object
reach ~2 cm past its surface, so a gap narrower than this is taken only when no wider one fits."""
DIRECTION = {"left_of": "left", "right_of": "right", "in_front_of": "front", "behind": "back"}
REGION_CHOICES = {
    "corner": ("front_left", "front_right", "back_left", "back_right"),
    "corner_left": ("front_left", "back_left"),
    "corner_right": ("front_right", "back_right"),
    "corner_front": ("front_left", "front_right"),
    "corner_back": ("back_left", "back_right"),
    "corner_center": ("front_left", "front_right"),
    "side": ("left", "right"),
    "edge": ("front_edge",),
}
SHOULDER_BODY_CLEARANCE = 0.10
"""Closest a standing spot comes to floor-standing furniture (hips at the table edge)."""
SURFACE_SUPPORT_AREA = 0.15
"""A static top at least this large (m²) counts as a table: "left of the table" means its left part."""
PHYSICS_TRIES = 4


def infeasible(detail: str) -> FavorError:
    return FavorError("placement-infeasible", detail, 422, "Placement infeasible")


@dataclass
class Placement:
    position: list[float]
    rotation: list[float]
    relation: str
    reference: str | None
    region: str | None
    support: str
    score: float
    physics: PhysicsResult | None = None
    stand_xy: list[float] = field(default_factory=list)
    second: str | None = None
    """The second reference of ``between``."""
    part: str | None = None
    """The declared name of the reference's part the object was put in / on."""


@dataclass
class _Candidates:
    xy: np.ndarray
    yaw: float
    cost: np.ndarray
    surface_z: float
    surface: Polygon
    support: str
    region: str | None = None
    max_height: float | None = None
    """An ``on`` part's room: the object's height must fit under the board above (metres)."""
    part: str | None = None
    """The reference's part these candidates lie in."""


def _hull_pts(poly: Polygon) -> np.ndarray:
    return np.asarray(poly.convex_hull.exterior.coords)[:-1]


def _minkowski_minus(obstacle: Polygon, fp: np.ndarray) -> Polygon:
    """Origins at which the outline ``fp`` overlaps the convex ``obstacle``."""
    pts = _hull_pts(obstacle)
    sums = (pts[:, None, :] - fp[None, :, :]).reshape(-1, 2)
    return convex_hull(sums)


def _erode(poly: Polygon, fp: np.ndarray):
    """Origins at which the outline ``fp`` lies inside ``poly``."""
    out = None
    for v in fp:
        moved = shapely.affinity.translate(poly, -v[0], -v[1])
        out = moved if out is None else out.intersection(moved)
    return out


def _grid(poly: Polygon, step: float) -> np.ndarray:
    x0, y0, x1, y1 = poly.bounds
    xs = np.arange(x0 + step / 2, x1, step)
    ys = np.arange(y0 + step / 2, y1, step)
    g = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    c = poly.centroid
    g = np.vstack([[c.x, c.y], g])
    return g[shapely.contains_xy(poly, g[:, 0], g[:, 1]) | (np.arange(len(g)) == 0)]


def _rot(fp: np.ndarray, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return fp @ np.array([[c, s], [-s, c]])


class PlacementSolver:
    def __init__(
        self,
        world: World,
        clearance_m: float = 0.005,
        reach_m: float | None = None,
        hand: str = "auto",
        physics: PhysicsCheck | None = None,
    ) -> None:
        from favor.keyframes.standing import ReachModel

        self.world = world
        self.clearance = clearance_m
        self.reach_model = ReachModel() if reach_m is None else ReachModel(arm_m=reach_m)
        """The keyframes' reach model (``reach_m`` overrides its arm, metres)."""
        self.reach = self.reach_model.arm_m
        self.hand = hand
        self.physics = physics
        self._spots, self._rights = self._standing_spots()

    # --- the avatar ------------------------------------------------------------------------
    def _standing_spots(self) -> tuple[np.ndarray, np.ndarray]:
        """``(S, 2)`` floor spots the avatar may reach from, and ``(S, 2)`` each spot's right (unit).

        The spots a few steps ahead of the start, facing as it does, and the keyframes' spots along every
        side of the floor-standing supports, facing the side (:func:`favor.keyframes.standing.candidate_spots`):
        an object at the far side of a table is reached by walking round it (:mod:`favor.motion.route`).
        """
        from favor.keyframes.standing import candidate_spots

        av = self.world.avatar
        blockers = [s.footprint for s in self.world if s.obj.static and s.z_min < 0.5]
        spots = [
            av.position + a * av.forward + b * av.right
            for a in np.arange(0.0, 0.61, 0.05)
            for b in np.arange(-0.6, 0.61, 0.1)
        ]
        rights = [av.right] * len(spots)
        seen: set[tuple[float, float]] = set()
        for spot in candidate_spots(self.world.scene, []):  # square-on first at each position
            key = (round(spot.x, 3), round(spot.y, 3))
            if key not in seen:
                seen.add(key)
                spots.append(np.array([spot.x, spot.y]))
                rights.append(spot.right[:2])
        pts, dirs = np.asarray(spots), np.asarray(rights)
        ok = np.ones(len(pts), dtype=bool)
        for poly in blockers:
            ok &= shapely.distance(shapely.points(pts), poly) >= SHOULDER_BODY_CLEARANCE
        ok[0] = True  # the start spot is always allowed
        return pts[ok], dirs[ok]

    def reach_cost(self, xy: np.ndarray, radius: float, top_z: float, support_z: float | None = None) -> np.ndarray:
        """Metres the avatar must walk to reach each point (``inf`` where no standing spot reaches).

        One reach model for the whole product: the keyframes' :class:`~favor.keyframes.standing.ReachModel`
        (the shoulder swept by a forward bend at the hips, deeper over a low support, plus the arm).
        A point at height ``top_z`` (the hand's height) is reached from a spot when, for some bend, it is
        within the arm of the shoulder, ``radius`` (the object's near edge) counting in its favour.
        ``support_z`` (the top the bend goes over) limits the bend; default ``top_z``.
        """
        av = self.world.avatar
        sides = {"right": (1.0,), "left": (-1.0,)}.get(self.hand, (1.0, -1.0))
        walk = np.linalg.norm(self._spots - av.position, axis=1)
        best = np.full(len(xy), np.inf)
        if top_z > 1.9 or top_z < 0.1 or len(xy) == 0:
            return best
        # the reachable set of one spot in its own frame (a = ahead, b = across from the shoulder's base):
        # the union over bends of discs of radius sqrt(arm² − dz²) + radius centred `ahead_l` in front
        rm = self.reach_model
        leans = np.linspace(0.0, rm.max_lean(top_z if support_z is None else support_z), 31)
        rise = SHOULDER_HEIGHT - HIP_HEIGHT
        ahead = (rise - rm.hip_shift_m) * np.sin(leans)
        dz = HIP_HEIGHT + rise * np.cos(leans) - top_z
        r2 = rm.arm_m**2 - dz**2
        keep = r2 > 0
        if not keep.any():
            return best
        ahead, disc = ahead[keep], np.sqrt(r2[keep]) + radius
        # the widest reach across at each distance ahead: max over bends of disc² − (a − ahead)²
        grid = np.linspace(float((ahead - disc).min()), float((ahead + disc).max()), 512)
        across2 = np.max(disc[None, :] ** 2 - (grid[:, None] - ahead[None, :]) ** 2, axis=1)
        forwards = np.c_[-self._rights[:, 1], self._rights[:, 0]]
        for side in sides:
            base = self._spots + side * KEY_SHOULDER_OFFSET * self._rights
            diff = xy[:, None, :] - base[None, :, :]
            a = np.einsum("nsk,sk->ns", diff, forwards)
            b2 = np.einsum("nsk,nsk->ns", diff, diff) - a * a
            ok = b2 <= np.interp(a, grid, across2, left=-1.0, right=-1.0)
            w = np.where(ok, walk[None, :], np.inf)
            best = np.minimum(best, w.min(axis=1))
        return best

    def reachable(self, solid: Solid) -> bool:
        """Whether a hand reaches the object's outline from some standing spot (to grasp it)."""
        r = float(np.min(np.linalg.norm(solid.local.footprint, axis=1)))
        mid = (solid.z_min + solid.z_max) / 2
        return bool(np.isfinite(self.reach_cost(solid.centroid[None, :], r, mid, solid.z_min)[0]))

    # --- solving ---------------------------------------------------------------------------
    def normalize(
        self, oid: str, relation: str, ref: str | None, region: str | None
    ) -> tuple[str, str | None, str | None]:
        """Turn "left of the table" into the table's left region, and a region of a small object into a side."""
        cur = self.world.support_of(oid)
        if relation in DIRECTION and ref is not None:
            r = self.world[ref]
            if (cur is not None and cur.id == ref) or (r.obj.static and r.top_area >= SURFACE_SUPPORT_AREA):
                return "at", ref, DIRECTION[relation]
        if relation == "at" and ref is not None and self.world[ref].top is None:
            rel = {v: k for k, v in DIRECTION.items()}.get(region or "")
            if rel:
                return rel, ref, None
        if relation == "next_to" and ref is not None and cur is not None and cur.id == ref:
            raise infeasible(f"'{oid}' already stands on '{ref}': next to its own support is not a place")
        if relation == "at" and ref is None:
            ref = self._current_table(oid).id
        return relation, ref, region

    def solve(
        self,
        oid: str,
        relation: str,
        ref: str | None,
        region: str | None,
        second: str | None = None,
        part: str | None = None,
    ) -> Placement:
        moving = self.world[oid]
        if relation == "at" and ref is not None and region and part is None:
            kinds = [wp.kind for wp in self.world[ref].parts if wp.relation == "in" and wp.kind]
            if kinds and region in {*DIRECTION.values(), "center"}:
                # "the front part of the caddy": its front compartment
                relation, part = "in", f"{'middle' if region == 'center' else region} {kinds[0]}"
        if part is None and relation != "between":
            relation, ref, region = self.normalize(oid, relation, ref, region)
        if ref is None and relation != "at":
            raise infeasible(f"'{relation}' needs a reference object")
        on_it = self.world.resting_on(oid)
        if on_it:
            raise infeasible(f"'{', '.join(on_it)}' rests on '{oid}': move it first")
        if relation == "between":
            if second is None or ref is None:
                raise infeasible("'between' needs two reference objects")
            groups = self._between(moving, self.world[ref], self.world[second])
            return self._choose(moving, relation, ref, groups, second)
        if part is not None and ref is not None and not self.world[ref].parts and is_top_part(part):
            part = None  # "the top shelf" of a shelf with no declared parts: its top
        if part is not None:
            if relation not in ("on", "in"):
                raise infeasible(f"a part ('{part}') can only be put in or on, not {relation.replace('_', ' ')}")
            return self._part(moving, self.world[ref], part)  # type: ignore[index]
        if relation == "in" and ref is not None and any(wp.relation == "in" for wp in self.world[ref].parts):
            return self._part(moving, self.world[ref], None)  # in a caddy: in the compartment that suits best
        if relation not in GAP_LIMIT:
            return self._choose(moving, relation, ref, self._candidates(moving, relation, ref, region))
        # beside X: on X's support; when X sits on a small movable thing (a plate) with no room left,
        # on what that thing stands on
        chain: list[Solid] = []
        sup = self.world.support_of(ref) if ref else None
        while sup is not None and len(chain) < 3:
            chain.append(sup)
            if sup.obj.static:
                break
            sup = self.world.support_of(sup.id)
        chain = chain or [self.world.main_support()]
        for sup in chain[:-1]:
            try:
                return self._choose(moving, relation, ref, self._candidates(moving, relation, ref, region, sup))
            except FavorError as e:
                if e.type != "placement-infeasible":
                    raise
        return self._choose(moving, relation, ref, self._candidates(moving, relation, ref, region, chain[-1]))

    def _part(self, moving: Solid, ref: Solid, phrase: str | None) -> Placement:
        """In / on a named part of ``ref`` (``phrase``), or in the best of its ``in`` parts (``None``)."""
        if phrase is None:
            parts = [wp for wp in ref.parts if wp.relation == "in"]
        else:
            parts = [resolve_part(ref.parts, phrase, ref.id, self.world.avatar)]
        groups: list[_Candidates] = []
        for wp in parts:
            groups += self._part_candidates(moving, ref, wp)
        if not groups:
            raise infeasible(f"the {parts[0].name} of '{ref.id}' has no flat surface to put things {parts[0].relation}")
        # the footprint stays inside the part for both relations (a shelf's board, a compartment)
        p = self._choose(moving, "in", ref.id, groups)
        p.relation = parts[0].relation
        return p

    def _part_candidates(self, moving: Solid, ref: Solid, wp) -> list[_Candidates]:
        """The grid over the part's surface, the part's room above it (``on`` parts)."""
        surf = part_surface(ref.tops, wp)
        if surf is None:
            return []
        z, surface = surf
        out: list[_Candidates] = []
        yaws = [moving.yaw] if moving.local.radial else [moving.yaw, moving.yaw + math.pi / 2]
        room = wp.z1 - z if wp.relation == "on" else None
        for k, yaw in enumerate(yaws):
            step = float(np.clip(min(np.ptp(_hull_pts(surface), axis=0)) / 10, 0.01, 0.03))
            xy = _grid(surface, step)
            com = xy + _rot(moving.local.com[None, :2], yaw)
            c = surface.centroid
            radius = max(math.sqrt(surface.area / math.pi), 0.02)
            cost = np.linalg.norm(com - [c.x, c.y], axis=1) / radius
            out.append(_Candidates(xy, yaw, cost + 0.05 * k, z, surface, ref.id, None, room, wp.name))
        return out

    def _common_support(self, a: Solid, b: Solid) -> Solid:
        def chain(s: Solid) -> list[Solid]:
            out: list[Solid] = []
            sup = self.world.support_of(s.id)
            while sup is not None and len(out) < 3:
                out.append(sup)
                if sup.obj.static:
                    break
                sup = self.world.support_of(sup.id)
            return out

        ca, cb = chain(a), chain(b)
        ids_b = [s.id for s in cb]
        for s in ca:
            if s.id in ids_b:
                return s
        raise infeasible(f"'{a.id}' and '{b.id}' do not stand on a common support: nothing can go between them")

    def _between(self, moving: Solid, a: Solid, b: Solid) -> list[_Candidates]:
        """Centred between ``a`` and ``b`` on their common support: points near the segment between centres."""
        sup = self._common_support(a, b)
        low = a if a.z_min <= b.z_min else b
        _, z, surface = self._surface_for("next_to", low, moving.id, sup)
        ca, cb = a.centroid, b.centroid
        d = cb - ca
        length = float(np.linalg.norm(d))
        if length < 1e-3:
            raise infeasible(f"'{a.id}' and '{b.id}' are in the same place: there is no between")
        axis = d / length
        normal = np.array([-axis[1], axis[0]])
        ts = np.arange(0.02, 0.981, min(0.01 / length, 0.05))
        offs = np.array([0.0, -0.01, 0.01, -0.02, 0.02, -BETWEEN_LINE_M + 0.002, BETWEEN_LINE_M - 0.002])
        out: list[_Candidates] = []
        yaws = [moving.yaw] if moving.local.radial else [moving.yaw, moving.yaw + math.pi / 2]
        for k, yaw in enumerate(yaws):
            fp = _rot(moving.local.footprint, yaw)
            cen = np.asarray(convex_hull(fp).centroid.coords[0])  # the footprint's centre, origin-relative
            centres = (ca[None, None, :] + ts[:, None, None] * d[None, None, :] + offs[None, :, None] * normal).reshape(
                -1, 2
            )
            tt = np.repeat(ts, len(offs))
            oo = np.tile(np.abs(offs), len(ts))
            cost = np.abs(tt - 0.5) * 2 * length / max(length, 0.3) + 0.5 * oo / BETWEEN_LINE_M
            out.append(_Candidates(centres - cen, yaw, cost + 0.05 * k, z, surface, sup.id))
        return out

    def _surface_for(
        self, relation: str, ref: Solid | None, oid: str, sup: Solid | None = None
    ) -> tuple[Solid, float, Polygon]:
        if relation in ("on", "in") and ref is not None:
            surf = ref.floor if relation == "in" else ref.top
            if surf is None:
                raise infeasible(
                    f"'{ref.id}' ({ref.obj.category}) has no flat top to put things "
                    f"{'in' if relation == 'in' else 'on'}"
                )
            return ref, surf[0], surf[1]
        if relation == "at":
            sup = ref or self._current_table(oid)
            if sup.top is None:
                raise infeasible(f"'{sup.id}' has no flat top with regions")
            return sup, sup.top[0], sup.top[1]
        if ref is None:
            raise infeasible(f"'{relation}' needs a reference object")
        sup = sup or self.world.support_of(ref.id) or self.world.main_support()
        for z, poly in sup.tops:
            if abs(z - ref.z_min) <= 0.02:
                return sup, z, poly
        below = [(z, poly) for z, poly in sup.tops if z <= ref.z_min + 0.02]
        if below:
            return sup, below[0][0], below[0][1]
        for z, poly in sup.tops:
            if abs(z - ref.z_min) <= 0.02:
                return sup, z, poly
        return sup, sup.top[0], sup.top[1]  # type: ignore[index]

    def _current_table(self, oid: str) -> Solid:
        cur = self.world.support_of(oid)
        return cur if cur is not None and cur.obj.static else self.world.main_support()

    def _candidates(
        self, moving: Solid, relation: str, ref_id: str | None, region: str | None, support: Solid | None = None
    ) -> list[_Candidates]:
        ref = self.world[ref_id] if ref_id else None
        sup, z, surface = self._surface_for(relation, ref, moving.id, support)
        out: list[_Candidates] = []
        yaws = [moving.yaw] if moving.local.radial else [moving.yaw, moving.yaw + math.pi / 2]
        for k, yaw in enumerate(yaws):
            fp = _rot(moving.local.footprint, yaw)
            extra = 0.05 * k
            if relation in ("on", "in"):
                step = float(np.clip(min(np.ptp(_hull_pts(surface), axis=0)) / 10, 0.01, 0.03))
                xy = _grid(surface, step)
                com = xy + _rot(moving.local.com[None, :2], yaw)
                c = surface.centroid
                radius = max(math.sqrt(surface.area / math.pi), 0.02)
                cost = np.linalg.norm(com - [c.x, c.y], axis=1) / radius
                if relation == "on":
                    polys = polygons_at(moving.local.footprint, yaw, xy)
                    inside = shapely.area(shapely.intersection(polys, surface)) / max(shapely.area(polys[0]), 1e-9)
                    cost = cost + (1.0 - inside)
                out.append(_Candidates(xy, yaw, cost + extra, z, surface, sup.id))
            elif relation in GAP_LIMIT and ref is not None:
                xy, cost = self._ring(moving, ref, fp, yaw, relation)
                out.append(_Candidates(xy, yaw, cost + extra, z, surface, sup.id))
            else:
                for name in REGION_CHOICES.get(region or "center", (region or "center",)):
                    xy, cost = self._region(surface, name)
                    out.append(_Candidates(xy, yaw, cost + extra, z, surface, sup.id, name))
        return out

    def _ring(
        self, moving: Solid, ref: Solid, fp: np.ndarray, yaw: float, relation: str
    ) -> tuple[np.ndarray, np.ndarray]:
        limit = GAP_LIMIT[relation]
        ref_pts = _hull_pts(ref.footprint) - ref.centroid
        if relation == "next_to":
            angles = np.radians(np.arange(0, 360, 15))
        else:
            d0 = self.world.avatar.direction(DIRECTION[relation])
            base = math.atan2(d0[1], d0[0])
            angles = base + np.radians([0, -10, 10, -20, 20, -30, 30])
        gaps = np.array([0.01, 0.02, 0.035, 0.05, 0.07, 0.09, 0.12, 0.16, 0.2, 0.25]) + self.clearance
        gaps = gaps[gaps <= limit]
        pts, meta = [], []
        for a in angles:
            d = np.array([math.cos(a), math.sin(a)])
            reach = float(np.max(ref_pts @ d) + np.max(-fp @ d))
            for g in gaps:
                pts.append(ref.centroid + d * (reach + g))
                meta.append((a, g))
        xy = np.asarray(pts)
        polys = polygons_at(moving.local.footprint, yaw, xy)
        gap = shapely.distance(polys, ref.footprint)
        ok = (gap >= self.clearance) & (gap <= limit)
        cost = gap / limit
        if relation != "next_to":
            axis = self.world.avatar.direction(DIRECTION[relation])
            off = xy - ref.centroid
            cosang = (off @ axis) / np.maximum(np.linalg.norm(off, axis=1), 1e-9)
            ang = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
            ok &= ang <= 45.0
            cost = 0.6 * cost + 0.5 * ang / 45.0
        cost = cost + (gap < HAND_ROOM_M)  # too narrow for the releasing fingers: only if nothing wider fits
        return xy[ok], cost[ok]

    def _region(self, surface: Polygon, name: str) -> tuple[np.ndarray, np.ndarray]:
        av = self.world.avatar
        uv_pts = av.uv(_hull_pts(surface))
        (u0, v0), (u1, v1) = uv_pts.min(axis=0), uv_pts.max(axis=0)
        w, d = u1 - u0, v1 - v0
        ur, vr = (
            {"left": (u0, u0 + w / 3), "right": (u1 - w / 3, u1)},
            {"front": (v0, v0 + d / 3), "back": (v1 - d / 3, v1)},
        )
        mid_u, mid_v = (u0 + w / 3, u1 - w / 3), (v0 + d / 3, v1 - d / 3)
        eu, ev = min(0.15, w / 3), min(0.15, d / 3)
        box = {
            "left": (ur["left"], (v0, v1)),
            "right": (ur["right"], (v0, v1)),
            "front": ((u0, u1), vr["front"]),
            "back": ((u0, u1), vr["back"]),
            "center": (mid_u, mid_v),
            "front_left": (ur["left"], vr["front"]),
            "front_right": (ur["right"], vr["front"]),
            "back_left": (ur["left"], vr["back"]),
            "back_right": (ur["right"], vr["back"]),
            "front_edge": ((u0, u1), (v0, v0 + ev)),
            "back_edge": ((u0, u1), (v1 - ev, v1)),
            "left_edge": ((u0, u0 + eu), (v0, v1)),
            "right_edge": ((u1 - eu, u1), (v0, v1)),
        }[name]
        (a0, a1), (b0, b1) = box
        step = float(np.clip(min(w, d) / 20, 0.01, 0.025))
        xy = _grid(surface, step)
        uv = av.uv(xy)
        inside = (uv[:, 0] >= a0) & (uv[:, 0] <= a1) & (uv[:, 1] >= b0) & (uv[:, 1] <= b1)
        anchor = np.array([(a0 + a1) / 2, (b0 + b1) / 2])
        if name in ("left", "right"):
            anchor[1] = v0 + d / 2
        cost = np.linalg.norm(uv - anchor, axis=1) / max(w, d)
        return xy[inside], cost[inside]

    def _holder(self, support: str) -> Solid | None:
        """The container ``support`` stands in (a book in the tray), if any."""
        below = self.world.support_of(support)
        return below if below is not None and below.is_container and below.floor is not None else None

    def _obstacles(self, moving: Solid, support: str, z: float, ref_for_in: str | None) -> list[Solid]:
        h = moving.local.height
        out = []
        for s in self.world:
            if s.id in (moving.id, support) or s.id == ref_for_in:
                continue
            if s.z_max > z + 1e-3 and s.z_min < z + h + self.clearance:
                out.append(s)
        return out

    def _choose(
        self, moving: Solid, relation: str, ref: str | None, groups: list[_Candidates], second: str | None = None
    ) -> Placement:
        total = collide = unstable = contained = far = 0
        scored: list[tuple[float, _Candidates, int, float]] = []
        start_xy = moving.centroid
        radius = float(np.min(np.linalg.norm(moving.local.footprint, axis=1)))
        for g in groups:
            if len(g.xy) == 0:
                continue
            total += len(g.xy)
            fp = _rot(moving.local.footprint, g.yaw)
            com = _rot(moving.local.com[None, :2], g.yaw)[0]
            ok = np.ones(len(g.xy), dtype=bool)
            if g.max_height is not None and moving.local.height > g.max_height + 1e-6:
                contained += len(g.xy)  # taller than the room under the board above
                continue
            stable_region = g.surface.buffer(-STABILITY_MARGIN)
            st = shapely.contains_xy(stable_region, g.xy[:, 0] + com[0], g.xy[:, 1] + com[1])
            if relation != "on":
                region = _erode(g.surface.buffer(-self.clearance if relation == "in" else 0.0), fp)
                inside = shapely.contains_xy(region, g.xy[:, 0], g.xy[:, 1]) if region is not None else ~ok
                contained += int(np.sum(ok & ~inside))
                ok &= inside
            unstable += int(np.sum(ok & ~st))
            ok &= st
            obstacles = self._obstacles(moving, g.support, g.surface_z, None)
            holder = self._holder(g.support)
            if holder is not None and holder in obstacles:
                # on something that stands in a container (a pen on a book in the tray): the container's
                # walls are outside its floor, so the object only has to stay within the container
                obstacles.remove(holder)
                within = _erode(holder.footprint.buffer(-self.clearance), fp)
                inside = shapely.contains_xy(within, g.xy[:, 0], g.xy[:, 1]) if within is not None else ~ok
                contained += int(np.sum(ok & ~inside))
                ok &= inside
            if obstacles:
                forbidden = shapely.union_all(
                    [_minkowski_minus(o.footprint, fp).buffer(self.clearance) for o in obstacles]
                )
                hit = shapely.contains_xy(forbidden, g.xy[:, 0], g.xy[:, 1])
                collide += int(np.sum(ok & hit))
                ok &= ~hit
            walk = np.full(len(g.xy), np.inf)
            walk[ok] = self.reach_cost(g.xy[ok], radius, g.surface_z + moving.local.height / 2, g.surface_z)
            far += int(np.sum(ok & ~np.isfinite(walk)))
            ok &= np.isfinite(walk)
            travel = np.linalg.norm(g.xy - start_xy, axis=1)
            cost = g.cost + 0.5 * np.where(np.isfinite(walk), walk, 0.0) / 0.6 + 0.2 * travel
            scored.extend((float(cost[k]), g, int(k), float(walk[k])) for k in np.flatnonzero(ok))
        if not scored:
            what = f"{relation.replace('_', ' ')} '{ref}'" if ref else "there"
            if total and far and far == total - collide - unstable - contained:
                raise FavorError(
                    "unreachable",
                    f"every free spot {what} is out of the avatar's reach ({self.reach:.2f} m arm from the shoulder, "
                    "bending forward at the hips)",
                    422,
                    "Unreachable",
                )
            raise infeasible(
                f"no spot for '{moving.id}' {what}: of {total} candidate spots, {contained} do not fit on the "
                f"surface, {unstable} would not rest stably, {collide} collide with other objects "
                f"(clearance {self.clearance * 1000:.0f} mm) and {far} are out of reach"
            )
        scored.sort(key=lambda t: t[0])
        last = PhysicsResult(0.0, 0.0)
        for cost, g, i, _walk in scored[:PHYSICS_TRIES] if self.physics else scored[:1]:
            pos, rot = self._pose(moving, g, i)
            result = self.physics.check(self.world, moving.id, pos, rot) if self.physics else None
            if result is None or result.stable:
                return Placement(pos, rot, relation, ref, g.region, g.support, cost, result, second=second, part=g.part)
            last = result
        raise infeasible(
            f"'{moving.id}' does not stay where it would be put {relation.replace('_', ' ')} "
            f"'{ref}': in simulation it moves {last.displacement_m * 1000:.1f} mm and tilts "
            f"{last.tilt_deg:.1f}°"
        )

    def _pose(self, moving: Solid, g: _Candidates, i: int) -> tuple[list[float], list[float]]:
        x, y = g.xy[i]
        z = g.surface_z - moving.local.z_min
        rot = list(moving.obj.rotation) if moving.upright and abs(g.yaw - moving.yaw) < 1e-09 else yaw_quat_wxyz(g.yaw)
        return [float(x), float(y), float(z)], [float(c) for c in rot]
