"""Ingest quality: synthetic captures with ground truth and the real recordings (``favor eval ingest``).

Synthetic: the product's own motions (:func:`favor.motion.examples.make_case` keyframes through
:func:`favor.motion.synthesize_motion`, the right hand carrying a can) -> Vicon Plug-in Gait markers and
8 on the can (:mod:`favor.capture.synthetic`), 3 mm noise, 10 % of the samples dropped in runs -> C3D ->
:func:`favor.capture.ingest.ingest_file` -> mean joint error over the 21 body joints and the events
against the truth.  Real: the three recordings of ``../shared/data/c3d/`` -> marker RMS over the observed
markers, frames kept, and on the Vicon box lift the box's rise and one grasp/release pair.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from favor.body.base import SMPLX_JOINT_NAMES, BodyModel, BodyParams
from favor.capture.fit_init import build_rig, marker_points

JOINT_ERROR_MM = 25.0
EVENT_FRAMES = 3
REAL_RMS_MM = 15.0
BOX_RISE_M = 0.05
BODY_JOINTS = tuple(range(1, 22))
BENCH_LANDMARKS = (
    "left_head_front", "right_head_front", "left_head_back", "right_head_back", "c7", "t10", "jugular_notch",
    "xiphoid", "right_scapula", "sacrum", "left_acromion", "right_acromion", "left_upper_arm", "right_upper_arm",
    "left_elbow_lateral", "right_elbow_lateral", "left_forearm", "right_forearm", "left_radial_styloid",
    "right_radial_styloid", "left_ulnar_styloid", "right_ulnar_styloid", "left_index_metacarpal",
    "right_index_metacarpal", "left_asis", "right_asis", "left_psis", "right_psis", "left_thigh", "right_thigh",
    "left_knee_lateral", "right_knee_lateral", "left_shank", "right_shank", "left_malleolus_lateral",
    "right_malleolus_lateral", "left_heel", "right_heel", "left_toe", "right_toe",
)  # fmt: skip
"""40 Plug-in-Gait-like landmarks (the benchmark's marker set)."""
SKIN_OFFSET_M = 0.0095

REAL_CAPTURES: dict[str, dict[str, Any]] = {
    "ezc3d-Qualisys.c3d": {},
    "ezc3d-Vicon.c3d": {"objects": {"boite": "box"}, "lift": "boite"},
    "pyc3d-my-motion.c3d": {},
}


def default_data_dir() -> Path:
    """``../shared/data`` beside the repository (the shared data folder of the project)."""
    return Path(__file__).resolve().parents[3].parent / "shared" / "data"


def joint_error_mm(body: BodyModel, fitted: BodyParams, truth: BodyParams) -> float:
    """Mean distance (mm) over frames and the 21 body joints between two equally long sequences."""
    with torch.no_grad():
        a = body(fitted.to(torch.float32)).joints[:, BODY_JOINTS].double()
        b = body(truth.to(torch.float32)).joints[:, BODY_JOINTS].double()
    return float((a - b).norm(dim=-1).mean()) * 1000.0


def swing_motion(body: BodyModel, frames: int, rate_hz: float) -> BodyParams:
    """A standing body swinging and reaching with its right arm, bending its left knee, drifting forward."""
    from favor.body.poses import standing_at

    base = standing_at(body, None, 0.3, -0.2, 0.4)
    t = torch.arange(frames, dtype=torch.float32) / rate_hz
    p = base.index([0] * frames).clone()
    row = {n: SMPLX_JOINT_NAMES.index(n) - 1 for n in ("right_shoulder", "right_elbow", "left_hip", "left_knee")}
    p.body_pose[:, row["right_shoulder"], 2] += 0.7 * torch.sin(2.0 * t)
    p.body_pose[:, row["right_shoulder"], 1] -= 0.5 * torch.sin(1.3 * t).clamp(min=0)
    p.body_pose[:, row["right_elbow"], 1] += 0.5 + 0.4 * torch.sin(3.0 * t)
    p.body_pose[:, row["left_hip"], 0] -= 0.4 * torch.sin(2.5 * t).clamp(min=0)
    p.body_pose[:, row["left_knee"], 0] += 0.7 * torch.sin(2.5 * t).clamp(min=0)
    p.transl[:, 0] += 0.03 * t
    return p


def drop_in_runs(points: np.ndarray, share: float, rng: np.random.Generator) -> np.ndarray:
    """``points`` ``(T, M, 3)`` with about ``share`` of the samples set NaN in runs of 5-15 frames."""
    out = points.copy()
    T, M = out.shape[:2]
    target = int(share * T * M)
    while np.isnan(out[..., 0]).sum() < target:
        m, s = int(rng.integers(M)), int(rng.integers(T))
        out[s : s + int(rng.integers(5, 16)), m] = np.nan
    return out


def landmark_markers(
    body: BodyModel, params: BodyParams, landmarks: tuple[str, ...] | list[str], *, noise_m: float, drop: float,
    seed: int, offset_m: float = SKIN_OFFSET_M,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Markers on ``landmarks`` of the posed ``params``: ``(T, M, 3)`` positions, vertex ids, skin offsets."""
    from favor.capture.landmarks import landmark_vertices

    ids = landmark_vertices(body, list(landmarks))
    offsets = np.full(len(ids), offset_m)
    rig = build_rig(body, ids, offsets)
    with torch.no_grad():
        out = body.forward_vertices(params.to(torch.float64), ids)
        pts = marker_points(out, rig, torch.as_tensor(rig.base_offsets)).numpy()
    rng = np.random.default_rng(seed)
    pts = pts + rng.normal(0.0, noise_m, pts.shape)
    return drop_in_runs(pts, drop, rng), ids, offsets


def landmark_capture_c3d(path: Path, positions: np.ndarray, rate_hz: float) -> dict[str, Any]:
    """Write :data:`BENCH_LANDMARKS` markers to a C3D (labels = landmark names); the inline marker map."""
    from favor.capture.c3d import write_c3d

    write_c3d(path, list(BENCH_LANDMARKS), positions, rate_hz)
    return {"schema": "favor.marker-map/v1", "name": "bench-landmarks",
            "markers": [{"label": n, "landmark": n, "offset_m": SKIN_OFFSET_M} for n in BENCH_LANDMARKS]}  # fmt: skip


def _motion_poses(motion: Any, oid: str) -> np.ndarray:
    from favor.geometry.transforms import T_from_pose

    track = motion.objects[oid]
    return np.stack([T_from_pose(p, q) for p, q in zip(track.position, track.rotation, strict=True)])


def _events_match(found: list[dict[str, Any]], truth: list[dict[str, Any]]) -> bool:
    if len(found) != len(truth):
        return False
    return all(
        any(f["type"] == t["type"] and f["object"] == t["object"] and abs(f["frame"] - t["frame"]) <= EVENT_FRAMES
            for f in found)
        for t in truth
    )  # fmt: skip


def synthetic_case(body: BodyModel, k: int, seed: int, folder: Path) -> dict[str, Any]:
    """One product motion as a 120 Hz Plug-in Gait C3D with a marked can, ingested at 30 fps, scored.

    The markers come from :mod:`favor.capture.synthetic` (posed skin normals, gaps of 0.1-0.5 s), not
    from the fit's own marker model, so the fit is checked against a capture it did not make.
    """
    from favor.capture.ingest import ingest_file
    from favor.capture.markers import presets
    from favor.capture.output import params_of_record
    from favor.capture.resample import resample_params, resample_poses
    from favor.capture.synthetic import combine, markers_from_body, markers_from_object, write_c3d
    from favor.capture.types import TrackedObject
    from favor.motion import MotionOptions, synthesize_motion
    from favor.motion.examples import make_case
    from favor.schemas.ingest import IngestOptions

    rng = np.random.default_rng(seed + k)
    shift = (float(0.08 + 0.08 * rng.random()), float(0.05 * rng.random()))
    scene, grounding, keyframes = make_case(shoulder_deg=float(45 + 10 * rng.random()), shift=shift)
    motion = synthesize_motion(scene, grounding, keyframes, MotionOptions(fps=30).fast())
    truth = BodyParams.from_frames(motion.frames, motion.body.betas)
    up = 4
    times = np.arange((truth.batch_size - 1) * up + 1) / up
    dense = resample_params(truth, times)
    rate = 30.0 * up
    subject = markers_from_body(body, dense, presets()["vicon-plug-in-gait"], 3.0, 0.1, seed + k, rate_hz=rate)
    can = next(o for o in scene.objects if o.id == "can")
    track = TrackedObject("can", can.shape.model_dump(), resample_poses(_motion_poses(motion, "can"), times), (), 1.0)
    path = folder / f"synthetic-{k}.c3d"
    write_c3d(path, combine(subject, markers_from_object(track, rate, 1.0, 0.05, seed + k)))
    result = ingest_file(path, IngestOptions(objects={"can": "cylinder"}, fps=30))
    fitted = params_of_record(result.sequence)
    truth_events = [e.model_dump() for e in motion.events]
    found = [e.model_dump() for e in result.report.events]
    error = joint_error_mm(body, fitted, truth) if fitted.batch_size == truth.batch_size else float("inf")
    return {
        "capture": path.name,
        "frames": result.report.frames,
        "preset": result.report.preset,
        "rms_mm": result.report.marker_rms_mm,
        "max_mm": result.report.marker_max_mm,
        "joint_error_mm": round(error, 2),
        "events": found,
        "events_truth": truth_events,
        "passed": bool(error <= JOINT_ERROR_MM and _events_match(found, truth_events)),
    }


def real_case(path: Path, spec: dict[str, Any]) -> dict[str, Any]:
    """One real recording ingested at 30 fps: RMS, frames kept, and the lift checks where it has a box."""
    from favor.capture.ingest import ingest_file
    from favor.capture.readers import read_capture
    from favor.schemas.ingest import IngestOptions

    capture = read_capture(path, path.name)
    expected = math.floor((capture.num_frames - 1) * 30 / capture.rate_hz + 1e-9) + 1
    result = ingest_file(path, IngestOptions(objects=spec.get("objects", {}), fps=30))
    report = result.report
    rms = report.marker_rms_mm
    ok = rms is not None and rms <= REAL_RMS_MM and report.frames == expected
    out: dict[str, Any] = {"capture": path.name, "frames": report.frames, "frames_expected": expected,
                           "preset": report.preset, "rms_mm": rms, "max_mm": report.marker_max_mm,
                           "events": [e.model_dump() for e in report.events]}  # fmt: skip
    lift = spec.get("lift")
    if lift:
        seq = result.sequence
        poses = seq.objects_poses
        k = seq.object_ids.index(lift) if lift in seq.object_ids and poses is not None else -1
        rise = float(poses[k, :, 2, 3].max() - poses[k, 0, 2, 3]) if poses is not None and k >= 0 else 0.0
        types = [e.type for e in report.events if e.object == lift]
        out["box_rise_m"] = round(rise, 3)
        ok = ok and rise >= BOX_RISE_M and types == ["grasp", "release"]
    out["passed"] = bool(ok)
    return out


def evaluate_ingest(
    data_dir: Path | None, *, synthetic: int = 2, seed: int = 0, real: bool = True,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The ``favor eval ingest`` summary: every case's numbers, ``passed`` when all pass."""
    from favor.body.registry import get_body_model

    say = log or (lambda _msg: None)
    body = get_body_model()
    cases: list[dict[str, Any]] = []
    skipped: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(synthetic):
            say(f"synthetic capture {k + 1}/{synthetic}")
            cases.append(synthetic_case(body, k, seed, Path(tmp)))
    folder = (data_dir or default_data_dir()) / "c3d"
    if real:
        for name, spec in REAL_CAPTURES.items():
            if not (folder / name).is_file():
                skipped.append(f"{name}: not in {folder}")
                continue
            say(f"real capture {name}")
            cases.append(real_case(folder / name, spec))
    return {
        "schema": "favor.eval-ingest/v1",
        "thresholds": {
            "joint_error_mm": JOINT_ERROR_MM,
            "event_frames": EVENT_FRAMES,
            "real_rms_mm": REAL_RMS_MM,
            "box_rise_m": BOX_RISE_M,
        },
        "cases": cases,
        "skipped": skipped,
        "passed": bool(cases) and all(c["passed"] for c in cases),
    }
