"""Signed distance fields, POSITIVE OUTSIDE and negative inside (paper eq. 1), metres.

(a) Analytic, differentiable (torch) SDFs of boxes, cylinders (axis z) and
    spheres — exact everywhere: inside, outside, along edges and at corners —
    and :class:`PrimitiveSet`, the minimum over a scene's static obstacles used by
    obstacle avoidance (eq. 5).  Shapes use the scene contract's object frame:
    the origin at the centre of the bottom, so a box of height h spans z ∈ [0, h].
(b) :class:`MeshSDF`: signed distance to an arbitrary triangle mesh (libigl AABB
    tree for the distance, fast winding number for the sign), built once per mesh,
    queried in numpy or through a torch autograd function whose gradient is the
    unit direction away from the closest surface point.

Points are ``(N, 3)`` or ``(B, N, 3)`` (any leading shape) in the world frame.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import igl
import numpy as np
import torch
import trimesh

from favor.geometry.transforms import T_world_object, apply_T, invert_T, make_T

if TYPE_CHECKING:
    from favor.schemas.scene import Scene, SceneObject


def _norm(v: torch.Tensor) -> torch.Tensor:
    """Euclidean norm over the last axis whose gradient at 0 is 0 (``torch.linalg.norm`` gives NaN there)."""
    if not v.requires_grad:
        return torch.linalg.vector_norm(v, dim=-1)  # no gradient wanted: the fused kernel
    sq = (v * v).sum(-1)
    pos = sq > 0
    return torch.where(pos, torch.sqrt(torch.where(pos, sq, torch.ones_like(sq))), torch.zeros_like(sq))


def sdf_box_centred(p: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """Exact SDF ``(...)`` of a box centred at the origin, half extents ``half`` ``(..., 3)``; ``p`` ``(..., 3)``."""
    q = p.abs() - half
    return _norm(q.clamp(min=0.0)) + q.max(dim=-1).values.clamp(max=0.0)


def sdf_cylinder_centred(p: torch.Tensor, radius: torch.Tensor, half_height: torch.Tensor) -> torch.Tensor:
    """Exact SDF ``(...)`` of a z-axis cylinder centred at the origin (``radius``, ``half_height`` ``(...)``)."""
    d = torch.stack([_norm(p[..., :2]) - radius, p[..., 2].abs() - half_height], dim=-1)
    return _norm(d.clamp(min=0.0)) + d.max(dim=-1).values.clamp(max=0.0)


def _local(points: torch.Tensor, T: np.ndarray | torch.Tensor | None, z_offset: float) -> torch.Tensor:
    """World points → the primitive's centred frame (object frame shifted down by ``z_offset``)."""
    p = points if T is None else apply_T(invert_T(np.asarray(T, dtype=np.float64)), points)
    return p - torch.tensor([0.0, 0.0, z_offset], dtype=points.dtype, device=points.device)


def sdf_box(points: torch.Tensor, size: Sequence[float], T_world_object: np.ndarray | None = None) -> torch.Tensor:
    """SDF ``(...)`` of a box of extents ``size`` (x, y, z metres), bottom centre at its object origin."""
    half = torch.tensor(size, dtype=points.dtype) / 2
    return sdf_box_centred(_local(points, T_world_object, float(half[2])), half)


def sdf_cylinder(
    points: torch.Tensor, radius: float, height: float, T_world_object: np.ndarray | None = None
) -> torch.Tensor:
    """SDF ``(...)`` of a z-axis cylinder, bottom centre at its object origin."""
    r = torch.tensor(radius, dtype=points.dtype)
    return sdf_cylinder_centred(_local(points, T_world_object, height / 2), r, r.new_tensor(height / 2))


def sdf_sphere(points: torch.Tensor, radius: float, T_world_object: np.ndarray | None = None) -> torch.Tensor:
    """SDF ``(...)`` of a sphere resting on its object origin (centre at ``(0, 0, radius)``)."""
    return _norm(_local(points, T_world_object, radius)) - radius


@dataclass(frozen=True, eq=False)
class Primitive:
    """One analytic obstacle: ``kind`` box | cylinder | sphere, centred at ``T_world_centre``'s origin.

    ``dims``: box extents ``(x, y, z)``; cylinder ``(radius, height, 0)``; sphere ``(radius, 0, 0)`` (metres).
    """

    kind: str
    T_world_centre: np.ndarray
    dims: tuple[float, float, float]
    owner: str


def object_primitives(obj: SceneObject, base_dir: Path | None = None) -> list[Primitive]:
    """The analytic stand-ins of one scene object, world frame.

    Box, cylinder and sphere shapes are exact.  Asset shapes use the library's collision boxes
    (floor, walls and boards for containers and shelves; the bounding box otherwise); mesh shapes
    the bounding box of the mesh in its own frame, which the object's pose turns into an oriented
    box in the world (tight when the file's axes follow the object, as authors usually make them).
    """
    from favor.geometry.assets import asset_collision_boxes
    from favor.geometry.primitives import shape_local_aabb

    T = T_world_object(obj)
    shape = obj.shape

    def centre_of(c: Sequence[float] | np.ndarray) -> np.ndarray:
        return T @ make_T(np.eye(3), np.asarray(c, dtype=np.float64))

    if shape.type == "box":
        return [Primitive("box", centre_of([0, 0, shape.size[2] / 2]), tuple(shape.size), obj.id)]  # type: ignore[arg-type]
    if shape.type == "cylinder":
        return [Primitive("cylinder", centre_of([0, 0, shape.height / 2]), (shape.radius, shape.height, 0.0), obj.id)]
    if shape.type == "sphere":
        return [Primitive("sphere", centre_of([0, 0, shape.radius]), (shape.radius, 0.0, 0.0), obj.id)]
    if shape.type == "asset":
        boxes = asset_collision_boxes(shape.name, shape.scale)
    else:
        lo, hi = shape_local_aabb(shape, base_dir)
        boxes = [((lo + hi) / 2, hi - lo)]
    return [Primitive("box", centre_of(c), (float(e[0]), float(e[1]), float(e[2])), obj.id) for c, e in boxes]


class PrimitiveSet:
    """Minimum analytic SDF over a set of primitives, batched and differentiable w.r.t. the points.

    ``prims(points)`` with points ``(..., 3)`` (world, metres) gives ``(...)``; an empty set gives +inf.
    """

    def __init__(self, primitives: Iterable[Primitive], dtype: torch.dtype = torch.float32) -> None:
        self.primitives = list(primitives)
        self.dtype = dtype
        by_kind = {k: [p for p in self.primitives if p.kind == k] for k in ("box", "cylinder", "sphere")}
        unknown = {p.kind for p in self.primitives} - set(by_kind)
        if unknown:
            raise ValueError(f"unknown primitive kinds {sorted(unknown)}; allowed: box, cylinder, sphere")
        # owners in evaluation order: boxes, cylinders, spheres
        self.owners = [p.owner for k in by_kind for p in by_kind[k]]
        self._parts: dict[str, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        for kind, prims in by_kind.items():
            if prims:
                T = torch.as_tensor(np.stack([p.T_world_centre for p in prims]), dtype=dtype)
                dims = torch.as_tensor(np.array([p.dims for p in prims]), dtype=dtype)
                self._parts[kind] = (T[:, :3, :3], T[:, :3, 3], dims)

    @classmethod
    def from_objects(
        cls, objects: Iterable[SceneObject], base_dir: Path | None = None, dtype: torch.dtype = torch.float32
    ) -> PrimitiveSet:
        return cls([p for obj in objects for p in object_primitives(obj, base_dir)], dtype)

    @classmethod
    def from_scene(
        cls,
        scene: Scene,
        base_dir: Path | None = None,
        *,
        static_only: bool = True,
        exclude: Iterable[str] = (),
        dtype: torch.dtype = torch.float32,
    ) -> PrimitiveSet:
        """The scene's obstacles: static objects by default, minus the ids in ``exclude``."""
        skip = set(exclude)
        objs = [o for o in scene.objects if (o.static or not static_only) and o.id not in skip]
        return cls.from_objects(objs, base_dir, dtype)

    def __len__(self) -> int:
        return len(self.owners)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned box ``(lo, hi)`` ``(3,)`` holding every primitive (metres).

        A point outside it is outside every primitive (its SDF is positive), so callers after a
        minimum depth can skip it.  An empty set gives an empty box (``lo > hi``).
        """
        if not self.primitives:
            return np.full(3, np.inf), np.full(3, -np.inf)
        lo, hi = self._boxes()
        return lo.min(axis=0), hi.max(axis=0)

    def near(self, lo: np.ndarray, hi: np.ndarray, margin: float) -> PrimitiveSet:
        """The primitives whose box comes within ``margin`` of the box ``[lo, hi]`` (same dtype).

        For any point in ``[lo, hi]`` the subset's SDF equals this set's wherever this set's is at
        most ``margin``, and is above ``margin`` elsewhere: a search that only compares distances
        with gaps up to ``margin`` gets the same answers from far fewer primitives.
        """
        if not self.primitives:
            return self
        box_lo, box_hi = self._boxes()
        reach_lo, reach_hi = np.asarray(lo) - margin, np.asarray(hi) + margin
        keep = np.all((box_lo <= reach_hi) & (box_hi >= reach_lo), axis=1)
        if bool(keep.all()):
            return self
        return PrimitiveSet([p for p, k in zip(self.primitives, keep, strict=True) if k], self.dtype)

    def _boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """``(P, 3)`` lower and upper corners of each primitive's world axis-aligned box."""
        lo, hi = [], []
        for p in self.primitives:
            a, b, c = p.dims
            half = {"box": (a / 2, b / 2, c / 2), "cylinder": (a, a, b / 2), "sphere": (a, a, a)}[p.kind]
            R, t = p.T_world_centre[:3, :3], p.T_world_centre[:3, 3]
            extent = np.abs(R) @ np.asarray(half, dtype=np.float64)
            lo.append(t - extent)
            hi.append(t + extent)
        return np.asarray(lo), np.asarray(hi)

    def per_primitive(self, points: torch.Tensor) -> torch.Tensor:
        """SDF to every primitive, ``(..., K)`` in :attr:`owners` order."""
        lead = points.shape[:-1]
        p = points.reshape(-1, 1, 3)
        out = []
        for kind, (R, t, dims) in self._parts.items():
            R, t, dims = R.to(points), t.to(points), dims.to(points)
            local = torch.einsum("mkj,kji->mki", p - t, R)  # Rᵀ (p − t), per primitive
            if kind == "box":
                out.append(sdf_box_centred(local, dims / 2))
            elif kind == "cylinder":
                out.append(sdf_cylinder_centred(local, dims[:, 0], dims[:, 1] / 2))
            else:
                out.append(_norm(local) - dims[:, 0])
        if not out:
            return points.new_empty((*lead, 0))
        return torch.cat(out, dim=-1).reshape(*lead, -1)

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        if not self.owners:
            return torch.full(points.shape[:-1], float("inf"), dtype=points.dtype, device=points.device)
        return self.per_primitive(points).min(dim=-1).values


@dataclass(frozen=True)
class MeshQuery:
    """Result of :meth:`MeshSDF.query` for ``N`` points (world frame, metres, float64)."""

    sdf: np.ndarray
    """``(N,)`` signed distance, positive outside."""
    closest: np.ndarray
    """``(N, 3)`` closest point on the surface."""
    gradient: np.ndarray
    """``(N, 3)`` unit ∂sdf/∂p: away from the closest point outside, towards it inside."""


class MeshSDF:
    """Signed distance to a triangle mesh placed in the world by ``T_world_object``.

    The AABB tree and the winding-number hierarchy are built once (milliseconds for 5k faces).
    The sign comes from the generalized winding number (inside where it exceeds 0.5), so it is
    exact for watertight meshes and degrades gracefully on meshes with small holes.

    ``exact_within`` (metres): points farther than this from the mesh's bounding box (object
    frame) get the distance to that box instead — a lower bound of their distance, outside for
    certain, its gradient pointing at the box — and skip the tree and the winding number (a few
    microseconds a point).  For callers that only read the SDF near the surface: a grasp's
    penetration, touch and contact terms read a forearm and a hand of which ~90 % lie farther.
    """

    def __init__(
        self, mesh: trimesh.Trimesh, T_world_object: np.ndarray | None = None, exact_within: float | None = None
    ) -> None:
        self.V = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
        self.F = np.ascontiguousarray(mesh.faces, dtype=np.int64)
        self.face_normals = np.asarray(mesh.face_normals, dtype=np.float64)
        self.exact_within = exact_within
        self._box = (self.V.min(axis=0), self.V.max(axis=0))
        self._tree = igl.AABB()
        self._tree.init(self.V, self.F)
        self._wn = igl.FastWindingNumberBVH()
        self._wn.init(self.V, self.F, 2)
        self.set_pose(np.eye(4) if T_world_object is None else T_world_object)

    @classmethod
    def from_object(cls, obj: SceneObject, base_dir: Path | None = None) -> MeshSDF:
        from favor.geometry.primitives import shape_mesh

        return cls(shape_mesh(obj.shape, base_dir), T_world_object(obj))

    def set_pose(self, T_world_object: np.ndarray) -> None:
        """Move the mesh (no rebuild): later queries see it at ``T_world_object`` ``(4, 4)``."""
        self.T_world_object = np.asarray(T_world_object, dtype=np.float64)
        self._T_object_world = invert_T(self.T_world_object)

    def query(self, points: np.ndarray) -> MeshQuery:
        """Signed distance, closest points and gradients for ``points`` ``(N, 3)`` (world)."""
        p = apply_T(self._T_object_world, np.asarray(points, dtype=np.float64).reshape(-1, 3))
        p = np.ascontiguousarray(p)
        if self.exact_within is None:
            sdf, closest, grad = self._exact(p)
        else:
            on_box = np.clip(p, *self._box)
            box_dist = np.linalg.norm(p - on_box, axis=1)
            near = np.flatnonzero(box_dist <= self.exact_within)
            sdf, closest = box_dist, on_box
            grad = (p - on_box) / np.maximum(box_dist, 1e-12)[:, None]
            if near.size:
                sdf[near], closest[near], grad[near] = self._exact(np.ascontiguousarray(p[near]))
        R = self.T_world_object[:3, :3]
        return MeshQuery(sdf, apply_T(self.T_world_object, closest), grad @ R.T)

    def _exact(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """SDF, closest points and gradients of object-frame points ``(N, 3)`` (C-contiguous)."""
        d2, face, closest = self._tree.squared_distance(self.V, self.F, p)
        inside = self._wn.winding_number(p) > 0.5
        dist = np.sqrt(np.maximum(d2, 0.0))
        sdf = np.where(inside, -dist, dist)
        away = p - closest
        safe = np.where(dist > 1e-12, dist, 1.0)[:, None]
        grad = np.where(
            (dist > 1e-12)[:, None], away / safe * np.where(inside, -1.0, 1.0)[:, None], self.face_normals[face]
        )
        return sdf, closest, grad

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """Differentiable SDF ``(...)`` for torch points ``(..., 3)``; the gradient is the unit normal direction."""
        return _MeshSDFFunction.apply(points, self)


class _MeshSDFFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, points: torch.Tensor, field: MeshSDF) -> torch.Tensor:
        q = field.query(points.detach().reshape(-1, 3).cpu().numpy())
        ctx.save_for_backward(torch.as_tensor(q.gradient, dtype=points.dtype, device=points.device))
        ctx.lead = points.shape[:-1]
        return torch.as_tensor(q.sdf, dtype=points.dtype, device=points.device).reshape(ctx.lead)

    @staticmethod
    def backward(ctx: Any, grad_out: torch.Tensor) -> tuple[torch.Tensor, None]:
        (grad,) = ctx.saved_tensors
        return (grad_out.reshape(-1, 1) * grad).reshape(*ctx.lead, 3), None
