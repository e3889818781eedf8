"""Capture ingest, end to end: a capture file in, a dataset sequence + report (+ motion) out.

    read -> marker map -> body fit -> objects -> resample -> events -> grasp refine -> sequence, report

Body-parameter files (AMASS ``.npz``, ``favor.motion/v1``) skip the map and the fit: they are only
resampled.  Every step's problem is a :class:`~favor.errors.FavorError` with a stable type; nothing is
written here (the caller writes the sequence with the atomic :func:`favor.dataset.sequence.write_sequence`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from favor.body.base import BodyModel, BodyParams
from favor.capture.config import FitConfig
from favor.capture.fit import fit_body
from favor.capture.output import motion_document, scene_of
from favor.capture.refine import refine_and_bind
from favor.capture.resample import frame_times, resample_markers, resample_params, resample_poses
from favor.capture.types import CaptureEvent, FittedSequence, IngestResult, MarkerCapture, TrackedObject
from favor.dataset.sequence import SequenceRecord
from favor.errors import FavorError
from favor.schemas.ingest import IngestEvent, IngestObject, IngestOptions, IngestReport

MAX_OUTPUT_FRAMES = 200_000
"""Most frames of an ingested sequence at the output rate (about 1.9 hours at 30 fps)."""


def _name(options: IngestOptions, filename: str | None) -> str:
    if options.name:
        return options.name
    stem = Path(filename or "capture").stem
    cleaned = "".join(c if c.isalnum() or c in "-_" else "-" for c in stem)[:64].strip("-")
    return cleaned or "capture"


def _body(body: BodyModel | None) -> BodyModel:
    if body is not None:
        return body
    from favor.body.registry import get_body_model

    return get_body_model()


def ingest_file(
    path: str | Path, options: IngestOptions, *, body: BodyModel | None = None, config: FitConfig | None = None
) -> IngestResult:
    """Ingest the capture at ``path`` (C3D, AMASS ``.npz`` or ``favor.motion/v1`` JSON)."""
    from favor.capture.readers import read_capture

    path = Path(path)
    model = _body(body)
    capture = read_capture(path, path.name, options.up, body=model)
    return ingest_capture(capture, _name(options, path.name), options, body=model, config=config)


def ingest_bytes(
    data: bytes,
    filename: str,
    options: IngestOptions,
    *,
    body: BodyModel | None = None,
    config: FitConfig | None = None,
) -> IngestResult:
    """Ingest an uploaded capture (its bytes and its file name); what the HTTP worker calls."""
    from favor.capture.readers import read_capture

    model = _body(body)
    capture = read_capture(data, filename, options.up, body=model)
    return ingest_capture(capture, _name(options, filename), options, body=model, config=config)


def ingest_capture(
    capture: Any, name: str, options: IngestOptions, *, body: BodyModel, config: FitConfig | None = None
) -> IngestResult:
    """Ingest an already-read capture: a :class:`MarkerCapture` or a reader's ``BodyCapture``."""
    if not isinstance(capture, MarkerCapture):
        return _ingest_body_capture(capture, name, options, body)
    from favor.capture.markers import resolve_marker_map

    if capture.num_frames == 0:
        raise FavorError("empty-capture", "the capture has no frames")
    _check_frames(capture.num_frames, capture.rate_hz, options.fps)
    body_markers = np.flatnonzero(~_in_object_groups(capture, options))
    subject_capture = capture.select(body_markers)
    marker_map, used, map_warnings = resolve_marker_map(subject_capture, options.markers)
    objects = _track(capture, options)
    subject = subject_capture.select(np.asarray(used, dtype=np.int64))
    specs = marker_map.by_label()
    missing_spec = [label for label in subject.labels if label.lower() not in specs]
    if missing_spec:
        raise FavorError("invalid-marker-map", f"the marker map has no entry for {', '.join(missing_spec)}")
    from favor.capture.landmarks import landmark_vertices

    chosen = [specs[label.lower()] for label in subject.labels]
    vertex_ids = landmark_vertices(body, [s.landmark for s in chosen])
    offsets = np.array([s.offset_m for s in chosen], dtype=np.float64)
    fitted = fit_body(subject.positions, capture.rate_hz, vertex_ids, offsets, body, subject.labels, config)

    times = frame_times(capture.num_frames, capture.rate_hz, options.fps)
    params = resample_params(fitted.params, times)
    markers = resample_markers(subject.positions, times)
    moved = [_resampled(o, times) for o in objects]
    events = _events(body, params, moved, options.fps)
    params, moved, refinements = refine_and_bind(body, params, moved, events)
    warnings = [*capture.warnings, *map_warnings, *fitted.warnings]
    warnings += [
        f"grasp of {r.object} at frame {r.frame} ({r.hand}): hand depth {r.depth_before_mm:.1f} -> "
        f"{r.depth_after_mm:.1f} mm, contact {r.contact_before_mm:.1f} -> {r.contact_after_mm:.1f} mm"
        for r in refinements
    ]
    record = _record(name, params, options, body, moved, events, subject.labels, markers)
    report = _report(record, marker_map.name, subject, fitted, events, moved, warnings)
    return IngestResult(report=report, sequence=record, motion=None)


def _check_frames(num_frames: int, rate_hz: float, fps: float) -> None:
    out = math.floor((num_frames - 1) * fps / rate_hz) + 1
    if out > MAX_OUTPUT_FRAMES:
        raise FavorError(
            "capture-too-large",
            f"the capture makes {out} frames at {fps} fps; the limit is {MAX_OUTPUT_FRAMES}",
            422,
            "Capture too large",
        )


def _in_object_groups(capture: MarkerCapture, options: IngestOptions) -> np.ndarray:
    """``(M,)`` bool: the marker belongs to an ``--object`` group (its prefix or label starts with the name)."""
    from favor.capture.objects import group_indices

    out = np.zeros(capture.num_markers, dtype=bool)
    for name in options.objects:
        out[group_indices(capture, name)] = True
    return out


def _track(capture: MarkerCapture, options: IngestOptions) -> list[TrackedObject]:
    if not options.objects:
        return []
    from favor.capture.objects import track_objects

    return list(track_objects(capture, options.objects, options.scene))


def _resampled(obj: TrackedObject, times: np.ndarray) -> TrackedObject:
    return TrackedObject(obj.object_id, obj.shape, resample_poses(obj.poses, times), obj.marker_labels,
                         obj.visible_fraction)  # fmt: skip


@torch.no_grad()
def _events(body: BodyModel, params: BodyParams, objects: list[TrackedObject], fps: float) -> list[CaptureEvent]:
    if not objects:
        return []
    from favor.capture.events import detect_events

    regions = body.regions
    anchors = {"right": regions.right_hand.anchor_vertices, "left": regions.left_hand.anchor_vertices}
    rows = np.concatenate([anchors["right"], anchors["left"]])
    points = body.forward_vertices(params, rows).vertices.double().numpy()
    k = len(anchors["right"])
    hand_points = {"right": points[:, :k], "left": points[:, k:]}
    return sorted(detect_events(hand_points, objects, fps), key=lambda e: (e.frame, e.type))


def _record(
    name: str,
    params: BodyParams,
    options: IngestOptions,
    body: BodyModel,
    objects: list[TrackedObject],
    events: list[CaptureEvent],
    labels: tuple[str, ...],
    markers: np.ndarray | None,
) -> SequenceRecord:
    event_dicts = [e.as_dict() for e in events]
    first = next((e for e in events if e.type == "grasp"), None)
    release = next((e for e in events if e.type == "release" and first is not None and e.frame > first.frame), None)
    main = first.object if first is not None else (objects[0].object_id if objects else "")
    poses = {o.object_id: o.poses for o in objects}
    scene = options.scene if options.scene is not None else scene_of({o.object_id: o.shape for o in objects}, poses)
    return SequenceRecord(
        name=name,
        poses=params.full_pose().reshape(params.batch_size, -1).double().numpy(),
        trans=params.transl.double().numpy(),
        betas=params.betas[0].double().numpy(),
        fps=float(options.fps),
        object_id=main,
        object_poses=poses[main] if main else None,
        grasp_frame=first.frame if first is not None else -1,
        release_frame=release.frame if release is not None else -1,
        scene=scene.model_dump_json(by_alias=True, exclude_none=True) if scene is not None else "",
        instruction=options.instruction or "",
        events=event_dicts,
        source="capture",
        body_model=body.name,
        object_ids=tuple(poses),
        objects_poses=np.stack([poses[k] for k in poses]) if poses else None,
        marker_labels=labels,
        marker_positions=markers,
    )


def _report(
    record: SequenceRecord,
    preset: str | None,
    subject: MarkerCapture | None,
    fitted: FittedSequence | None,
    events: list[CaptureEvent],
    objects: list[TrackedObject],
    warnings: list[str],
) -> IngestReport:
    rms = peak = None
    missing = 0.0
    if fitted is not None and subject is not None:
        observed = fitted.residual_mm[np.isfinite(fitted.residual_mm)]
        rms = float(np.sqrt(np.mean(observed**2))) if observed.size else None
        peak = float(observed.max()) if observed.size else None
        missing = float(1.0 - subject.visible.mean()) if subject.visible.size else 1.0
    return IngestReport(
        sequence=record.name,
        frames=record.num_frames,
        fps=record.fps,
        preset=preset,
        markers_used=list(subject.labels) if subject is not None else [],
        missing_fraction=missing,
        marker_rms_mm=rms,
        marker_max_mm=peak,
        events=[IngestEvent.model_validate(e.as_dict()) for e in events],
        objects=[
            IngestObject(
                id=o.object_id, shape=o.shape, markers=list(o.marker_labels), visible_fraction=float(o.visible_fraction)
            )
            for o in objects
        ],
        warnings=warnings,
    )


def _ingest_body_capture(capture: Any, name: str, options: IngestOptions, body: BodyModel) -> IngestResult:
    """A body-parameter file: resample to ``options.fps``, no fit."""
    if capture.num_frames == 0:
        raise FavorError("empty-capture", "the capture has no frames")
    _check_frames(capture.num_frames, capture.rate_hz, options.fps)
    times = frame_times(capture.num_frames, capture.rate_hz, options.fps)
    params = resample_params(capture.params.to(torch.float64), times)
    params.betas = torch.as_tensor(np.asarray(capture.betas), dtype=params.dtype).expand(len(times), -1).clone()
    record = _record(name, params, options, body, [], [], (), None)
    record.gender = getattr(capture, "gender", "neutral")
    report = _report(record, None, None, None, [], [], list(capture.warnings))
    return IngestResult(report=report, sequence=record, motion=None)


def with_motion(result: IngestResult) -> IngestResult:
    """``result`` with its ``favor.motion/v1`` document filled in."""
    from favor.capture.output import params_of_record, record_poses

    record = result.sequence
    model = record.body_model if record.body_model in ("smplx", "mannequin") else "smplx"
    doc = motion_document(params_of_record(record), record.fps, model, record_poses(record), record.events,
                          record.gender)  # fmt: skip
    return IngestResult(report=result.report, sequence=record, motion=doc)


def report_json(result: IngestResult) -> dict[str, Any]:
    """The report as the JSON the CLI prints and the API serves."""
    return json.loads(result.report.model_dump_json(by_alias=True))
