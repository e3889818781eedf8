"""The scene as the placement solver sees it: world footprints, heights, tops, and the avatar's frame.

World frame of docs/contracts.md#scene (z up, metres).  Box, cylinder and sphere are exact and
cheap (computed here); mesh and asset shapes come from :mod:`favor.geometry`.
Every object is treated as a vertical prism ``footprint × [z_min, z_max]`` for
clearance checks: exact for upright boxes and cylinders, conservative for the
rest.  The avatar's frame says what left, right, front and back mean.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from favor.grounding.parts import WorldPart, part_surface, world_parts
from favor.schemas.scene import BoxShape, CylinderShape, Scene, SceneObject, SphereShape

CIRCLE_SIDES = 24
UPRIGHT_COS = math.cos(math.radians(5.0))
MAIN_SUPPORT_HEIGHT = (0.3, 1.4)
"""A table-like top is between these heights (metres)."""


def circle_xy(radius: float, sides: int = CIRCLE_SIDES) -> np.ndarray:
    """``(sides, 2)`` vertices of a polygon circumscribing a circle (so it never under-covers)."""
    r = radius / math.cos(math.pi / sides)
    a = np.arange(sides) * (2 * math.pi / sides) + math.pi / sides
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def convex_hull(xy: np.ndarray):
    """Convex hull of ``(N, 2)`` points (a Polygon, or a lower-dimensional geometry when degenerate)."""
    return shapely.convex_hull(shapely.multipoints(np.ascontiguousarray(xy, dtype=np.float64)))


def yaw_quat_wxyz(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _rotmat(q: list[float]) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` → 3×3 rotation matrix.

    Same convention as :func:`favor.geometry.transforms.quat_wxyz_to_rotmat` (a unit test compares
    them); written in numpy so that the label path does not import torch (3 s of start-up).
    """
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class LocalShape:
    """The object's shape in its own frame, upright: what a placement moves around."""

    footprint: np.ndarray
    """``(K, 2)`` convex outline in the object's x, y, metres."""
    z_min: float
    height: float
    com: np.ndarray
    """``(3,)`` centre of mass in the object frame (uniform density)."""
    volume: float
    radial: bool
    """Rotationally symmetric about z (cylinder, sphere): yaw does not matter."""


_MESH_CACHE: dict[tuple[str, str, str], Any] = {}
"""Mesh-derived geometry by (what, object JSON, folder): mesh and asset shapes are slow to rebuild."""
_MESH_CACHE_SIZE = 512


def _remember(key: tuple[str, str, str], value: Any) -> None:
    if len(_MESH_CACHE) >= _MESH_CACHE_SIZE:
        _MESH_CACHE.pop(next(iter(_MESH_CACHE)))
    _MESH_CACHE[key] = value


def local_shape(obj: SceneObject, base_dir: Path | None = None) -> LocalShape:
    s = obj.shape
    if isinstance(s, BoxShape):
        sx, sy, sz = s.size
        fp = np.array([[-sx / 2, -sy / 2], [sx / 2, -sy / 2], [sx / 2, sy / 2], [-sx / 2, sy / 2]])
        return LocalShape(fp, 0.0, sz, np.array([0.0, 0.0, sz / 2]), sx * sy * sz, False)
    if isinstance(s, CylinderShape):
        return LocalShape(
            circle_xy(s.radius),
            0.0,
            s.height,
            np.array([0.0, 0.0, s.height / 2]),
            math.pi * s.radius**2 * s.height,
            True,
        )
    if isinstance(s, SphereShape):
        return LocalShape(
            circle_xy(s.radius), 0.0, 2 * s.radius, np.array([0.0, 0.0, s.radius]), 4 / 3 * math.pi * s.radius**3, True
        )
    key = ("local", s.model_dump_json(), str(base_dir))
    if key in _MESH_CACHE:
        return _MESH_CACHE[key]
    from favor.geometry.primitives import shape_mesh

    mesh = shape_mesh(s, base_dir)
    hull = convex_hull(mesh.vertices[:, :2])
    fp = (
        np.asarray(hull.exterior.coords)[:-1]
        if isinstance(hull, Polygon)
        else np.asarray(hull.buffer(1e-4).exterior.coords)[:-1]
    )
    lo, hi = mesh.bounds
    com = np.asarray(mesh.center_mass if mesh.is_watertight else mesh.bounds.mean(axis=0), dtype=np.float64)
    vol = float(mesh.volume) if mesh.is_watertight else float(np.prod(hi - lo))
    out = LocalShape(fp, float(lo[2]), float(hi[2] - lo[2]), com, abs(vol), False)
    _remember(key, out)
    return out


@dataclass
class Solid:
    """One scene object in the world, as a prism with tops."""

    obj: SceneObject
    base_dir: Path | None = None

    @property
    def id(self) -> str:
        return self.obj.id

    @cached_property
    def R(self) -> np.ndarray:
        return _rotmat(self.obj.rotation)

    @cached_property
    def upright(self) -> bool:
        return bool(self.R[2, 2] >= UPRIGHT_COS)

    @cached_property
    def yaw(self) -> float:
        x = self.R[:, 0]
        return math.atan2(x[1], x[0]) if self.upright else math.atan2(x[1], x[0]) if abs(x[2]) < 0.99 else 0.0

    @cached_property
    def local(self) -> LocalShape:
        return local_shape(self.obj, self.base_dir)

    @cached_property
    def _points(self) -> np.ndarray:
        """World vertices ``(N, 3)`` of a hull of the shape."""
        s = self.obj.shape
        t = np.asarray(self.obj.position, dtype=np.float64)
        if isinstance(s, SphereShape):
            c = self.R @ np.array([0.0, 0.0, s.radius]) + t
            ring = circle_xy(s.radius)
            return np.concatenate(
                [
                    np.c_[ring + c[:2], np.full(len(ring), c[2] - s.radius)],
                    np.c_[ring + c[:2], np.full(len(ring), c[2] + s.radius)],
                ]
            )
        if isinstance(s, BoxShape | CylinderShape):
            fp = self.local.footprint
            h = self.local.height
            pts = np.concatenate([np.c_[fp, np.zeros(len(fp))], np.c_[fp, np.full(len(fp), h)]])
            return pts @ self.R.T + t
        key = ("points", self.obj.model_dump_json(), str(self.base_dir))
        if key not in _MESH_CACHE:
            from favor.geometry.primitives import world_mesh

            _remember(key, np.asarray(world_mesh(self.obj, self.base_dir).convex_hull.vertices, dtype=np.float64))
        return _MESH_CACHE[key]

    @cached_property
    def z_min(self) -> float:
        return float(self._points[:, 2].min())

    @cached_property
    def z_max(self) -> float:
        return float(self._points[:, 2].max())

    @cached_property
    def footprint(self) -> Polygon:
        hull = convex_hull(self._points[:, :2])
        return hull if isinstance(hull, Polygon) else hull.buffer(1e-4)

    @cached_property
    def centroid(self) -> np.ndarray:
        c = self.footprint.centroid
        return np.array([c.x, c.y])

    @cached_property
    def tops(self) -> list[tuple[float, Polygon]]:
        """Upward flat surfaces ``(z, polygon)``, highest first; empty for a sphere or a lying cylinder."""
        s = self.obj.shape
        if isinstance(s, SphereShape):
            return []
        if isinstance(s, BoxShape | CylinderShape):
            pts = self._points
            near = pts[pts[:, 2] >= self.z_max - 0.003]
            hull = convex_hull(near[:, :2])
            return [(self.z_max, hull)] if isinstance(hull, Polygon) and hull.area > 1e-4 else []
        key = ("tops", self.obj.model_dump_json(), str(self.base_dir))
        if key not in _MESH_CACHE:
            from favor.geometry.support import horizontal_surfaces

            _remember(key, [(srf.z, srf.polygon) for srf in horizontal_surfaces(self.obj, self.base_dir)])
        return _MESH_CACHE[key]

    @property
    def top(self) -> tuple[float, Polygon] | None:
        return self.tops[0] if self.tops else None

    @cached_property
    def is_container(self) -> bool:
        if self.obj.shape.type == "asset":
            from favor.geometry.assets import asset_spec

            return asset_spec(self.obj.shape.name).is_container
        return False

    @cached_property
    def floor(self) -> tuple[float, Polygon] | None:
        """Where things put *in* it rest: a container's floor, or a solid primitive's top."""
        if self.is_container and len(self.tops) > 1:
            big = [t for t in self.tops[1:] if t[1].area >= 0.1 * self.footprint.area]
            if big:
                return big[0]
        return self.top

    @cached_property
    def parts(self) -> list[WorldPart]:
        """Named parts in the world (the scene's ``parts``, else the library asset's), :mod:`.parts`."""
        shape = self.obj.shape
        scale = getattr(shape, "scale", 1.0)
        s3 = np.broadcast_to(np.asarray(scale, dtype=np.float64), (3,))
        return world_parts(self.obj, self.R, s3)

    def part(self, name: str) -> WorldPart:
        """The part declared as ``name`` (as a step reports it)."""
        key = " ".join(name.lower().replace("_", " ").replace("-", " ").split())
        for p in self.parts:
            if " ".join(p.name.lower().replace("_", " ").replace("-", " ").split()) == key:
                return p
        raise KeyError(f"'{self.id}' has no part '{name}'")

    def part_surface(self, name: str) -> tuple[float, Polygon] | None:
        """The surface of the named part: the object's top inside the part's box."""
        return part_surface(self.tops, self.part(name))

    @cached_property
    def volume(self) -> float:
        return self.local.volume

    @cached_property
    def top_area(self) -> float:
        return float(self.top[1].area) if self.top else 0.0


@dataclass
class AvatarFrame:
    """Where the avatar stands and which way it faces; ``right`` and ``forward`` are unit x, y vectors."""

    position: np.ndarray
    yaw: float
    forward: np.ndarray = field(init=False)
    right: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.forward = np.array([math.cos(self.yaw), math.sin(self.yaw)])
        self.right = np.array([self.forward[1], -self.forward[0]])

    def uv(self, xy: np.ndarray) -> np.ndarray:
        """``(..., 2)`` world x, y → (u = to the avatar's right, v = away from the avatar), metres."""
        d = np.asarray(xy, dtype=np.float64) - self.position
        return np.stack([d @ self.right, d @ self.forward], axis=-1)

    def direction(self, name: str) -> np.ndarray:
        return {"left": -self.right, "right": self.right, "front": -self.forward, "back": self.forward}[name]


class World:
    """The solids of a scene, updated as steps move objects."""

    def __init__(self, scene: Scene, base_dir: Path | None = None) -> None:
        self.scene = scene
        self.base_dir = base_dir
        self.solids: dict[str, Solid] = {o.id: Solid(o, base_dir) for o in scene.objects}
        self.avatar = self._avatar()

    def __getitem__(self, oid: str) -> Solid:
        return self.solids[oid]

    def __iter__(self):
        return iter(self.solids.values())

    def move(self, oid: str, position: list[float], rotation: list[float]) -> None:
        obj = self.solids[oid].obj.model_copy(update={"position": list(position), "rotation": list(rotation)})
        self.solids[oid] = Solid(obj, self.base_dir)

    def main_support(self) -> Solid:
        """The largest static table-height top (where the avatar works)."""
        lo, hi = MAIN_SUPPORT_HEIGHT
        tables = [s for s in self if s.obj.static and s.top and lo <= s.top[0] <= hi]
        tables = tables or [s for s in self if s.obj.static and s.top]
        return max(tables, key=lambda s: s.top_area)

    def support_of(self, oid: str) -> Solid | None:
        """The object directly under ``oid``: highest top within 2 cm below its bottom that overlaps it."""
        me = self.solids[oid]
        best: tuple[float, Solid] | None = None
        for s in self:
            if s.id == oid:
                continue
            for z, poly in s.tops:
                if abs(z - me.z_min) <= 0.02 and poly.intersects(me.footprint):
                    overlap = poly.intersection(me.footprint).area
                    if overlap > 1e-6 and (best is None or z > best[0]):
                        best = (z, s)
        return best[1] if best else None

    def resting_on(self, oid: str) -> list[str]:
        """Objects whose support is ``oid``."""
        return [s.id for s in self if s.id != oid and not s.obj.static and self.support_of(s.id) is self[oid]]

    def _avatar(self) -> AvatarFrame:
        h = self.scene.human
        if h is not None:
            return AvatarFrame(np.asarray(h.position, dtype=np.float64), float(h.yaw))
        # docs/contracts.md#scene: no human → stand in front of the largest table, facing it (its local -y side)
        table = self.main_support()
        c = table.centroid
        n = -table.R[:2, 1]
        n = n / (np.linalg.norm(n) or 1.0)
        pts = np.asarray(table.footprint.exterior.coords)
        depth = float(np.max((pts - c) @ n))
        pos = c + n * (depth + 0.5)
        return AvatarFrame(pos, math.atan2(-n[1], -n[0]))


def polygons_at(local_xy: np.ndarray, yaw: float, centres: np.ndarray) -> np.ndarray:
    """Shapely polygons of a local outline rotated by ``yaw`` and moved to each of ``centres (N, 2)``."""
    c, s = math.cos(yaw), math.sin(yaw)
    rot = local_xy @ np.array([[c, s], [-s, c]])
    coords = rot[None, :, :] + centres[:, None, :]
    return shapely.polygons(coords)
