"""Input checks shared by the metric modules: arrays, meshes, the one error type.

Metrics take plain arrays (numpy, or anything ``np.asarray`` understands, including CPU torch
tensors, detached here) and trimesh-like meshes (anything with ``vertices`` and ``faces``), so
they work with any body model.  Shapes are checked once at the entry of each public function; a
wrong shape is a :class:`~favor.errors.FavorError` of type ``invalid-metric-input`` that names the
argument, the shape it got and the shapes it accepts.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from favor.errors import FavorError

FloatArray = np.ndarray
"""A float64 numpy array; shapes and units are given in each docstring."""


class MeshLike(Protocol):
    """What the metrics need from a mesh: ``trimesh.Trimesh`` satisfies it."""

    @property
    def vertices(self) -> Any: ...

    @property
    def faces(self) -> Any: ...


def metric_input_error(detail: str) -> FavorError:
    """The error every metric raises for input it cannot measure."""
    return FavorError("invalid-metric-input", detail, 422, "Invalid metric input")


def as_float_array(x: Any, name: str) -> FloatArray:
    """``x`` as a C-contiguous float64 array (torch tensors are detached and moved to the CPU)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    try:
        arr = np.ascontiguousarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise metric_input_error(f"{name} must be a numeric array, got {type(x).__name__}") from e
    if not np.all(np.isfinite(arr)):
        raise metric_input_error(f"{name} contains NaN or infinite values")
    return arr


def as_points(x: Any, name: str, ndims: tuple[int, ...] = (2,), dim: int = 3) -> FloatArray:
    """A float64 array whose last axis has ``dim`` entries and whose rank is one of ``ndims``.

    ``ndims=(2,)`` means ``(N, 3)``; ``ndims=(2, 3)`` accepts ``(N, 3)`` or ``(T, N, 3)``.
    """
    arr = as_float_array(x, name)
    if arr.ndim not in ndims or arr.shape[-1] != dim:
        allowed = " or ".join(_shape_text(n, dim) for n in ndims)
        raise metric_input_error(f"{name} must have shape {allowed}, got {tuple(arr.shape)}")
    return arr


def as_faces(x: Any, name: str, num_vertices: int) -> np.ndarray:
    """Triangle indices ``(F, 3)`` as C-contiguous int64, each in ``[0, num_vertices)``."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    arr = np.asarray(x)
    if arr.ndim != 2 or arr.shape[1] != 3 or not np.issubdtype(arr.dtype, np.integer):
        raise metric_input_error(f"{name} must be integer triangles of shape (F, 3), got {arr.dtype} {arr.shape}")
    if arr.size and (arr.min() < 0 or arr.max() >= num_vertices):
        raise metric_input_error(f"{name} index a vertex outside [0, {num_vertices}); got [{arr.min()}, {arr.max()}]")
    return np.ascontiguousarray(arr, dtype=np.int64)


def mesh_arrays(mesh: MeshLike, name: str = "mesh") -> tuple[FloatArray, np.ndarray]:
    """``(vertices (V, 3) float64, faces (F, 3) int64)`` of a trimesh-like mesh with at least one face."""
    if not (hasattr(mesh, "vertices") and hasattr(mesh, "faces")):
        raise metric_input_error(f"{name} must be a triangle mesh with vertices and faces, got {type(mesh).__name__}")
    vertices = as_points(mesh.vertices, f"{name}.vertices")
    faces = as_faces(mesh.faces, f"{name}.faces", len(vertices))
    if len(faces) == 0:
        raise metric_input_error(f"{name} has no faces")
    return vertices, faces


def positive(value: float, name: str) -> float:
    """``value`` as a float, rejecting zero, negative and non-finite values."""
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise metric_input_error(f"{name} must be a positive number, got {value!r}")
    return v


def vertex_subset(vertices: FloatArray, vertex_ids: Any | None, name: str = "vertex_ids") -> FloatArray:
    """``vertices[..., vertex_ids, :]`` with the ids checked; all vertices when ``vertex_ids`` is None."""
    if vertex_ids is None:
        return vertices
    ids = np.asarray(vertex_ids)
    if ids.dtype == bool:
        if ids.shape != (vertices.shape[-2],):
            raise metric_input_error(f"{name} as a mask must have shape ({vertices.shape[-2]},), got {ids.shape}")
        ids = np.flatnonzero(ids)
    if ids.ndim != 1 or not np.issubdtype(ids.dtype, np.integer) or len(ids) == 0:
        raise metric_input_error(f"{name} must be a non-empty 1-D integer array or a boolean mask")
    n = vertices.shape[-2]
    if ids.min() < -n or ids.max() >= n:
        raise metric_input_error(f"{name} must index the {n} vertices; got [{ids.min()}, {ids.max()}]")
    return vertices[..., ids, :]


def _shape_text(ndim: int, dim: int) -> str:
    lead = {1: "", 2: "N, ", 3: "T, N, ", 4: "B, T, N, "}.get(ndim, "..., ")
    return f"({lead}{dim})"
