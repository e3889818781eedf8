"""Geometry: poses, shape meshes, hostile mesh input, the asset library, SDFs, BPS, voxels, supports.

Conventions (docs/contracts.md#scene): world z up, metres; quaternions ``[w, x, y, z]``;
box, cylinder, sphere and asset shapes have their origin at the centre of their
bottom; a mesh keeps its file's frame.  SDFs are positive outside.

Names are imported lazily, so ``import favor.geometry.meshio`` (scene validation)
does not pull in torch or libigl.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_EXPORTS = {
    "transforms": [
        "quat_wxyz_to_rotmat", "rotmat_to_quat_wxyz", "quat_wxyz_to_xyzw", "quat_xyzw_to_wxyz", "yaw_to_quat_wxyz",
        "make_T", "T_from_pose", "pose_from_T", "T_world_object", "invert_T", "apply_T", "rotate_vectors",
    ],
    "primitives": [
        "shape_mesh", "world_mesh", "box_mesh", "cylinder_mesh", "sphere_mesh", "shape_local_aabb", "world_aabb",
    ],
    "meshio": ["MeshInputError", "check_mesh_shape", "load_mesh_shape", "mesh_data_uri"],
    "assets": [
        "AssetSpec", "asset_names", "asset_spec", "asset_mesh", "find_asset", "asset_collision_boxes",
        "container_floor_z",
    ],
    "sdf": [
        "sdf_box", "sdf_cylinder", "sdf_sphere", "sdf_box_centred", "sdf_cylinder_centred", "Primitive",
        "object_primitives", "PrimitiveSet", "MeshSDF", "MeshQuery",
    ],
    "bps": ["bps_basis", "bps_encode", "BPSEncoding"],
    "voxels": ["ObjectVoxels", "voxelize", "voxelize_object", "mesh_hash"],
    "support": [
        "SupportSurface", "ObjectExtent", "object_footprint", "object_extent", "horizontal_surfaces", "top_surface",
        "top_surfaces",
    ],
}  # fmt: skip
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'favor.geometry' has no attribute {name!r}")
    value = getattr(import_module(f"favor.geometry.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
