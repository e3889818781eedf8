"""Rigid objects from marker groups: per-frame Kabsch, gap filling, a shape from the markers' extent.

A group (``--object boite=box``) is every marker whose subject prefix or label starts with the
name (case-insensitive).  Tracking:

1. A reference layout of the group's markers: the frame where the most of them are seen, completed
   from other frames aligned on their common markers, then averaged over every frame that sees all
   of them (each aligned to the layout first).
2. Per frame with at least 3 visible markers, the rigid transform that best maps the layout onto
   them (Kabsch, least squares); a marker more than :data:`OUTLIER_M` off after the fit is dropped
   and the fit redone (a swapped or ghost marker), as long as 3 remain.
3. Frames with fewer than 3 markers are gaps: positions interpolated linearly and rotations by slerp
   between the neighbouring tracked frames, held constant before the first and after the last.
4. The object frame (docs/contracts.md#scene): with a given scene object, its scene pose is the pose of the first
   tracked frame (the capture starts where the scene says); otherwise the axes are world z and the
   principal horizontal axes of the layout in the first frame that sees every marker, and the origin
   is the bottom centre of the markers' extent.  The shape is that extent less the marker radius
   (box, cylinder about z, or sphere) or the scene object's shape.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from favor.capture.types import MarkerCapture, TrackedObject
from favor.errors import FavorError

SHAPES = ("box", "cylinder", "sphere")
MIN_OBJECT_MARKERS = 3
OUTLIER_M = 0.03
"""A marker this far (metres) from the fitted layout in a frame is left out of that frame's fit."""
MARKER_RADIUS_M = 0.0075
"""Marker centres sit this far outside the object's surface; the extent is shrunk by it on each side."""
MIN_SIZE_M = 0.02
"""Smallest shape extent along any axis (markers on a single face give no thickness)."""


def _object_error(detail: str, **extra: Any) -> FavorError:
    return FavorError("object-markers", detail, 422, "Object markers", extra=extra)


def group_indices(capture: MarkerCapture, name: str) -> list[int]:
    """Indices of the markers whose prefix or label starts with ``name`` (case-insensitive)."""
    key = name.lower()
    return [
        i
        for i, (prefix, label) in enumerate(zip(capture.prefixes, capture.labels, strict=True))
        if prefix.lower().startswith(key) or label.lower().startswith(key)
    ]


def kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R (3, 3), t (3,))`` minimising ``sum |R source_i + t - target_i|^2`` over ``(N, 3)`` point pairs."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    u, _, vt = np.linalg.svd((source - cs).T @ (target - ct))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, ct - rot @ cs


def _fit(layout: np.ndarray, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    seen = np.isfinite(frame).all(axis=1)
    if seen.sum() < MIN_OBJECT_MARKERS:
        return None
    rot, t = kabsch(layout[seen], frame[seen])
    err = np.linalg.norm(layout[seen] @ rot.T + t - frame[seen], axis=1)
    if err.max() > OUTLIER_M and (err <= OUTLIER_M).sum() >= MIN_OBJECT_MARKERS:
        keep = np.flatnonzero(seen)[err <= OUTLIER_M]
        rot, t = kabsch(layout[keep], frame[keep])
    return rot, t


def reference_layout(points: np.ndarray) -> tuple[np.ndarray, int]:
    """``(K, 3)`` layout of a group's markers (in the world coordinates of one frame) and that frame.

    Args:
        points: ``(T, K, 3)`` the group's positions, NaN where unseen.

    Raises:
        FavorError: ``object-markers`` when no frame sees 3 of them.
    """
    seen = np.isfinite(points).all(axis=-1)
    counts = seen.sum(axis=1)
    ref = int(np.argmax(counts))
    if counts[ref] < MIN_OBJECT_MARKERS:
        raise _object_error("the object's markers are never seen 3 at a time")
    layout = points[ref].copy()
    for t in np.argsort(-counts, kind="stable"):
        missing = ~np.isfinite(layout).all(axis=1)
        if not missing.any() or counts[t] < MIN_OBJECT_MARKERS:
            break
        common = np.isfinite(layout).all(axis=1) & seen[t]
        if common.sum() >= MIN_OBJECT_MARKERS and (missing & seen[t]).any():
            rot, tr = kabsch(points[t, common], layout[common])
            fill = missing & seen[t]
            layout[fill] = points[t, fill] @ rot.T + tr
    if not np.isfinite(layout).all():
        raise _object_error("some of the object's markers are never seen together with 3 others")
    full = np.flatnonzero(seen.all(axis=1))
    if len(full):  # average the layout over every full frame, each brought onto the first estimate
        aligned = []
        for t in full:
            rot, tr = kabsch(points[t], layout)
            aligned.append(points[t] @ rot.T + tr)
        layout = np.mean(aligned, axis=0)
        ref = int(full[0])
    return layout, ref


def _fill_gaps(rots: list[np.ndarray | None], trans: list[np.ndarray | None]) -> tuple[np.ndarray, np.ndarray]:
    valid = np.flatnonzero([r is not None for r in rots])
    frames = np.arange(len(rots))
    key_rot = Rotation.from_matrix(np.stack([rots[i] for i in valid]))  # type: ignore[misc]
    key_t = np.stack([trans[i] for i in valid])  # type: ignore[misc]
    clipped = np.clip(frames, valid[0], valid[-1])
    out_rot = (Slerp(valid, key_rot)(clipped) if len(valid) > 1 else key_rot[np.zeros(len(frames), int)]).as_matrix()
    out_t = np.stack([np.interp(clipped, valid, key_t[:, k]) for k in range(3)], axis=1)
    return out_rot, out_t


def _frame_from_layout(layout: np.ndarray, shape: str) -> tuple[np.ndarray, dict[str, Any]]:
    """``A`` (4, 4) layout coordinates <- object frame, and the shape from the markers' extent."""
    horizontal = layout[:, :2] - layout[:, :2].mean(axis=0)
    _, _, vt = np.linalg.svd(horizontal, full_matrices=False)
    x = np.array([vt[0, 0], vt[0, 1], 0.0])
    axes = np.stack([x, np.cross([0.0, 0.0, 1.0], x), [0.0, 0.0, 1.0]], axis=1)  # columns: object x, y, z
    local = layout @ axes
    lo, hi = local.min(axis=0), local.max(axis=0)
    centre = 0.5 * (lo + hi)
    size = np.maximum(hi - lo - 2 * MARKER_RADIUS_M, MIN_SIZE_M)
    if shape == "box":
        spec: dict[str, Any] = {"type": "box", "size": [float(v) for v in size]}
        bottom = lo[2]
    elif shape == "cylinder":
        radius = np.linalg.norm(local[:, :2] - centre[:2], axis=1).max() - MARKER_RADIUS_M
        spec = {"type": "cylinder", "radius": float(max(radius, MIN_SIZE_M / 2)), "height": float(size[2])}
        bottom = lo[2]
    else:
        centroid = local.mean(axis=0)
        radius = max(np.linalg.norm(local - centroid, axis=1).max() - MARKER_RADIUS_M, MIN_SIZE_M / 2)
        spec = {"type": "sphere", "radius": float(radius)}
        centre, bottom = centroid, centroid[2] - radius
    origin = axes @ np.array([centre[0], centre[1], bottom])
    frame = np.eye(4)
    frame[:3, :3], frame[:3, 3] = axes, origin
    return frame, spec


def _scene_object(scene: Any, object_id: str) -> Any | None:
    if scene is None:
        return None
    for obj in scene.objects:
        if obj.id == object_id:
            return obj
    return None


def track_object(capture: MarkerCapture, name: str, shape: str, scene: Any = None) -> TrackedObject:
    """Track marker group ``name`` as a rigid object; ``shape`` is box/cylinder/sphere or a scene object id.

    Raises:
        FavorError: ``object-markers`` (fewer than 3 markers in the group, never 3 seen at once, or an
            unknown shape).
    """
    indices = group_indices(capture, name)
    labels = tuple(capture.labels[i] for i in indices)
    if len(indices) < MIN_OBJECT_MARKERS:
        raise _object_error(
            f"object {name!r} has {len(indices)} markers (prefix or label starting with {name!r}); it needs 3",
            object=name,
            markers=list(labels),
        )
    scene_obj = _scene_object(scene, shape)
    if scene_obj is None and shape not in SHAPES:
        raise _object_error(f"object {name!r}: shape {shape!r} is neither {', '.join(SHAPES)} nor a scene object id")
    points = capture.positions[:, indices]
    try:
        layout, _ = reference_layout(points)
    except FavorError as e:
        raise _object_error(f"object {name!r}: {e.detail}", object=name) from e
    fits = [_fit(layout, points[t]) for t in range(capture.num_frames)]
    rots, trans = _fill_gaps([f[0] if f else None for f in fits], [f[1] if f else None for f in fits])
    per_frame = np.tile(np.eye(4), (capture.num_frames, 1, 1))
    per_frame[:, :3, :3], per_frame[:, :3, 3] = rots, trans  # world <- layout coordinates
    if scene_obj is not None:
        from favor.geometry.transforms import T_world_object

        first = int(np.flatnonzero([f is not None for f in fits])[0])
        frame = np.linalg.inv(per_frame[first]) @ T_world_object(scene_obj)
        spec = scene_obj.shape.model_dump(mode="json")
    else:
        frame, spec = _frame_from_layout(layout, shape)  # the layout is in the world coordinates of frame ref
    poses = per_frame @ frame
    visible = float(np.mean([f is not None for f in fits]))
    return TrackedObject(name, spec, poses, labels, visible)


def track_objects(capture: MarkerCapture, groups: dict[str, str], scene: Any = None) -> list[TrackedObject]:
    """Track every ``group name -> shape`` of ``groups`` (``{"boite": "box"}``); see :func:`track_object`.

    Args:
        scene: a ``favor.schemas.scene.Scene`` whose object ids a shape may name (optional).
    """
    return [track_object(capture, name, shape, scene) for name, shape in groups.items()]
