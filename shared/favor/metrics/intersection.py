"""Inside tests and the solid intersection volume (SIV) between a body and an object.

The paper's SIV: voxelize the object, then report the volume of the object voxels that lie inside
the human body, in cm^3 (lower is better).

Why the generalized winding number, not ray parity
--------------------------------------------------
A body mesh here is usually *many closed parts glued into one vertex/face array*: the wooden
mannequin has 29 closed shells (limbs, knuckles, head ...) that overlap at every joint, and an
SMPL-X body is one shell that self-intersects wherever it folds.  Ray parity ("odd number of
surface crossings means inside") is only correct for a single non-self-intersecting shell: a point
inside two overlapping parts crosses both surfaces on its way out, an even count, and is reported
*outside* -- exactly the points deep in the elbow or shoulder where penetration matters most.
``trimesh.Trimesh.contains`` is a parity test: on 10,000 random points in the rest-pose mannequin's
bounding box it finds 836 inside where the union has 908 (72 disagree; ``bench/bench_metrics.py``).

The generalized winding number ``w(p) = (1 / 4 pi) * sum of solid angles of the triangles seen from
p`` counts, for outward-oriented closed parts, how many parts contain ``p``: 0 outside, 1 in one
part, 2 where two overlap.  ``|w| > 0.5`` is therefore the inside test of the *union* of the parts,
it needs no watertightness (a small hole moves ``w`` a little, not from 0 to 1), and an
inward-oriented mesh (``w = -1`` inside) still counts.  libigl's fast winding number (Barill et al.
2018, a tree of dipole expansions, exact near the surface) gives it in ~O(log F) per query; the
exact sum over all faces (``exact=True``) is O(F) per query and kept as the reference.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

import igl
import numpy as np
import trimesh

from favor.metrics._arrays import FloatArray, as_faces, as_points, metric_input_error, positive

INSIDE_WINDING = 0.5
"""``|w| > 0.5`` is inside the union of the parts (0 outside, 1 inside one part, 2 in an overlap)."""

CM3_PER_M3 = 1e6


def winding_numbers(points: Any, vertices: Any, faces: Any, *, exact: bool = False) -> FloatArray:
    """Generalized winding number of each point with respect to a triangle mesh.

    Args:
        points: ``(N, 3)`` query points, metres, any frame (the mesh's).
        vertices: ``(V, 3)`` mesh vertices, metres.
        faces: ``(F, 3)`` integer triangles into ``vertices``.
        exact: sum over every face (O(N F), the reference) instead of libigl's fast winding number.

    Returns:
        ``(N,)`` float64: ~0 outside, ~k inside k overlapping outward-oriented closed parts.
    """
    p = as_points(points, "points")
    v = as_points(vertices, "vertices")
    f = as_faces(faces, "faces", len(v))
    return _winding(p, v, f, exact)


def points_inside(points: Any, vertices: Any, faces: Any, *, exact: bool = False) -> np.ndarray:
    """Which points lie inside the union of the mesh's closed parts (``|winding number| > 0.5``).

    Points outside the mesh's bounding box are answered ``False`` without evaluating the winding
    number.  Shapes and units as in :func:`winding_numbers`; returns ``(N,)`` bool.
    """
    p = as_points(points, "points")
    v = as_points(vertices, "vertices")
    f = as_faces(faces, "faces", len(v))
    return _inside(p, v, f, exact)


def solid_intersection_volume(
    body_vertices: Any,
    body_faces: Any,
    object_voxel_centres: Any,
    voxel_size: float,
    *,
    exact: bool = False,
) -> float:
    """Solid intersection volume (SIV): object volume inside the body, cm^3.

    ``number of object voxel centres inside the body x voxel_size^3``.  The body may be many
    overlapping closed parts in one mesh (see the module docstring); a voxel inside any part counts
    once.  The error against the true intersection volume is at most the voxels cut by the body
    surface, i.e. one voxel layer.

    Args:
        body_vertices: ``(V, 3)`` posed body vertices, metres, same frame as the voxels.
        body_faces: ``(F, 3)`` integer triangles into ``body_vertices``.
        object_voxel_centres: ``(M, 3)`` centres of the filled object voxels, metres (for a trimesh
            mesh: ``mesh.voxelized(pitch).fill().points``, posed into the body's frame).
        voxel_size: voxel edge length, metres (0.002 for 2 mm voxels).
        exact: use the O(F)-per-query exact winding number instead of the fast one.

    Returns:
        The volume in cm^3 (0.0 when no voxel is inside, or when there are no voxels).
    """
    v = as_points(body_vertices, "body_vertices")
    f = as_faces(body_faces, "body_faces", len(v))
    centres = as_points(object_voxel_centres, "object_voxel_centres")
    size = positive(voxel_size, "voxel_size")
    if len(f) == 0:
        raise metric_input_error("body_faces is empty: a body without faces has no inside")
    count = int(np.count_nonzero(_inside(centres, v, f, exact)))
    return count * size**3 * CM3_PER_M3


@dataclass(frozen=True)
class _Parts:
    """A face array split into its closed parts (connected components with every edge shared by
    exactly two of the part's faces) and the rest (open or non-manifold pieces)."""

    closed: tuple[tuple[np.ndarray, np.ndarray], ...]
    """``(faces, vertex ids)`` per closed part."""
    rest: np.ndarray
    """Faces of the parts that are not closed, ``(R, 3)``."""


_PARTS_CACHE: dict[bytes, _Parts] = {}
_PARTS_CACHE_SIZE = 8


def _parts(faces: np.ndarray) -> _Parts:
    """The closed parts of ``faces``, cached by content (a body's faces are the same every frame)."""
    digest = hashlib.blake2b(np.ascontiguousarray(faces).tobytes(), digest_size=16).digest()
    key = digest + str(faces.shape).encode("ascii")
    hit = _PARTS_CACHE.get(key)
    if hit is not None:
        return hit
    labels = trimesh.graph.connected_component_labels(trimesh.graph.face_adjacency(faces), node_count=len(faces))
    closed: list[tuple[np.ndarray, np.ndarray]] = []
    rest: list[np.ndarray] = []
    for label in range(int(labels.max()) + 1 if len(labels) else 0):
        part = faces[labels == label]
        watertight, _ = trimesh.graph.is_watertight(part[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2))
        if watertight:
            closed.append((part, np.unique(part)))
        else:
            rest.append(part)
    parts = _Parts(tuple(closed), np.concatenate(rest) if rest else np.zeros((0, 3), dtype=faces.dtype))
    if len(_PARTS_CACHE) >= _PARTS_CACHE_SIZE:
        _PARTS_CACHE.pop(next(iter(_PARTS_CACHE)))
    _PARTS_CACHE[key] = parts
    return parts


def _inside(points: FloatArray, vertices: FloatArray, faces: np.ndarray, exact: bool) -> np.ndarray:
    inside = np.zeros(len(points), dtype=bool)
    if len(points) == 0 or len(faces) == 0:
        return inside
    # Cheap pre-filter: a point outside the bounding box has winding number ~0, and for a body
    # against one object most voxel centres are far away.
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    candidates = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
    if len(candidates) == 0:
        return inside
    pts = points[candidates]
    # The winding number is a sum over faces, so over parts, and a closed part adds 0 at a point
    # outside its own bounding box.  Summing only the parts whose box holds a point gives the
    # same union test at a fraction of the cost when the points meet few parts (a hand against a
    # mug meets a few knuckle shells of the mannequin's 29, not the torso).
    parts = _parts(faces)
    hits = []
    p_lo, p_hi = pts.min(axis=0), pts.max(axis=0)
    for part_faces, part_vertices in parts.closed:
        corners = vertices[part_vertices]
        c_lo, c_hi = corners.min(axis=0), corners.max(axis=0)
        if np.any(c_lo > p_hi) or np.any(c_hi < p_lo):
            continue  # the part's box misses every point: skip the per-point test
        near = np.flatnonzero(np.all((pts >= c_lo) & (pts <= c_hi), axis=1))
        if len(near):
            hits.append((part_faces, near))
    if len(parts.closed) < 2 or sum(len(f) for f, _ in hits) + len(parts.rest) > len(faces) // 2:
        w = _winding(pts, vertices, faces, exact)  # most of the mesh is needed anyway: one tree
    else:
        w = _winding(pts, vertices, parts.rest, exact) if len(parts.rest) else np.zeros(len(pts))
        for part_faces, near in hits:
            w[near] += _winding(pts[near], vertices, part_faces, exact)
    inside[candidates] = np.abs(w) > INSIDE_WINDING
    return inside


def _winding(points: FloatArray, vertices: FloatArray, faces: np.ndarray, exact: bool) -> FloatArray:
    if len(points) == 0 or len(faces) == 0:
        return np.zeros(len(points))
    if exact:
        return np.asarray(igl.winding_number(vertices, faces, points), dtype=np.float64)
    return np.asarray(igl.fast_winding_number(vertices, faces, points), dtype=np.float64)
