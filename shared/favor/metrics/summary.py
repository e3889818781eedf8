"""One call that measures a generated motion: what the motion stage stores in ``Motion.metrics``.

The motion stage knows the posed body vertices of every frame, the grasp keyframes with the
object posed at each, and the static scene; :func:`summarize_motion` turns that into a
:class:`MotionMetrics`, and :meth:`MotionMetrics.as_dict` into the ``metrics`` mapping of the
motion file.  Set-level measures (APD over samples, PSKL-J against a reference) are not here: the
evaluation command calls :func:`~favor.metrics.average_pairwise_distance` and
:func:`~favor.metrics.pskl_j` on whole sets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from favor.metrics._arrays import MeshLike, as_faces, as_points, metric_input_error, vertex_subset
from favor.metrics.contact import CONTACT_THRESHOLD_M, contact_ratio, hand_object_distance, in_contact
from favor.metrics.intersection import solid_intersection_volume
from favor.metrics.motion_quality import (
    FOOT_CONTACT_HEIGHT_M,
    SdfFn,
    floor_offset,
    foot_skating,
    max_vertex_speed,
    penetration_depth,
)


@dataclass(frozen=True)
class GraspFrame:
    """A grasp (or placement) keyframe as the metrics need it, everything in the world frame."""

    frame: int
    """Index into the motion's frames."""
    object_mesh: MeshLike
    """The grasped object's surface, posed at ``frame``."""
    object_voxel_centres: Any | None = None
    """``(M, 3)`` filled-voxel centres of the object posed at ``frame``, metres; None skips SIV."""
    voxel_size: float | None = None
    """Edge of those voxels, metres; required with ``object_voxel_centres``."""
    hand_vertex_ids: Any | None = None
    """Vertices of the grasping hand, for the hand-object distance; None uses the whole body."""


@dataclass(frozen=True)
class MotionMetrics:
    """Per-motion quality measures; None where the inputs for one were not given."""

    contact_ratio: float | None = None
    """Share of grasp frames with body-object contact within 5 mm (CR), [0, 1]."""
    penetration_cm3: float | None = None
    """Solid intersection volume (SIV) averaged over the grasp frames with voxels, cm^3."""
    hand_object_distance_m: float | None = None
    """Hand-to-object surface distance averaged over the grasp frames, metres (0 = touching)."""
    max_penetration_m: float | None = None
    """Deepest penetration of any vertex into the static scene over the motion, metres."""
    foot_skating_cm_per_frame: float | None = None
    """Mean sliding of planted sole points per frame, cm."""
    foot_skating_cm_per_s: float | None = None
    """The same as a speed, cm/s."""
    floor_offset_m: float | None = None
    """Median height of the lowest sole point above the floor, metres (signed)."""
    max_vertex_speed_m_s: float | None = None
    """Fastest frame-to-frame vertex speed, m/s."""

    def as_dict(self) -> dict[str, float | None]:
        """The ``Motion.metrics`` mapping: every field, None for measures not computed."""
        return asdict(self)


def summarize_motion(
    vertices: Any,
    faces: Any,
    fps: float,
    *,
    grasps: Sequence[GraspFrame] = (),
    sole_vertex_ids: Any | None = None,
    static_sdf: SdfFn | None = None,
    floor_height: float = 0.0,
    contact_threshold: float = CONTACT_THRESHOLD_M,
    contact_height: float = FOOT_CONTACT_HEIGHT_M,
) -> MotionMetrics:
    """Measure one motion.

    Args:
        vertices: ``(T, V, 3)`` posed body vertices per frame, metres, world frame (z-up).
        faces: ``(F, 3)`` body triangles (the body may be many overlapping closed parts).
        fps: frames per second.
        grasps: the grasp keyframes; contact ratio, SIV and hand distance need at least one.
        sole_vertex_ids: sole vertices of both feet, for foot skating and floor offset.
        static_sdf: signed distance of the static scene (positive outside), for penetration depth.
        floor_height: floor level along z, metres.
        contact_threshold: body-object contact distance, metres (5 mm in the paper).
        contact_height: sole height below which a foot is planted, metres.

    Returns:
        :class:`MotionMetrics`.
    """
    v = as_points(vertices, "vertices", ndims=(3,))
    f = as_faces(faces, "faces", v.shape[1])
    n_frames = v.shape[0]
    for g in grasps:
        if not 0 <= g.frame < n_frames:
            raise metric_input_error(f"grasp frame {g.frame} is outside the motion's {n_frames} frames")
        if (g.object_voxel_centres is None) != (g.voxel_size is None):
            raise metric_input_error(f"grasp frame {g.frame}: give object_voxel_centres and voxel_size together")

    cr = siv = hand = None
    if grasps:
        cr = contact_ratio([in_contact(v[g.frame], g.object_mesh, contact_threshold) for g in grasps])
        hand = float(
            np.mean([hand_object_distance(vertex_subset(v[g.frame], g.hand_vertex_ids), g.object_mesh) for g in grasps])
        )
        volumes = [
            solid_intersection_volume(v[g.frame], f, g.object_voxel_centres, g.voxel_size)
            for g in grasps
            if g.object_voxel_centres is not None and g.voxel_size is not None
        ]
        siv = float(np.mean(volumes)) if volumes else None

    skate_frame = skate_s = offset = None
    if sole_vertex_ids is not None:
        soles = vertex_subset(v, sole_vertex_ids, "sole_vertex_ids")
        skating = foot_skating(soles, fps, contact_height=contact_height, floor_height=floor_height)
        skate_frame, skate_s = skating.cm_per_frame, skating.cm_per_s
        offset = floor_offset(soles, floor_height=floor_height)

    depth = penetration_depth(v, static_sdf) if static_sdf is not None else None
    return MotionMetrics(
        contact_ratio=cr,
        penetration_cm3=siv,
        hand_object_distance_m=hand,
        max_penetration_m=depth,
        foot_skating_cm_per_frame=skate_frame,
        foot_skating_cm_per_s=skate_s,
        floor_offset_m=offset,
        max_vertex_speed_m_s=max_vertex_speed(v, fps),
    )
