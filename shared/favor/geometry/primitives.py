"""Triangle meshes for scene shapes, in the object frame or the world.

Object frame (docs/contracts.md#scene): for box, cylinder, sphere and asset shapes the origin
is the centre of the shape's bottom, z up, so the mesh spans ``z ∈ [0, height]``;
a ``mesh`` shape keeps its file's frame, times its scale.  Primitive meshes are
watertight (closed, consistently oriented) so volumes, containment and winding
numbers are meaningful.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from favor.geometry.transforms import T_world_object
from favor.schemas.scene import (
    AssetShape,
    BoxShape,
    CylinderShape,
    MeshShape,
    SceneObject,
    Shape,
    SphereShape,
)
from favor.settings import Limits

CYLINDER_SECTIONS = 64
"""Facets around a cylinder; the polygon's vertices lie on the true circle."""
SPHERE_SUBDIVISIONS = 4
"""Icosphere subdivisions (2562 vertices, volume within 0.3 % of the true sphere)."""


def box_mesh(size: tuple[float, float, float] | list[float]) -> trimesh.Trimesh:
    """Box of extents ``size`` (x, y, z) metres, bottom centre at the origin."""
    sx, sy, sz = (float(v) for v in size)
    return trimesh.creation.box(
        extents=(sx, sy, sz), transform=trimesh.transformations.translation_matrix((0, 0, sz / 2))
    )


def cylinder_mesh(radius: float, height: float, sections: int = CYLINDER_SECTIONS) -> trimesh.Trimesh:
    """Cylinder about z, ``z ∈ [0, height]``, bottom centre at the origin."""
    return trimesh.creation.cylinder(
        radius=float(radius),
        height=float(height),
        sections=sections,
        transform=trimesh.transformations.translation_matrix((0, 0, float(height) / 2)),
    )


def sphere_mesh(radius: float, subdivisions: int = SPHERE_SUBDIVISIONS) -> trimesh.Trimesh:
    """Sphere of ``radius`` resting on the origin: centre at ``(0, 0, radius)``."""
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=float(radius))
    mesh.apply_translation((0.0, 0.0, float(radius)))
    return mesh


def shape_mesh(shape: Shape, base_dir: Path | None = None, limits: Limits | None = None) -> trimesh.Trimesh:
    """The shape as a triangle mesh in the object frame (metres); a new mesh the caller may modify.

    ``base_dir`` is the scene file's folder, used to resolve relative mesh paths;
    ``limits`` bounds mesh input (see :mod:`favor.geometry.meshio`).
    Raises :class:`favor.geometry.meshio.MeshInputError` for unusable mesh shapes and
    ``KeyError`` for an unknown asset name (validation refuses both earlier).
    """
    if isinstance(shape, BoxShape):
        return box_mesh(shape.size)
    if isinstance(shape, CylinderShape):
        return cylinder_mesh(shape.radius, shape.height)
    if isinstance(shape, SphereShape):
        return sphere_mesh(shape.radius)
    if isinstance(shape, MeshShape):
        from favor.geometry.meshio import load_mesh_shape

        return load_mesh_shape(shape, base_dir, limits)
    if isinstance(shape, AssetShape):
        from favor.geometry.assets import asset_mesh

        return asset_mesh(shape.name, shape.scale)
    raise TypeError(f"unknown shape type {type(shape).__name__}")


def world_mesh(obj: SceneObject, base_dir: Path | None = None, limits: Limits | None = None) -> trimesh.Trimesh:
    """The object's mesh placed in the world by ``T_world_object(obj)`` (metres, z up)."""
    mesh = shape_mesh(obj.shape, base_dir, limits)
    mesh.apply_transform(T_world_object(obj))
    return mesh


def shape_local_aabb(shape: Shape, base_dir: Path | None = None, limits: Limits | None = None) -> np.ndarray:
    """Axis-aligned bounds ``(2, 3)`` ``[min, max]`` of the shape in its object frame, metres.

    Exact for box, cylinder and sphere; from the mesh for mesh and asset shapes.
    """
    if isinstance(shape, BoxShape):
        sx, sy, sz = shape.size
        return np.array([[-sx / 2, -sy / 2, 0.0], [sx / 2, sy / 2, sz]])
    if isinstance(shape, CylinderShape):
        r, h = shape.radius, shape.height
        return np.array([[-r, -r, 0.0], [r, r, h]])
    if isinstance(shape, SphereShape):
        r = shape.radius
        return np.array([[-r, -r, 0.0], [r, r, 2 * r]])
    return np.asarray(shape_mesh(shape, base_dir, limits).bounds, dtype=np.float64)


def world_aabb(obj: SceneObject, base_dir: Path | None = None, limits: Limits | None = None) -> np.ndarray:
    """World axis-aligned bounds ``(2, 3)`` ``[min, max]`` of the object, metres.

    Exact for box, cylinder and sphere in any pose; mesh and asset shapes use their vertices.
    """
    T = T_world_object(obj)
    R, t = T[:3, :3], T[:3, 3]
    shape = obj.shape
    if isinstance(shape, SphereShape):
        centre = R @ np.array([0.0, 0.0, shape.radius]) + t
        return np.stack([centre - shape.radius, centre + shape.radius])
    if isinstance(shape, CylinderShape):
        axis = R[:, 2]
        centre = axis * (shape.height / 2) + t
        # a disc of radius r normal to `axis` extends r·sqrt(1 - a_i²) along world axis i
        half = shape.radius * np.sqrt(np.clip(1.0 - axis**2, 0.0, 1.0)) + np.abs(axis) * shape.height / 2
        return np.stack([centre - half, centre + half])
    if isinstance(shape, BoxShape):
        lo, hi = shape_local_aabb(shape)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        pts = corners @ R.T + t
        return np.stack([pts.min(axis=0), pts.max(axis=0)])
    verts = world_mesh(obj, base_dir, limits).vertices
    return np.stack([verts.min(axis=0), verts.max(axis=0)])
