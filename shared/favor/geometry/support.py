"""Support surfaces: where things can rest, in world coordinates (metres, z up).

For placement code: each object's world bounding box, its footprint (the
convex hull of its outline seen from above, a shapely polygon in world x, y),
its top height, and the upward-facing horizontal surfaces of its mesh grouped
by height (a shelf's boards, a container's floor, a table top).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import shapely
from shapely.geometry import MultiPoint, Polygon

from favor.geometry.primitives import world_aabb, world_mesh

if TYPE_CHECKING:
    from favor.schemas.scene import Scene, SceneObject

UP_COS = float(np.cos(np.radians(10.0)))
"""A face is horizontal-up when its normal is within 10° of +z."""
HEIGHT_BIN = 0.005
"""Upward faces within 5 mm of height form one surface."""


@dataclass(frozen=True)
class SupportSurface:
    """One horizontal, upward-facing surface of an object, world frame."""

    object_id: str
    z: float
    """Height of the surface, metres."""
    polygon: Polygon
    """Its outline in world x, y (may be a MultiPolygon for split surfaces, e.g. two compartments)."""

    @property
    def area(self) -> float:
        """m²."""
        return float(self.polygon.area)


@dataclass(frozen=True)
class ObjectExtent:
    """An object's world bounds and footprint."""

    object_id: str
    aabb: np.ndarray
    """``(2, 3)`` ``[min, max]``, metres."""
    footprint: Polygon
    """Convex hull of the object's outline projected on the floor plane (world x, y)."""

    @property
    def top_z(self) -> float:
        return float(self.aabb[1, 2])

    @property
    def bottom_z(self) -> float:
        return float(self.aabb[0, 2])


def object_footprint(obj: SceneObject, base_dir: Path | None = None) -> Polygon:
    """Convex hull of the object's world vertices projected on x, y (a shapely Polygon, metres)."""
    verts = world_mesh(obj, base_dir).vertices
    hull = MultiPoint([tuple(p) for p in np.unique(np.round(verts[:, :2], 9), axis=0)]).convex_hull
    if not isinstance(hull, Polygon):  # a degenerate (zero-area) outline
        hull = hull.buffer(1e-6)
    return hull


def object_extent(obj: SceneObject, base_dir: Path | None = None) -> ObjectExtent:
    """World AABB (exact for primitives) and footprint of one object."""
    return ObjectExtent(obj.id, world_aabb(obj, base_dir), object_footprint(obj, base_dir))


def horizontal_surfaces(obj: SceneObject, base_dir: Path | None = None, min_area: float = 1e-4) -> list[SupportSurface]:
    """The object's upward-facing horizontal surfaces (world), grouped by height, highest first.

    Surfaces smaller than ``min_area`` m² (a rim, a knob) are left out.
    """
    mesh = world_mesh(obj, base_dir)
    up = mesh.face_normals[:, 2] > UP_COS
    if not up.any():
        return []
    tris = mesh.triangles[up]
    heights = tris[:, :, 2].mean(axis=1)
    bins = np.round(heights / HEIGHT_BIN).astype(np.int64)
    out: list[SupportSurface] = []
    for b in np.unique(bins):
        sel = bins == b
        polys = [Polygon(t[:, :2]) for t in tris[sel]]
        area = float(np.sum([p.area for p in polys]))
        if area < min_area:
            continue
        shape = shapely.union_all([p.buffer(1e-7, join_style="mitre") for p in polys if p.area > 0])
        z = float(np.average(heights[sel], weights=[p.area + 1e-15 for p in polys]))
        out.append(SupportSurface(obj.id, z, shape))
    return sorted(out, key=lambda s: -s.z)


def top_surface(obj: SceneObject, base_dir: Path | None = None) -> SupportSurface:
    """The highest horizontal surface; for an object without one (a sphere), its footprint at its top."""
    surfaces = horizontal_surfaces(obj, base_dir)
    if surfaces:
        return surfaces[0]
    ext = object_extent(obj, base_dir)
    return SupportSurface(obj.id, ext.top_z, ext.footprint)


def top_surfaces(scene: Scene, base_dir: Path | None = None, static_only: bool = False) -> list[SupportSurface]:
    """The top surface of every object (only static ones with ``static_only``), in scene order."""
    return [top_surface(o, base_dir) for o in scene.objects if o.static or not static_only]
