"""Quality measures, as the FAVOR paper defines them (docs/contracts.md#quality-measures).

Plain functions on plain arrays (metres, seconds, z-up world) and trimesh-like meshes, so they work
with any body model:

* contact -- :func:`min_distance`, :func:`in_contact`, :func:`contact_ratio` (CR),
  :func:`hand_object_distance`
* solid intersection -- :func:`solid_intersection_volume` (SIV, cm^3), :func:`points_inside`,
  :func:`winding_numbers`
* diversity -- :func:`average_pairwise_distance` (APD, m), :func:`pairwise_distances`
* smoothness -- :func:`pskl_j` (PSKL-J, both directions), :func:`power_spectra`
* motion quality -- :func:`foot_skating`, :func:`penetration_depth`, :func:`max_vertex_speed`,
  :func:`floor_offset`
* :func:`summarize_motion` -- the per-motion set for ``Motion.metrics``

Invalid input raises :class:`~favor.errors.FavorError` of type ``invalid-metric-input``.
"""

from favor.metrics.contact import (
    CONTACT_THRESHOLD_M,
    contact_ratio,
    hand_object_distance,
    in_contact,
    min_distance,
)
from favor.metrics.diversity import average_pairwise_distance, mean_per_vertex_distance, pairwise_distances
from favor.metrics.intersection import points_inside, solid_intersection_volume, winding_numbers
from favor.metrics.motion_quality import (
    FOOT_CONTACT_HEIGHT_M,
    FootSkating,
    SdfFn,
    floor_offset,
    foot_skating,
    max_vertex_speed,
    penetration_depth,
)
from favor.metrics.spectrum import PSKL, joint_accelerations, kl_divergence, power_spectra, pskl_j
from favor.metrics.summary import GraspFrame, MotionMetrics, summarize_motion

__all__ = [
    "CONTACT_THRESHOLD_M",
    "FOOT_CONTACT_HEIGHT_M",
    "PSKL",
    "FootSkating",
    "GraspFrame",
    "MotionMetrics",
    "SdfFn",
    "average_pairwise_distance",
    "contact_ratio",
    "floor_offset",
    "foot_skating",
    "hand_object_distance",
    "in_contact",
    "joint_accelerations",
    "kl_divergence",
    "max_vertex_speed",
    "mean_per_vertex_distance",
    "min_distance",
    "pairwise_distances",
    "penetration_depth",
    "points_inside",
    "power_spectra",
    "pskl_j",
    "solid_intersection_volume",
    "summarize_motion",
    "winding_numbers",
]
