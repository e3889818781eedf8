"""The paper's visual ``locate``: render the scene, detect the located objects, lift to 3D.

After the program has matched noun phrases to scene objects, this module
renders the ORIGINAL scene from the camera ring, runs the configured detector
on the matched objects' phrases, fuses each query's detections into an
oriented 3D box and associates the box with the scene's objects.

For a matched object that the scene describes, its exact scene pose stays the
start pose; the lifted box confirms the match and sets the step's
``confidence`` (0 when the box associates with a different object), and the
distance between the lifted box and the object's own box is reported as
``lifting_error_cm``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from favor.errors import FavorError
from favor.schemas.scene import Scene

VisualMode = Literal["auto", "on", "off"]


@dataclass(frozen=True)
class VisualEvidence:
    """What the views say about one matched object."""

    object_id: str
    confidence: float
    """0–1: the lifting's view agreement, 0 when the box associates with another object or nothing was seen."""
    lifting_error_cm: float | None
    """Centre distance between the lifted box and the object's own box, centimetres."""
    associated_id: str | None
    views_seen: int


@dataclass(frozen=True)
class VisualReport:
    evidence: dict[str, VisualEvidence]
    detector: str
    num_views: int
    timings_ms: dict[str, float]


def _phrase_for(scene: Scene, object_id: str, phrases: dict[str, str]) -> str:
    if object_id in phrases:
        return phrases[object_id]
    return scene.object(object_id).category


def visual_locate(
    scene: Scene,
    object_ids: list[str],
    *,
    phrases: dict[str, str] | None = None,
    base_dir: Path | None = None,
) -> VisualReport:
    """Render, detect and lift ``object_ids``; raises ``render-unavailable`` / ``detector-unavailable``."""
    from favor.grounding.detect import DetectionQuery, DetectSettings, create_detector, resolve_backend
    from favor.grounding.lift import associate, lift_detections, object_box
    from favor.grounding.render import RenderSettings, render_views

    phrases = phrases or {}
    t0 = time.perf_counter()
    dsettings = DetectSettings()
    detector = create_detector(dsettings)
    rsettings = RenderSettings()
    if not detector.needs_color:
        rsettings = rsettings.model_copy(update={"color": False})
    views = render_views(scene, rsettings, base_dir=base_dir)
    t1 = time.perf_counter()
    queries = [DetectionQuery(_phrase_for(scene, oid, phrases), oid) for oid in object_ids]
    detections = detector.detect(views, queries)
    t2 = time.perf_counter()
    lifted = lift_detections(views, detections)
    boxes = {o.id: object_box(o, base_dir) for o in scene.objects}
    evidence: dict[str, VisualEvidence] = {}
    for qi, oid in enumerate(object_ids):
        lift = lifted.get(qi)
        if lift is None:
            evidence[oid] = VisualEvidence(oid, 0.0, None, None, 0)
            continue
        ranked = associate(lift, scene, base_dir=base_dir, boxes=boxes)
        best = ranked[0] if ranked and ranked[0].iou > 0 else None
        own = boxes[oid]
        err = float(np.linalg.norm(lift.box.center - own.center)) * 100.0
        matched = best is not None and best.object_id == oid
        evidence[oid] = VisualEvidence(
            oid,
            float(lift.confidence) if matched else 0.0,
            round(err, 3),
            best.object_id if best else None,
            len(lift.inlier_views),
        )
    t3 = time.perf_counter()
    return VisualReport(
        evidence,
        resolve_backend(dsettings),
        len(views),
        {"render": (t1 - t0) * 1e3, "detect": (t2 - t1) * 1e3, "lift": (t3 - t2) * 1e3},
    )


def maybe_visual_locate(
    scene: Scene,
    object_ids: list[str],
    mode: VisualMode,
    *,
    phrases: dict[str, str] | None = None,
    base_dir: Path | None = None,
) -> VisualReport | None:
    """:func:`visual_locate` unless ``mode`` is off; with ``auto`` a machine without GL skips it (None)."""
    if mode == "off" or not object_ids:
        return None
    try:
        return visual_locate(scene, object_ids, phrases=phrases, base_dir=base_dir)
    except FavorError as e:
        if mode == "auto" and e.type in ("render-unavailable", "detector-unavailable"):
            return None
        raise
