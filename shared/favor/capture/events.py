"""Grasp and release events from hand surface points and tracked objects.

The rule (our own, after GOAL's lift rule: a grasp is where the object starts to move while the
hand touches it):

1. **Object motion.**  The speed of an object is the fastest of its bounding-box corners (so a
   turn in place counts), from poses smoothed over :attr:`EventConfig.smooth_s` (Savitzky-Golay).
   It *moves* where that speed exceeds ``move_speed_m_s`` for at least ``min_move_s``; the
   interval is widened to where the speed falls under ``rest_speed_m_s`` on either side (the
   onset and the coming to rest), and kept only when the object is displaced by at least
   ``min_displacement_m`` (a nudge or tracking noise is not a manipulation).
2. **Grasp** at the onset of a motion, by every hand whose closest surface point is within
   ``contact_distance_m`` of the object's surface at some frame of ``[onset - contact_window_s,
   onset + contact_window_s]``.  A motion no hand is near is ignored (pushed by something else).
3. **Release** at the frame the object comes to rest, once the grasping hand *leaves*: it is
   farther than ``release_distance_m`` from the surface before the object moves again (or the
   capture ends).  A rest the hand does not leave (the object held still, or set down and picked
   up again) joins the two motions into one hold.

Distances are to the object's shape in its own frame (box, cylinder about z, sphere; other shapes
as a sphere of ``fallback_radius_m`` about the origin), zero inside.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.signal import savgol_filter

from favor.capture.types import CaptureEvent, TrackedObject

Hand = Literal["right", "left"]


@dataclass(frozen=True)
class EventConfig:
    """Thresholds of the grasp / release rule (metres, seconds)."""

    contact_distance_m: float = 0.05
    """A hand touches an object when a hand surface point is this close to its surface (fit error and
    marker stand-off included: markers on the back of the hand sit 2-4 cm from a gripped surface)."""
    release_distance_m: float = 0.08
    """The hand has left once every hand point is farther than this (hysteresis over contact)."""
    contact_window_s: float = 0.3
    """Around a motion's onset, how long the hand may take to be seen in contact."""
    move_speed_m_s: float = 0.10
    """The object moves when its fastest box corner is faster than this."""
    rest_speed_m_s: float = 0.04
    """Below this corner speed the object is at rest (the onset and the end of a motion)."""
    min_move_s: float = 0.15
    """Shortest motion counted."""
    min_displacement_m: float = 0.03
    """Smallest displacement of a box corner during a motion for it to count."""
    smooth_s: float = 0.2
    """Savitzky-Golay window (quadratic) over object positions before differentiating; with 1 mm pose
    noise it keeps the resting speed under ``rest_speed_m_s`` and onsets within 2 frames at 100 Hz."""
    fallback_radius_m: float = 0.1
    """Radius of the sphere standing in for shapes other than box, cylinder and sphere."""


def _box_corners(shape: dict) -> np.ndarray:
    """``(8, 3)`` corners of the shape's bounding box in the object frame (origin at the bottom centre)."""
    kind = shape.get("type")
    if kind == "box":
        half = np.asarray(shape["size"], dtype=np.float64) / 2
        lo, hi = np.array([-half[0], -half[1], 0.0]), np.array([half[0], half[1], 2 * half[2]])
    elif kind == "cylinder":
        r, h = float(shape["radius"]), float(shape["height"])
        lo, hi = np.array([-r, -r, 0.0]), np.array([r, r, h])
    else:
        r = float(shape.get("radius", 0.1))
        lo, hi = np.array([-r, -r, 0.0]), np.array([r, r, 2 * r])
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def surface_distance(shape: dict, points_local: np.ndarray, fallback_radius_m: float = 0.1) -> np.ndarray:
    """Distance (metres, 0 inside) of ``(..., 3)`` object-frame points from a ``favor.scene/v1`` shape."""
    kind = shape.get("type")
    if kind == "box":
        half = np.asarray(shape["size"], dtype=np.float64) / 2
        centre = np.array([0.0, 0.0, half[2]])
        return np.linalg.norm(np.maximum(np.abs(points_local - centre) - half, 0.0), axis=-1)
    if kind == "cylinder":
        r, h = float(shape["radius"]), float(shape["height"])
        radial = np.maximum(np.linalg.norm(points_local[..., :2], axis=-1) - r, 0.0)
        axial = np.maximum(np.abs(points_local[..., 2] - h / 2) - h / 2, 0.0)
        return np.hypot(radial, axial)
    r = float(shape["radius"]) if kind == "sphere" else fallback_radius_m
    return np.maximum(np.linalg.norm(points_local - [0.0, 0.0, r], axis=-1) - r, 0.0)


def hand_distance(obj: TrackedObject, points: np.ndarray, fallback_radius_m: float = 0.1) -> np.ndarray:
    """``(T,)`` distance from the closest of ``(T, K, 3)`` world hand points to the object (inf if none seen)."""
    inv = np.linalg.inv(obj.poses)
    local = np.einsum("tij,tkj->tki", inv[:, :3, :3], points) + inv[:, None, :3, 3]
    dist = surface_distance(obj.shape, local, fallback_radius_m)
    dist = np.where(np.isfinite(dist), dist, np.inf)
    return dist.min(axis=1) if dist.shape[1] else np.full(len(points), np.inf)


def corner_speed(obj: TrackedObject, rate_hz: float, smooth_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``(T,)`` fastest-corner speed (m/s) and ``(T, 8, 3)`` world corners of the object's bounding box."""
    corners = np.einsum("tij,kj->tki", obj.poses[:, :3, :3], _box_corners(obj.shape)) + obj.poses[:, None, :3, 3]
    frames = len(corners)
    window = round(smooth_s * rate_hz) | 1
    if frames >= 5 and window >= 5:
        corners = savgol_filter(corners, min(window, frames - (1 - frames % 2)), 2, axis=0)
    if frames < 2:
        return np.zeros(frames), corners
    velocity = np.gradient(corners, 1.0 / rate_hz, axis=0)
    return np.linalg.norm(velocity, axis=-1).max(axis=1), corners


def motion_intervals(obj: TrackedObject, rate_hz: float, config: EventConfig) -> list[tuple[int, int]]:
    """``[(onset, rest), ...]`` frames where the object moves (inclusive onset, first frame at rest)."""
    speed, corners = corner_speed(obj, rate_hz, config.smooth_s)
    fast = speed > config.move_speed_m_s
    intervals: list[tuple[int, int]] = []
    t, frames = 0, len(speed)
    while t < frames:
        if not fast[t]:
            t += 1
            continue
        end = t
        while end < frames and fast[end]:
            end += 1
        start = t
        while start > 0 and speed[start - 1] > config.rest_speed_m_s:
            start -= 1
        stop = end
        while stop < frames and speed[stop] > config.rest_speed_m_s:
            stop += 1
        if intervals and start <= intervals[-1][1]:
            start = intervals[-1][0]
            intervals.pop()
        intervals.append((start, min(stop, frames - 1)))
        t = stop + 1
    min_frames = config.min_move_s * rate_hz
    kept = []
    for start, stop in intervals:
        shift = np.linalg.norm(corners[start : stop + 1] - corners[start], axis=-1).max()
        if stop - start >= min_frames and shift >= config.min_displacement_m:
            kept.append((start, stop))
    return kept


def detect_events(
    hand_points: dict[str, np.ndarray],
    objects: list[TrackedObject],
    rate_hz: float,
    config: EventConfig | None = None,
) -> list[CaptureEvent]:
    """Grasp and release events of ``objects`` by the hands (see the module docstring for the rule).

    Args:
        hand_points: ``{"right": (T, K, 3), "left": (T, K', 3)}`` world hand surface points, metres,
            NaN where unknown; either side may be missing.
        objects: tracked objects with ``(T, 4, 4)`` poses at the same frames.
        rate_hz: frames per second.

    Returns:
        Events sorted by frame (grasp before release in a frame), one grasp and at most one release
        per hand and hold.
    """
    config = config or EventConfig()
    events: list[CaptureEvent] = []
    window = round(config.contact_window_s * rate_hz)
    for obj in objects:
        frames = len(obj.poses)
        dist = {
            side: hand_distance(obj, np.asarray(pts, dtype=np.float64), config.fallback_radius_m)
            for side, pts in hand_points.items()
            if side in ("right", "left")
        }
        motions = motion_intervals(obj, rate_hz, config)
        holds: list[tuple[int, int, list[str], int | None]] = []
        for k, (onset, rest) in enumerate(motions):
            lo, hi = max(0, onset - window), min(frames, onset + window + 1)
            near = [side for side, d in dist.items() if d[lo:hi].min() <= config.contact_distance_m]
            if holds and holds[-1][3] is None:  # the hand never left since the last motion: one hold
                onset, near = holds[-1][0], holds[-1][2]
                holds.pop()
            elif not near:
                continue
            until = motions[k + 1][0] if k + 1 < len(motions) else frames
            left = [side for side in near if (dist[side][rest:until] > config.release_distance_m).any()]
            holds.append((onset, rest, near, rest if left else None))
        for onset, _rest, near, release in holds:
            for side in sorted(near, key=lambda s: float(dist[s][max(0, onset - window) : onset + window + 1].min())):
                events.append(CaptureEvent(onset, "grasp", obj.object_id, side))  # type: ignore[arg-type]
                if release is not None:
                    events.append(CaptureEvent(release, "release", obj.object_id, side))  # type: ignore[arg-type]
    return sorted(events, key=lambda e: (e.frame, e.type != "grasp", e.object, e.hand))
