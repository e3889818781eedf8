"""Solid voxelization of objects in their OBJECT frame, done once and then only moved.

The grid is aligned to the object frame: voxel centres sit at ``(k + ½)·pitch``
(metres) for integer ``k``, so a 10 cm cube centred on the origin at 2 mm gives
exactly 50³ voxels.  A voxel is in the solid when the mesh's generalized winding
number at its centre exceeds ½ — exact for watertight meshes, so hollow
containers keep their cavity and only their walls are voxelized.  For meshes
with holes the voxels within half a pitch of the surface are added, so thin
open sheets still get a one-voxel shell.

The search is hierarchical: blocks farther from the surface than their own
radius are classified whole from one winding-number query, and only blocks the
surface passes near are split, down to single voxels.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import igl
import numpy as np
import torch
import trimesh

from favor.geometry import disk_cache

if TYPE_CHECKING:
    from favor.schemas.scene import SceneObject

DEFAULT_PITCH = 0.002
"""Voxel edge, metres (2 mm)."""
_CACHE_SIZE = 64
DISK_KIND = "voxels-v1"
"""The on-disk cache's folder for voxels (bump the version when :func:`_fill` changes what it returns)."""
_cache: OrderedDict[tuple[str, float], ObjectVoxels] = OrderedDict()
_lock = threading.Lock()


@dataclass(frozen=True)
class ObjectVoxels:
    """Filled voxels of one object in its object frame."""

    centres: np.ndarray
    """``(M, 3)`` float64 voxel centres, object frame, metres (read-only)."""
    pitch: float
    """Voxel edge, metres."""
    watertight: bool
    """Whether the source mesh was closed (the fill is exact) or had holes (a shell was added)."""

    @property
    def volume(self) -> float:
        """Solid volume, m³ (voxel count × pitch³)."""
        return len(self.centres) * self.pitch**3

    def world_centres(self, T_world_object: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Voxel centres ``(M, 3)`` placed by ``T_world_object`` ``(4, 4)``.

        A torch transform gives a torch result differentiable w.r.t. the transform
        (for optimizing a hand-to-object pose); numpy gives float64 numpy.
        """
        if isinstance(T_world_object, torch.Tensor):
            c = torch.tensor(self.centres, dtype=T_world_object.dtype, device=T_world_object.device)
            return c @ T_world_object[:3, :3].T + T_world_object[:3, 3]
        T = np.asarray(T_world_object, dtype=np.float64)
        return self.centres @ T[:3, :3].T + T[:3, 3]


def mesh_hash(mesh: trimesh.Trimesh) -> str:
    """SHA-256 of a mesh's vertices (float64) and faces (int64): equal geometry, equal hash."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


def _cube_offsets(s: int) -> np.ndarray:
    r = np.arange(s)
    return np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)


def _fill(mesh: trimesh.Trimesh, pitch: float) -> tuple[np.ndarray, bool]:
    V = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    F = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    tree = igl.AABB()
    tree.init(V, F)
    wn = igl.FastWindingNumberBVH()
    wn.init(V, F, 2)
    closed = bool(mesh.is_watertight)

    # one voxel of margin: a shell reaches half a pitch beyond the surface (and flat sheets have no extent)
    k_lo = np.floor(V.min(axis=0) / pitch).astype(np.int64) - 1
    n = np.ceil(V.max(axis=0) / pitch).astype(np.int64) + 1 - k_lo
    size = 1 << max(0, int(np.ceil(np.log2(max(n.max() / 8, 1)))))  # ≤ 8 top-level blocks per axis
    axes = [np.arange(0, ni, size) for ni in n]
    cells = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    found: list[np.ndarray] = []

    def centre(origins: np.ndarray, s: int) -> np.ndarray:
        return np.ascontiguousarray((k_lo + origins + s / 2) * pitch)

    while len(cells):
        p = centre(cells, size)
        if size == 1:
            inside = wn.winding_number(p) > 0.5
            if not closed:  # a shell for meshes with holes
                inside |= np.sqrt(tree.squared_distance(V, F, p)[0]) <= pitch / 2
            found.append(cells[inside])
            break
        dist = np.sqrt(tree.squared_distance(V, F, p)[0])
        reach = (size - 1) / 2 * pitch * np.sqrt(3.0)
        far = dist > reach * (1 + 1e-9) + (0.0 if closed else pitch / 2)
        far_in = cells[far][wn.winding_number(p[far]) > 0.5]
        if len(far_in):
            vox = (far_in[:, None, :] + _cube_offsets(size)[None]).reshape(-1, 3)
            found.append(vox[(vox < n).all(axis=1)])
        half = size // 2
        near = cells[~far]
        cells = (near[:, None, :] + _cube_offsets(2)[None] * half).reshape(-1, 3)
        cells = cells[(cells < n).all(axis=1)]
        size = half
    idx = np.concatenate(found) if found else np.zeros((0, 3), dtype=np.int64)
    idx = idx[np.lexsort(idx.T[::-1])]
    return (k_lo + idx + 0.5) * pitch, closed


def voxelize(mesh: trimesh.Trimesh, pitch: float = DEFAULT_PITCH, use_cache: bool = True) -> ObjectVoxels:
    """Filled voxels of ``mesh`` (its own frame, metres) at ``pitch``; cached per (mesh hash, pitch).

    Cached in memory and on disk (:mod:`favor.geometry.disk_cache`), so a new process reuses an
    earlier one's voxels.  ``use_cache=False`` neither reads nor fills either cache (benchmarks,
    one-off meshes).
    """
    if not pitch > 0:
        raise ValueError(f"pitch must be positive metres, got {pitch}")
    if len(mesh.faces) == 0:
        raise ValueError("cannot voxelize a mesh without faces")
    key = (mesh_hash(mesh), float(pitch))
    with _lock:
        if use_cache and key in _cache:
            _cache.move_to_end(key)
            return _cache[key]
    stored = disk_cache.load(DISK_KIND, f"{key[0]}-{key[1]:.6g}") if use_cache else None
    if stored is not None and stored["centres"].ndim == 2 and stored["centres"].shape[1:] == (3,):
        centres, closed = stored["centres"].astype(np.float64), bool(stored["closed"])
    else:
        centres, closed = _fill(mesh, float(pitch))
        if use_cache:
            disk_cache.store(DISK_KIND, f"{key[0]}-{key[1]:.6g}", {"centres": centres, "closed": np.array(closed)})
    centres.flags.writeable = False
    vox = ObjectVoxels(centres, float(pitch), closed)
    if not use_cache:
        return vox
    with _lock:
        _cache[key] = vox
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return vox


def voxelize_object(obj: SceneObject, base_dir: Path | None = None, pitch: float = DEFAULT_PITCH) -> ObjectVoxels:
    """Voxels of a scene object's shape in its object frame; place them with ``world_centres(T_world_object(obj))``."""
    from favor.geometry.primitives import shape_mesh

    return voxelize(shape_mesh(obj.shape, base_dir), pitch)


def clear_cache() -> None:
    """Drop every cached voxelization."""
    with _lock:
        _cache.clear()
