"""Solid building blocks for the procedural asset library (metres, z up, watertight meshes).

Every helper returns a closed, outward-oriented :class:`trimesh.Trimesh`;
:func:`union` and :func:`difference` combine them with exact booleans
(manifold3d), so an asset is one solid whose volume, winding number and
cavities mean what they say.  Profiles for :func:`revolve` are ``(r, z)``
pairs in the half-plane ``r >= 0`` and are turned about the z axis.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import shapely.geometry as sg
import trimesh

SECTIONS = 48
"""Facets around revolved and cylindrical parts."""


def outward(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Flip the faces of a closed mesh whose normals point inwards (negative volume)."""
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _T(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    return trimesh.transformations.translation_matrix((x, y, z))


def union(*meshes: trimesh.Trimesh) -> trimesh.Trimesh:
    """Boolean union of solids (exact, manifold3d)."""
    if len(meshes) == 1:
        return meshes[0]
    return outward(trimesh.boolean.union(list(meshes), engine="manifold"))


def difference(solid: trimesh.Trimesh, *cutters: trimesh.Trimesh) -> trimesh.Trimesh:
    """``solid`` minus every cutter (exact, manifold3d)."""
    return outward(trimesh.boolean.difference([solid, *cutters], engine="manifold"))


def intersection(*meshes: trimesh.Trimesh) -> trimesh.Trimesh:
    """Boolean intersection of solids (exact, manifold3d)."""
    return outward(trimesh.boolean.intersection(list(meshes), engine="manifold"))


def slab(size: Sequence[float], x: float = 0.0, y: float = 0.0, z0: float = 0.0) -> trimesh.Trimesh:
    """Box of extents ``size`` whose bottom face is centred at ``(x, y, z0)``."""
    return trimesh.creation.box(extents=size, transform=_T(x, y, z0 + size[2] / 2))


def cylinder(
    radius: float, height: float, x: float = 0.0, y: float = 0.0, z0: float = 0.0, sections: int = SECTIONS
) -> trimesh.Trimesh:
    """Upright cylinder whose bottom disc is centred at ``(x, y, z0)``."""
    return trimesh.creation.cylinder(
        radius=radius, height=height, sections=sections, transform=_T(x, y, z0 + height / 2)
    )


def rod(p0: Sequence[float], p1: Sequence[float], radius: float, sections: int = 24) -> trimesh.Trimesh:
    """Cylinder of ``radius`` from point ``p0`` to point ``p1``."""
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    return trimesh.creation.cylinder(radius=radius, segment=np.stack([a, b]), sections=sections)


def revolve(profile: Sequence[Sequence[float]], sections: int = SECTIONS) -> trimesh.Trimesh:
    """Solid of revolution about z from a closed ``(r, z)`` profile.

    A profile that starts and ends on the axis (``r = 0``) gives a solid body; one
    that never touches the axis gives a ring (a shell, a lamp shade).
    """
    pts = np.asarray(profile, dtype=np.float64)
    if np.allclose(pts[0], pts[-1]):
        pts = pts[:-1]
    if pts[0, 0] != 0.0 or pts[-1, 0] != 0.0:
        pts = np.vstack([pts, pts[:1]])  # a ring: close the loop explicitly
    return outward(trimesh.creation.revolve(pts, sections=sections))


def vessel(
    outer: Callable[[np.ndarray], np.ndarray],
    height: float,
    wall: float,
    floor: float,
    n: int = 16,
    sections: int = SECTIONS,
) -> trimesh.Trimesh:
    """An open-topped vessel: outer radius ``outer(z)`` for ``z ∈ [0, height]``, walls ``wall`` thick
    (measured horizontally), a floor ``floor`` thick; the cavity is open at ``z = height``."""
    zo = np.linspace(0.0, height, n)
    zi = np.linspace(height, floor, n)
    ro, ri = outer(zo), outer(zi) - wall
    if (ri <= 0).any():
        raise ValueError("vessel walls are thicker than its radius")
    profile = [(0.0, 0.0), *zip(ro, zo, strict=True), *zip(ri, zi, strict=True), (0.0, floor)]
    return revolve(profile, sections)


def extrude(polygon: sg.Polygon, height: float, z0: float = 0.0) -> trimesh.Trimesh:
    """Extrude an xy ``polygon`` from ``z0`` up by ``height``."""
    return outward(trimesh.creation.extrude_polygon(polygon, height, transform=_T(z=z0)))


def rounded_slab(
    sx: float, sy: float, sz: float, radius: float, x: float = 0.0, y: float = 0.0, z0: float = 0.0
) -> trimesh.Trimesh:
    """A slab with rounded vertical edges (a phone, a cutting board), bottom centred at ``(x, y, z0)``."""
    r = min(radius, 0.49 * min(sx, sy))
    core = sg.box(x - sx / 2 + r, y - sy / 2 + r, x + sx / 2 - r, y + sy / 2 - r)
    return extrude(core.buffer(r, quad_segs=6), sz, z0)


def side_profile(coords_xz: Sequence[Sequence[float]], thickness: float, y: float = 0.0) -> trimesh.Trimesh:
    """A prism: the polygon given in the xz plane, extruded ``thickness`` along y, centred on ``y``."""
    mesh = trimesh.creation.extrude_polygon(sg.Polygon(coords_xz), thickness)
    # rotate +90° about x: polygon y → world z, extrusion z → world −y; then centre on y
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
    mesh.apply_translation((0.0, y + thickness / 2, 0.0))
    return outward(mesh)


def front_profile(coords_yz: Sequence[Sequence[float]], length: float, x: float = 0.0) -> trimesh.Trimesh:
    """A prism: the polygon given in the yz plane, extruded ``length`` along x, centred on ``x``."""
    mesh = side_profile(coords_yz, length)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (0, 0, 1)))  # x → −y, y → x
    mesh.apply_translation((x, 0.0, 0.0))
    return outward(mesh)


def open_box(sx: float, sy: float, sz: float, wall: float, floor: float, corner: float = 0.0) -> trimesh.Trimesh:
    """An open-topped box (tray, basket): outer extents ``(sx, sy, sz)``, walls and floor as given."""
    if corner > 0:
        outer = rounded_slab(sx, sy, sz, corner)
        inner = rounded_slab(sx - 2 * wall, sy - 2 * wall, sz, max(corner - wall, 1e-3), z0=floor)
    else:
        outer = slab((sx, sy, sz))
        inner = slab((sx - 2 * wall, sy - 2 * wall, sz), z0=floor)
    return difference(outer, inner)


def ellipsoid(rx: float, ry: float, rz: float, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> trimesh.Trimesh:
    """Ellipsoid with semi-axes ``(rx, ry, rz)`` centred at ``(x, y, z)``."""
    mesh = trimesh.creation.icosphere(subdivisions=3)
    mesh.apply_transform(np.diag([rx, ry, rz, 1.0]))
    mesh.apply_translation((x, y, z))
    return mesh


def side_handle(
    body_radius: float, z_low: float, z_high: float, reach: float, tube: float, direction: float = 1.0
) -> trimesh.Trimesh:
    """A loop handle in the xz plane on the ``direction``·x side of a round body of ``body_radius``:
    spans ``z_low … z_high``, sticks out ``reach`` beyond the body, tube radius ``tube``.  Only the part
    outside ``body_radius − 2 mm`` is kept, so it fuses with walls at least 2 mm thick without
    entering the cavity behind them."""
    zc, ring_r = (z_low + z_high) / 2, (z_high - z_low) / 2
    ring = trimesh.creation.torus(major_radius=ring_r, minor_radius=tube, major_sections=40, minor_sections=12)
    ring.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
    ring.apply_translation((direction * (body_radius + reach - ring_r - tube), 0.0, zc))
    x_in, width = body_radius - 0.002, reach + 0.01
    keep = slab((width, 4 * tube, 2 * ring_r + 4 * tube), x=direction * (x_in + width / 2), z0=zc - ring_r - 2 * tube)
    return intersection(outward(ring), keep)
