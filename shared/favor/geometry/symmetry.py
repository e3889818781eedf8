"""Turns of an object about its own vertical axis that leave its shape unchanged.

A glass placed 150 degrees turned about its axis rests exactly as one placed unturned; a hand that
carries it rigidly need not turn it.  :func:`z_turns` says which turns about the object frame's z
axis (through its origin, the centre of the bottom of its bounding box, docs/contracts.md#scene) map the shape
onto itself, and :func:`least_turn` picks, among the target poses that differ by such a turn, the
one nearest to the start pose's rotation.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from favor.schemas.scene import AssetShape, BoxShape, CylinderShape, Shape, SphereShape

CONTINUOUS = None
"""What :func:`z_turns` returns for a shape that every turn about its axis maps onto itself."""
TOLERANCE_M = 5e-4
"""A turn maps a mesh onto itself when no surface sample ends farther than this from the surface, metres
(a 64-sided revolved profile of 5 cm radius is off its circle by 0.06 mm at most)."""
_PROBE = (0.7123, 2.3517)
"""Turns (radians) whose invariance stands for every turn: no discrete symmetry group below 1,000 sides has both."""
_SAMPLES = 600


def z_turns(shape: Shape) -> tuple[float, ...] | None:
    """The turns (radians, 0 first) about the object's z axis that map ``shape`` onto itself, or
    :data:`CONTINUOUS`.  Cylinders and spheres are continuous, a box has the half turn (and the
    quarter turns when its base is square), a library asset what its mesh shows (computed once
    per asset and scale); mesh files get the identity only."""
    if isinstance(shape, (CylinderShape, SphereShape)):
        return CONTINUOUS
    if isinstance(shape, BoxShape):
        sx, sy, _ = shape.size
        return (0.0, math.pi / 2, math.pi, 3 * math.pi / 2) if abs(sx - sy) <= 1e-9 else (0.0, math.pi)
    if isinstance(shape, AssetShape):
        scale = shape.scale if isinstance(shape.scale, (int, float)) else tuple(shape.scale)
        return _asset_turns(shape.name, scale)
    return (0.0,)


@lru_cache(maxsize=256)
def _asset_turns(name: str, scale: float | tuple[float, ...]) -> tuple[float, ...] | None:
    from favor.geometry.assets import asset_mesh
    from favor.geometry.sdf import MeshSDF

    mesh = asset_mesh(name, scale)
    sdf = MeshSDF(mesh)
    points = np.asarray(mesh.sample(_SAMPLES, seed=0), dtype=np.float64)

    def maps_onto_itself(angle: float) -> bool:
        return bool(np.abs(sdf.query(points @ _rz(angle).T).sdf).max() <= TOLERANCE_M)

    if all(maps_onto_itself(a) for a in _PROBE):
        return CONTINUOUS
    return (0.0, *(a for a in (math.pi / 2, math.pi, 3 * math.pi / 2) if maps_onto_itself(a)))


def _rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def least_turn(shape: Shape, T_start: np.ndarray, T_target: np.ndarray) -> np.ndarray:
    """``T_target @ Rz(θ)`` ``(4, 4)`` for the symmetry turn ``θ`` of ``shape`` (:func:`z_turns`) that
    leaves the least rotation between ``T_start`` and the result: the same resting shape, the least
    turn for a hand that carries the object rigidly.  ``T_target`` itself when no turn is nearer."""
    turns = z_turns(shape)
    M = np.asarray(T_start, dtype=np.float64)[:3, :3].T @ np.asarray(T_target, dtype=np.float64)[:3, :3]
    if turns is CONTINUOUS:
        # trace(M Rz(θ)) = (M00 + M11) cos θ + (M01 - M10) sin θ + M22, largest at:
        candidates: tuple[float, ...] = (0.0, math.atan2(M[0, 1] - M[1, 0], M[0, 0] + M[1, 1]))
    else:
        candidates = turns
    best = max(candidates, key=lambda a: float(np.trace(M @ _rz(a))))
    if float(np.trace(M @ _rz(best))) <= float(np.trace(M)) + 1e-9:
        return np.asarray(T_target, dtype=np.float64)
    out = np.array(T_target, dtype=np.float64)
    out[:3, :3] = out[:3, :3] @ _rz(best)
    return out


def other_half_turn(
    shape: Shape, T_start: np.ndarray, T_target: np.ndarray, within_deg: float = 30.0
) -> np.ndarray | None:
    """``T_target @ Rz(π)`` when ``shape`` rests the same half turned and that turns it (about the vertical, from
    ``T_start``) by about as much the other way — within ``within_deg`` of the same magnitude — else None.

    A book or a phone turned by 90° rests the same turned by -90°: the carrying hand may turn either way,
    and one of them may keep its wrist in range where the other cannot.
    """
    turns = z_turns(shape)
    if turns is CONTINUOUS or not any(abs(math.remainder(a - math.pi, 2 * math.pi)) < 1e-9 for a in turns):
        return None
    other = np.array(T_target, dtype=np.float64)
    other[:3, :3] = other[:3, :3] @ _rz(math.pi)

    def yaw_deg(T: np.ndarray) -> float:
        R = np.asarray(T, dtype=np.float64)[:3, :3] @ np.asarray(T_start, dtype=np.float64)[:3, :3].T
        return abs(math.degrees(math.atan2(R[1, 0], R[0, 0])))

    return other if abs(yaw_deg(other) - yaw_deg(T_target)) <= within_deg else None


def same_rest(shape: Shape, T_a: np.ndarray, T_b: np.ndarray, tol_m: float = 1e-3, tol_rad: float = 1e-3) -> bool:
    """Whether the poses ``T_a`` and ``T_b`` put ``shape`` in the same place: the same position (within
    ``tol_m``) and rotations that differ by one of its :func:`z_turns` (within ``tol_rad``)."""
    A, B = np.asarray(T_a, dtype=np.float64), np.asarray(T_b, dtype=np.float64)
    if float(np.linalg.norm(A[:3, 3] - B[:3, 3])) > tol_m:
        return False
    D = A[:3, :3].T @ B[:3, :3]  # = Rz(θ) when they differ by a turn about the object's z axis
    tilt = math.acos(max(-1.0, min(1.0, float(D[2, 2]))))
    if tilt > tol_rad:
        return False
    turn = math.atan2(D[1, 0], D[0, 0])
    turns = z_turns(shape)
    if turns is CONTINUOUS:
        return True
    return any(abs(math.remainder(turn - a, 2 * math.pi)) <= tol_rad for a in turns)
