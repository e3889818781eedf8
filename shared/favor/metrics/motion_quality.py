"""Physical plausibility of a motion: foot skating, penetration depth, vertex speed, floor offset.

All take plain arrays in the world frame (z-up, metres, the product's convention; ``up_axis``
changes it) so they work for any body model: pass the sole vertices of the body mesh, or foot
joints, or any other points.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from favor.metrics._arrays import FloatArray, as_float_array, as_points, metric_input_error, positive

SdfFn = Callable[[np.ndarray], Any]
"""``sdf(points (N, 3) float64 metres) -> (N,)`` signed distance in metres, positive outside."""

FOOT_CONTACT_HEIGHT_M = 0.02
"""A sole point at most 2 cm above the floor counts as planted."""


@dataclass(frozen=True)
class FootSkating:
    """How far planted feet slide.

    Averages are over planted (point, frame-to-frame) steps: a step of a point is planted when the
    point is at most ``contact_height`` above the floor at both of its frames.
    """

    cm_per_frame: float
    """Mean horizontal displacement per planted step, cm."""
    cm_per_s: float
    """The same as a speed: ``cm_per_frame * fps``, cm/s."""
    planted_fraction: float
    """Share of all (point, step) pairs that are planted, in [0, 1]."""
    skating_fraction: float | None
    """Share of planted steps faster than ``velocity_threshold``; None when no threshold was given."""


def foot_skating(
    foot_points: Any,
    fps: float,
    *,
    contact_height: float = FOOT_CONTACT_HEIGHT_M,
    floor_height: float = 0.0,
    velocity_threshold: float | None = None,
    up_axis: int = 2,
) -> FootSkating:
    """Horizontal sliding of feet while they are planted on the floor.

    Each point is judged on its own: on a rolling foot the heel points lift while the toe points
    stay planted, and only the planted ones are counted.  Lifted steps never count, however fast.

    Args:
        foot_points: ``(T, K, 3)`` positions of ``K`` foot points per frame (sole vertices of one or
            both feet, or foot joints), metres; ``(T, 3)`` for a single point.
        fps: frames per second.
        contact_height: planted when at most this far above ``floor_height``, metres.  2 cm suits
            sole vertices; for joints add the joint's standing height (a toe joint sits ~3 cm up).
        floor_height: floor level along ``up_axis``, metres.
        velocity_threshold: optional horizontal speed, m/s, above which a planted step is "skating"
            (reported as ``skating_fraction``).
        up_axis: index of the vertical axis (2 for the z-up world).

    Returns:
        :class:`FootSkating`; all zeros when no step is planted (nothing could skate).
    """
    x = _as_track(foot_points, "foot_points")
    rate = positive(fps, "fps")
    up = _axis(up_axis)
    if velocity_threshold is not None:
        positive(velocity_threshold, "velocity_threshold")
    h = x[..., up] - float(floor_height)  # (T, K)
    planted = (h[:-1] <= contact_height) & (h[1:] <= contact_height)  # (T-1, K)
    horizontal = np.delete(x, up, axis=-1)
    step = np.linalg.norm(np.diff(horizontal, axis=0), axis=-1)  # (T-1, K) metres
    n_steps = planted.size
    n_planted = int(np.count_nonzero(planted))
    if n_planted == 0:
        return FootSkating(0.0, 0.0, 0.0, 0.0 if velocity_threshold is not None else None)
    per_frame_m = float(step[planted].mean())
    skating = None
    if velocity_threshold is not None:
        skating = float(np.count_nonzero(step[planted] * rate > velocity_threshold)) / n_planted
    return FootSkating(
        cm_per_frame=per_frame_m * 100.0,
        cm_per_s=per_frame_m * rate * 100.0,
        planted_fraction=n_planted / n_steps,
        skating_fraction=skating,
    )


def penetration_depth(points: Any, sdf_fn: SdfFn, *, chunk_size: int = 1 << 16) -> float:
    """Deepest penetration of any point into static geometry given by its signed distance, metres.

    Args:
        points: ``(N, 3)`` or ``(T, N, 3)`` points (body vertices over a motion), metres, in the
            frame the SDF expects.
        sdf_fn: ``sdf(points (M, 3)) -> (M,)`` signed distance in metres, positive outside -- any
            implementation (analytic, mesh-based, a neural SDF).  For several objects pass the
            minimum of their SDFs.
        chunk_size: points per ``sdf_fn`` call, to bound the memory of expensive SDFs.

    Returns:
        ``max(0, -min sdf)``: 0.0 when nothing is inside, otherwise the largest depth.
    """
    p = as_points(points, "points", ndims=(2, 3)).reshape(-1, 3)
    if chunk_size < 1:
        raise metric_input_error(f"chunk_size must be >= 1, got {chunk_size}")
    lowest = np.inf
    for start in range(0, len(p), chunk_size):
        block = p[start : start + chunk_size]
        d = as_float_array(sdf_fn(block), "sdf_fn(points)")
        if d.shape not in ((len(block),), (len(block), 1)):
            raise metric_input_error(f"sdf_fn must return one distance per point, shape ({len(block)},); got {d.shape}")
        lowest = min(lowest, float(d.min()))
    if not np.isfinite(lowest):
        return 0.0
    return max(0.0, -lowest)


def max_vertex_speed(vertices: Any, fps: float) -> float:
    """Largest frame-to-frame speed of any vertex, m/s (catches pops and teleports).

    Args:
        vertices: ``(T, V, 3)`` vertex (or joint) positions, metres.
        fps: frames per second.

    Returns:
        ``max over t, v of |x[t+1, v] - x[t, v]| * fps``; 0.0 for fewer than two frames.
    """
    x = as_points(vertices, "vertices", ndims=(3,))
    rate = positive(fps, "fps")
    if x.shape[0] < 2 or x.shape[1] == 0:
        return 0.0
    step = np.diff(x, axis=0)
    return float(np.sqrt(np.einsum("tvi,tvi->tv", step, step).max()) * rate)  # the root of the largest square


def floor_offset(sole_points: Any, *, floor_height: float = 0.0, up_axis: int = 2) -> float:
    """How far the feet sit above (+) or below (-) the floor, metres.

    The lowest sole point of each frame is the foot that stands; its signed height is taken per
    frame and the median over frames is returned, so brief steps or a jump do not move it.

    Args:
        sole_points: ``(T, K, 3)`` sole points of both feet per frame, metres; ``(K, 3)`` for one frame.
        floor_height: floor level along ``up_axis``, metres.
        up_axis: index of the vertical axis (2 for the z-up world).

    Returns:
        Signed offset, metres: ~0 for feet on the floor, > 0 floating, < 0 sunk in.
    """
    x = as_points(sole_points, "sole_points", ndims=(2, 3))
    if x.ndim == 2:
        x = x[None]
    if x.shape[0] == 0 or x.shape[1] == 0:
        raise metric_input_error(f"sole_points is empty: shape {x.shape}")
    lowest = x[..., _axis(up_axis)].min(axis=1) - float(floor_height)
    return float(np.median(lowest))


def _as_track(x: Any, name: str) -> FloatArray:
    """``(T, K, 3)`` (or ``(T, 3)`` as one point) with at least one frame."""
    arr = as_points(x, name, ndims=(2, 3))
    if arr.ndim == 2:
        arr = arr[:, None]
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise metric_input_error(f"{name} is empty: shape {arr.shape}")
    return arr


def _axis(up_axis: int) -> int:
    if up_axis not in (0, 1, 2):
        raise metric_input_error(f"up_axis must be 0, 1 or 2; got {up_axis!r}")
    return up_axis
