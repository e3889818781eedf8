"""Is a placement stable?  A MuJoCo drop test, and the contract checks of docs/contracts.md#scene.

The drop test builds a small MJCF world (every other object nearby fixed, the
placed object free), lifts the object by :data:`DROP_M`, simulates
:data:`DURATION_S` and measures how far its origin moved and how much it
tilted.  Primitives map to MuJoCo primitives; mesh and asset shapes to their
collision boxes (assets) or convex hulls (meshes).  MuJoCo is optional:
:meth:`MujocoCheck.is_available` says whether it is installed.

:func:`verify_step` re-checks a finished placement against the relation's
definition (used by the evaluation and the tests, independent of the solver).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from favor.grounding.solids import Solid, World

DROP_M = 0.001
DURATION_S = 1.0
MAX_DISPLACEMENT_M = 0.005
MAX_TILT_DEG = 5.0
TIMESTEP_S = 0.002
NEARBY_M = 0.4
DENSITY = 600.0


@dataclass(frozen=True)
class PhysicsResult:
    displacement_m: float
    tilt_deg: float

    @property
    def stable(self) -> bool:
        return self.displacement_m < MAX_DISPLACEMENT_M and self.tilt_deg < MAX_TILT_DEG


class PhysicsCheck(Protocol):
    def check(self, world: World, oid: str, position: list[float], rotation: list[float]) -> PhysicsResult: ...


def _fmt(v: np.ndarray | list[float]) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def _geoms(solid: Solid, position: list[float] | None = None, rotation: list[float] | None = None) -> list[str]:
    """MJCF ``<geom>`` elements for a solid in the frame of its body (body at the object origin)."""
    s = solid.obj.shape
    if s.type == "box":
        sx, sy, sz = s.size
        return [f'<geom type="box" size="{sx / 2:.6g} {sy / 2:.6g} {sz / 2:.6g}" pos="0 0 {sz / 2:.6g}"/>']
    if s.type == "cylinder":
        r, h = s.radius, s.height
        return [f'<geom type="cylinder" size="{r:.6g} {h / 2:.6g}" pos="0 0 {h / 2:.6g}"/>']
    if s.type == "sphere":
        r = s.radius
        return [f'<geom type="sphere" size="{r:.6g}" pos="0 0 {r:.6g}"/>']
    if s.type == "asset":
        from favor.geometry.assets import asset_collision_boxes

        return [
            f'<geom type="box" size="{_fmt(np.asarray(e) / 2)}" pos="{_fmt(c)}"/>'
            for c, e in asset_collision_boxes(s.name, s.scale)
        ]
    lo, hi = solid.local.footprint.min(axis=0), solid.local.footprint.max(axis=0)
    half = np.r_[(hi - lo) / 2, solid.local.height / 2]
    centre = np.r_[(hi + lo) / 2, solid.local.z_min + solid.local.height / 2]
    return [f'<geom type="box" size="{_fmt(half)}" pos="{_fmt(centre)}"/>']


class MujocoCheck:
    """Drop from 1 mm, simulate 1 s: stable when it moves < 5 mm and tilts < 5°."""

    @staticmethod
    def is_available() -> bool:
        try:
            import mujoco  # noqa: F401
        except ImportError:
            return False
        return True

    def xml(self, world: World, oid: str, position: list[float], rotation: list[float]) -> str:
        moving = world[oid]
        target = np.asarray(position[:2])
        parts = [
            f'<mujoco><option timestep="{TIMESTEP_S:g}" gravity="0 0 -9.81"/>',
            '<default><geom friction="0.9 0.005 0.0001" solref="0.004 1" condim="4"/></default>',
            "<worldbody>",
        ]
        for s in world:
            if s.id == oid or s.footprint.distance(_point(target)) > NEARBY_M:
                continue
            body = "".join(_geoms(s))
            parts.append(f'<body pos="{_fmt(s.obj.position)}" quat="{_fmt(s.obj.rotation)}">{body}</body>')
        geoms = "".join(g.replace("/>", f' density="{DENSITY:g}"/>') for g in _geoms(moving))
        lifted = [position[0], position[1], position[2] + DROP_M]
        parts.append(f'<body name="moving" pos="{_fmt(lifted)}" quat="{_fmt(rotation)}"><freejoint/>{geoms}</body>')
        parts.append("</worldbody></mujoco>")
        return "".join(parts)

    def check(self, world: World, oid: str, position: list[float], rotation: list[float]) -> PhysicsResult:
        import mujoco

        model = mujoco.MjModel.from_xml_string(self.xml(world, oid, position, rotation))
        data = mujoco.MjData(model)
        for _ in range(round(DURATION_S / TIMESTEP_S)):
            mujoco.mj_step(model, data)
        bid = model.body("moving").id
        pos = np.asarray(data.xpos[bid])
        R = np.asarray(data.xmat[bid]).reshape(3, 3)
        R0 = np.zeros(9)
        mujoco.mju_quat2Mat(R0, np.asarray(rotation, dtype=np.float64))
        z0 = R0.reshape(3, 3)[:, 2]
        disp = float(np.linalg.norm(pos - np.asarray(position)))
        tilt = math.degrees(math.acos(float(np.clip(R[:, 2] @ z0, -1.0, 1.0))))
        return PhysicsResult(disp, tilt)


def _verify_between(world: World, oid: str, reference: str | None, second: str | None) -> list[str]:
    """docs/contracts.md#relations ``between`` X and Y: on their common support, the centre within 3 cm of the segment
    between their centres and strictly between them (footprints apart: the contact check above)."""
    if reference is None:
        return ["'between' has no reference"]
    s, a = world[oid], world[reference]
    problems: list[str] = []
    sup = world.support_of(oid)
    refs = [a] if second is None else [a, world[second]]
    for r in refs:
        chain: list[str] = []
        cur = world.support_of(r.id)
        while cur is not None and len(chain) < 3:
            chain.append(cur.id)
            cur = None if cur.obj.static else world.support_of(cur.id)
        if sup is None or sup.id not in chain:
            problems.append(f"not on the support of '{r.id}'")
    if second is None:
        return problems
    pa, pb, c = a.centroid, world[second].centroid, s.centroid
    d = pb - pa
    t = float((c - pa) @ d / max(float(d @ d), 1e-12))
    off = float(np.linalg.norm(c - (pa + t * d)))
    if not 0.0 < t < 1.0:
        problems.append(f"centre is not between '{reference}' and '{second}'")
    if off > 0.03 + 1e-6:
        problems.append(
            f"centre is {off * 100:.1f} cm off the line between '{reference}' and '{second}' (at most 3 cm)"
        )
    return problems


def _point(xy: np.ndarray):
    from shapely.geometry import Point

    return Point(float(xy[0]), float(xy[1]))


def verify_step(
    world: World,
    oid: str,
    relation: str,
    reference: str | None,
    region: str | None,
    support: str | None = None,
    *,
    second: str | None = None,
    part: str | None = None,
) -> list[str]:
    """Contract violations of a finished step (empty when the relation holds), world after the step.

    ``second`` is the second reference of ``between`` and ``part`` the reference's named part (the
    step's ``references[1]`` and ``part``).  Without ``part``, ``on`` / ``in`` an object with parts may
    rest on any of its parts' surfaces; without ``second``, ``between`` is checked only as far as one
    reference tells (the common support, no contact).
    """
    s = world[oid]
    problems: list[str] = []
    com = s.centroid
    sup = world.support_of(oid)
    holder = world.support_of(sup.id) if sup is not None else None
    for other in world:
        if other.id == oid or (relation == "in" and other.id == reference):
            continue  # inside a container its walls surround the object: the checks below judge that
        if relation in ("on", "in") and other.id == reference and other.parts:
            continue  # on a shelf's board, in a caddy's compartment: the part's checks below judge that
        if holder is not None and other.id == holder.id and holder.is_container:
            if not other.footprint.buffer(1e-6).contains(s.footprint):
                problems.append(f"sticks out of '{other.id}' it stands in")
            continue  # on something inside a container (a pen on a book in the tray)
        overlap_z = min(other.z_max, s.z_max) - max(other.z_min, s.z_min)
        if overlap_z > 1e-3 and other.footprint.distance(s.footprint) < 0.004:
            problems.append(f"touches or intersects '{other.id}'")
    if relation in ("on", "in"):
        ref = world[reference]  # type: ignore[index]
        area = None
        if part is not None:
            try:
                wp = ref.part(part)
            except KeyError:
                return [*problems, f"'{reference}' has no part '{part}'"]
            surf = ref.part_surface(part)
            area = wp.footprint
            if surf is not None and wp.relation == "on" and s.z_max > wp.z1 + 1e-3:
                problems.append(f"sticks {100 * (s.z_max - wp.z1):.1f} cm above the {part}'s room")
        elif ref.parts:
            surfs = [x for x in (ref.part_surface(p.name) for p in ref.parts) if x is not None]
            rooms = [
                p.z1
                for p in ref.parts
                if p.relation == "on" and (x := ref.part_surface(p.name)) and abs(x[0] - s.z_min) <= 0.015
            ]
            if rooms and s.z_max > rooms[0] + 1e-3:
                problems.append(f"sticks {100 * (s.z_max - rooms[0]):.1f} cm above the shelf's room")
            if relation == "in" and ref.floor is not None:
                surfs.append(ref.floor)
            if relation == "on" and ref.top is not None:
                surfs.append(ref.top)
            surf = min(surfs, key=lambda t: abs(t[0] - s.z_min)) if surfs else None
        else:
            surf = ref.floor if relation == "in" else ref.top
        if surf is None:
            return [*problems, f"'{reference}' has no top"]
        if abs(s.z_min - surf[0]) > 0.015:
            problems.append(f"bottom is {abs(s.z_min - surf[0]) * 100:.1f} cm from the surface")
        if not surf[1].contains(_point(com)):
            problems.append("centre of mass is not over the surface")
        if relation == "in" and not ref.footprint.buffer(1e-6).contains(s.footprint):
            problems.append("footprint is not within the container")
        if area is not None and relation == "in" and not area.buffer(1e-3).contains(s.footprint):
            problems.append(f"footprint is not within the {part}")
        return problems
    if relation == "between":
        return problems + _verify_between(world, oid, reference, second)
    if relation == "at":
        return problems
    ref = world[reference]  # type: ignore[index]
    gap = float(s.footprint.distance(ref.footprint))
    limit = 0.15 if relation == "next_to" else 0.30
    if gap <= 0 or gap > limit + 1e-6:
        problems.append(f"gap to '{reference}' is {gap * 100:.1f} cm (allowed (0, {limit * 100:.0f}] cm)")
    sup = world.support_of(oid)
    ref_sup = world.support_of(reference)  # type: ignore[arg-type]
    below = world.support_of(ref_sup.id) if ref_sup is not None and not ref_sup.obj.static else None
    if sup is None or ref_sup is None or (sup.id != ref_sup.id and (below is None or sup.id != below.id)):
        problems.append("not on the same support as the reference (or what that support stands on)")
    if relation != "next_to":
        axis = world.avatar.direction(
            {"left_of": "left", "right_of": "right", "in_front_of": "front", "behind": "back"}[relation]
        )
        off = com - ref.centroid
        if off @ axis <= np.linalg.norm(off) * math.cos(math.radians(45.0)):
            problems.append(f"offset is not mostly {relation.replace('_', ' ')}")
    return problems
