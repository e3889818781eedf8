"""Body-object contact: surface distance, the 5 mm contact test, contact ratio, hand distance.

The paper's contact ratio (CR): the share of grasp keyframes in which the body touches the object,
"touching" meaning some body vertex within 5 mm of the object surface.  A vertex *inside* the
object also counts: a hand that sinks 2 cm into a mug is in contact, although every vertex may be
more than 5 mm from the surface.  Penetration is measured separately (SIV, penetration depth).

Distances are unsigned Euclidean distances to the closest point on the triangles (libigl's AABB
tree, exact), in metres.  Inside tests use the generalized winding number of the object mesh, so
scanned objects with small holes still have an inside (see :mod:`favor.metrics.intersection`).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import igl
import numpy as np

from favor.metrics._arrays import (
    FloatArray,
    MeshLike,
    as_points,
    mesh_arrays,
    metric_input_error,
    vertex_subset,
)
from favor.metrics.intersection import _inside

CONTACT_THRESHOLD_M = 0.005
"""The paper's contact threshold: 5 mm."""


def min_distance(points: Any, mesh: MeshLike) -> FloatArray:
    """Unsigned distance from each point to the mesh surface.

    Args:
        points: ``(N, 3)`` query points, metres, in the mesh's frame.
        mesh: a triangle mesh (``trimesh.Trimesh`` or anything with ``vertices`` and ``faces``).

    Returns:
        ``(N,)`` float64 distances, metres; 0 on the surface, positive on both sides of it.
    """
    p = as_points(points, "points")
    v, f = mesh_arrays(mesh, "mesh")
    return _distance(p, v, f)


def in_contact(
    body_vertices: Any,
    object_mesh: MeshLike,
    threshold: float = CONTACT_THRESHOLD_M,
    vertex_ids: Any | None = None,
) -> bool:
    """Whether the body touches the object: a vertex within ``threshold`` of its surface, or inside it.

    Args:
        body_vertices: ``(V, 3)`` posed body vertices, metres, in the object's frame (usually the
            world frame with the object posed at the same frame).
        object_mesh: the posed object surface.
        threshold: contact distance, metres; 5 mm as in the paper.  Inclusive.
        vertex_ids: optional integer ids or a ``(V,)`` boolean mask restricting the test to a subset,
            for example the hand vertices; all vertices by default.

    Returns:
        True when in contact.
    """
    pts = vertex_subset(as_points(body_vertices, "body_vertices"), vertex_ids)
    v, f = mesh_arrays(object_mesh, "object_mesh")
    if not threshold >= 0:
        raise metric_input_error(f"threshold must be >= 0 metres, got {threshold!r}")
    # Only vertices within `threshold` of the object's bounding box can touch it or be inside it;
    # for a whole body against a mug that is a few hundred hand vertices out of tens of thousands.
    lo, hi = v.min(axis=0) - threshold, v.max(axis=0) + threshold
    near = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
    if len(near) == 0:
        return False
    if bool(np.any(_distance(near, v, f) <= threshold)):
        return True
    return bool(np.any(_inside(near, v, f, exact=False)))


def contact_ratio(contacts: Iterable[bool] | np.ndarray) -> float:
    """Contact ratio (CR): the share of grasp keyframes that are in contact, in ``[0, 1]``.

    Args:
        contacts: one flag per grasp keyframe, usually ``in_contact(...)`` of each keyframe.

    Returns:
        ``true flags / number of flags``.  An empty input has no ratio and raises
        ``invalid-metric-input`` rather than returning a number that would look like a measurement.
    """
    flags = np.asarray(list(contacts) if not isinstance(contacts, np.ndarray) else contacts)
    if flags.ndim != 1:
        raise metric_input_error(f"contacts must be one flag per keyframe, got shape {flags.shape}")
    if len(flags) == 0:
        raise metric_input_error("contact ratio of zero keyframes is undefined; pass at least one flag")
    if flags.dtype != bool and not np.all((flags == 0) | (flags == 1)):
        raise metric_input_error("contacts must be booleans (or 0/1)")
    return float(np.count_nonzero(flags)) / len(flags)


def hand_object_distance(hand_vertices: Any, object_mesh: MeshLike) -> float:
    """Distance from the hand to the object surface, metres; 0 when touching or penetrating.

    Args:
        hand_vertices: ``(H, 3)`` hand vertices (778 for a MANO/SMPL-X hand), metres, in the
            object's frame.
        object_mesh: the posed object surface.

    Returns:
        The smallest vertex-to-surface distance, or 0.0 when any hand vertex is inside the object.
        This does not credit the 5 mm contact tolerance: a hand 3 mm away is at 0.003.
    """
    pts = as_points(hand_vertices, "hand_vertices")
    if len(pts) == 0:
        raise metric_input_error("hand_vertices is empty")
    v, f = mesh_arrays(object_mesh, "object_mesh")
    if bool(np.any(_inside(pts, v, f, exact=False))):
        return 0.0
    return float(_distance(pts, v, f).min())


def _distance(points: FloatArray, vertices: FloatArray, faces: np.ndarray) -> FloatArray:
    if len(points) == 0:
        return np.zeros(0)
    sq, _, _ = igl.point_mesh_squared_distance(points, vertices, faces)
    return np.sqrt(np.maximum(np.asarray(sq, dtype=np.float64), 0.0))
