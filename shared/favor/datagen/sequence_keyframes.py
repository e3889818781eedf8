"""Keyframe rows from dataset sequences: the grasp and release frames of synthesized and ingested motions.

``favor data keyframes-from-sequences DATA -o DIR`` reads every sequence of a dataset folder
(:func:`favor.dataset.index.sequence_files`: the generator's synthesized sequences, ingested captures)
and writes, per carried object (a ``gp`` segment of :func:`favor.inet.windows.segments`), a grasp row
(the body at the grasp frame, the object where it stands) and a place row (the body at the release
frame, the object where it is put down) in KNET's shard format (:mod:`favor.dataset.keyframes`), so
``favor knet train --data KEYFRAMES --data DIR`` trains on both.

What a sequence does not store is recovered the way the keyframe stage would have chosen it:

- the **standing spot** of each keyframe from the soles: the planar rigid fit of the rest pose's sole
  vertices (standing at the origin, facing +x) onto the sequence's at that frame
  (:func:`fit_spot`; its residual is the row's ``feet`` check, reported, not gated);
- the **approach** (side, top or pinch) from the object and the spot
  (:func:`favor.keyframes.engines.knet.engine.approach_of`, what the knet engine conditions on);
- the **gate measures** (hand-object, SIV, static penetration) by the keyframe evaluation
  (:func:`favor.keyframes.evaluate_metrics.measure`) in the scene as it is at the grasp (every moved
  object at its pose in that frame).  A trainer keeps the rows within the gates; a capture's grasp,
  fitted from markers without fingers, seldom is.

Each row is named after its sequence (``name``), so its split is the dataset index's split of the
sequence.  A sequence without a scene, a moved object or a grasp and release gives no rows and is
listed in the summary's ``skipped`` with why.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from favor.dataset.keyframes import GRASP, PLACE, SHARD_SIZE, KeyframeTable, passes_gates, write_shard
from favor.errors import FavorError

SUMMARY_FILE = "keyframes.json"
SEED = 0
"""The shard's ``seed`` (unused: every row carries its sequence's name)."""


@dataclass(frozen=True)
class SpotFit:
    """A standing spot recovered from the soles: ``x, y`` (metres), ``yaw`` (radians), and the RMS of the fit."""

    x: float
    y: float
    yaw: float
    rms_mm: float


def fit_spot(model: Any, params: Any, betas: torch.Tensor) -> SpotFit:
    """The spot whose rest pose puts the soles where ``params`` (batch 1) has them (planar Kabsch on x, y)."""
    from favor.body.poses import standing_at

    soles = torch.as_tensor(model.regions.soles)
    with torch.no_grad():
        ref = model(standing_at(model, betas, 0.0, 0.0, 0.0)).vertices[0, soles, :2].double().numpy()
        cur = model(params).vertices[0, soles, :2].double().numpy()
    a, b = ref - ref.mean(axis=0), cur - cur.mean(axis=0)
    h = a.T @ b
    yaw = float(np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1]))
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    t = cur.mean(axis=0) - ref.mean(axis=0) @ R.T
    rms = float(np.sqrt(((ref @ R.T + t - cur) ** 2).sum(axis=1).mean()))
    return SpotFit(float(t[0]), float(t[1]), yaw, 1e3 * rms)


def frame_params(record: Any) -> Callable[[int], Any]:
    """``frame -> BodyParams`` (batch 1, float32) of a sequence's frame."""
    from favor.body import BodyParams

    betas = torch.as_tensor(np.asarray(record.betas, dtype=np.float32))
    poses = torch.as_tensor(np.asarray(record.poses, dtype=np.float32))
    trans = torch.as_tensor(np.asarray(record.trans, dtype=np.float32))

    def at(frame: int) -> BodyParams:
        return BodyParams.from_full_pose(poses[frame : frame + 1], trans[frame : frame + 1], betas)

    return at


def _track(record: Any, object_id: str) -> np.ndarray | None:
    """``(T, 4, 4)`` poses of a moved object, or None when the sequence does not track it."""
    if record.objects_poses is not None and object_id in record.object_ids:
        return np.asarray(record.objects_poses[list(record.object_ids).index(object_id)], dtype=np.float64)
    if object_id == record.object_id and record.object_poses is not None:
        return np.asarray(record.object_poses, dtype=np.float64)
    return None


def _scene_at(scene: Any, tracks: dict[str, np.ndarray], frame: int) -> Any:
    """The scene with every tracked object at its pose in ``frame``."""
    from favor.keyframes.solve import _posed

    return scene.model_copy(
        update={"objects": [_posed(o, tracks[o.id][frame]) if o.id in tracks else o for o in scene.objects]}
    )


def sequence_rows(model: Any, record: Any, sample: int) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The grasp and place rows of one sequence and what was found (``{"pairs", "spot_rms_mm", "why"}``)."""
    from favor.datagen.keyframes import keyframe_row
    from favor.geometry.transforms import invert_T
    from favor.inet.windows import segments
    from favor.keyframes import KeyframeOptions
    from favor.keyframes.engines.knet.engine import approach_of
    from favor.keyframes.evaluate_metrics import measure
    from favor.keyframes.optimize import start_params
    from favor.keyframes.standing import StandingSpot
    from favor.schemas.scene import Scene

    info: dict[str, Any] = {"pairs": 0, "spot_rms_mm": []}
    if not record.scene:
        return [], info | {"why": "no scene"}
    scene = Scene.model_validate_json(record.scene)
    pairs = [s for s in segments(record) if s.kind == "gp" and s.object]
    if not pairs:
        return [], info | {"why": "no grasp and release of an object"}
    betas = torch.as_tensor(np.asarray(record.betas, dtype=np.float32))
    ids = {o.id for o in scene.objects}
    tracks = {i: t for i in {*record.object_ids, record.object_id} if i in ids and (t := _track(record, i)) is not None}
    at = frame_params(record)

    rows: list[dict[str, Any]] = []
    options = KeyframeOptions()
    for step, seg in enumerate(pairs):
        if seg.object not in tracks:
            info.setdefault("untracked", []).append(seg.object)
            continue
        g, r = seg.start, seg.goal
        T_grasp, T_place = tracks[seg.object][g], tracks[seg.object][r]
        grasp, place = at(g), at(r)
        spot_g, spot_p = fit_spot(model, grasp, betas), fit_spot(model, place, betas)
        info["spot_rms_mm"] += [spot_g.rms_mm, spot_p.rms_mm]
        spot = StandingSpot(spot_g.x, spot_g.y, spot_g.yaw, chosen=True)
        posed_scene = _scene_at(scene, tracks, g)
        obj = posed_scene.object(seg.object)
        approach = approach_of(obj, spot, seg.side, T_place @ invert_T(T_grasp), options)
        rest = start_params(model, spot, betas)
        m = measure(model, posed_scene, obj, T_place, rest, grasp, place, seg.side)
        common = {"sample": sample, "step": step, "hand": seg.side, "obj": obj, "grasp_type": approach,
                  "static_penetration_mm": m.static_penetration_mm, "name": record.name}  # fmt: skip
        rows.append(keyframe_row(
            **common, kind=GRASP, spot=(spot_g.x, spot_g.y, spot_g.yaw), params=grasp, T_world_object=T_grasp,
            hand_object_mm=m.hand_object_distance_mm, siv_cm3=m.siv_cm3,
        ))  # fmt: skip
        rows.append(keyframe_row(
            **common, kind=PLACE, spot=(spot_p.x, spot_p.y, spot_p.yaw), params=place, T_world_object=T_place,
            hand_object_mm=m.place_hand_object_distance_mm, siv_cm3=float("nan"),
        ))  # fmt: skip
        info["pairs"] += 1
    return rows, info


@dataclass
class SequenceKeyframesSummary:
    data: str
    out: str
    sequences: int = 0
    with_rows: int = 0
    keyframes: int = 0
    passed: int = 0
    by_source: dict[str, dict[str, int]] = field(default_factory=dict)
    skipped: list[dict[str, str]] = field(default_factory=list)
    spot_rms_mm: dict[str, float] = field(default_factory=dict)
    shards: list[str] = field(default_factory=list)
    wall_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def keyframes_from_sequences(
    data: str | Path,
    out: str | Path,
    *,
    dtype: type = np.float16,
    limit: int | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> SequenceKeyframesSummary:
    """Write the keyframe rows of every sequence under ``data`` into ``out`` (shards of
    :data:`~favor.dataset.keyframes.SHARD_SIZE` sequences, replaced whole on a rerun) and its summary file."""
    from favor.body import get_body_model
    from favor.dataset.index import sequence_files, write_json_atomic
    from favor.dataset.sequence import read_sequence

    data, out = Path(data), Path(out)
    if not data.is_dir():
        raise FavorError("invalid-dataset", f"{data}: not a folder")
    files = sequence_files(data)
    if limit is not None:
        files = files[: max(0, limit)]
    if not files:
        raise FavorError("invalid-dataset", f"{data}: no sequence .npz files")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    model = get_body_model()
    summary = SequenceKeyframesSummary(str(data), str(out), sequences=len(files))
    rms: list[float] = []
    for start in range(0, len(files), SHARD_SIZE):
        rows: list[dict[str, Any]] = []
        scenes: list[str] = []
        covered: list[int] = []
        for sample in range(start, min(start + SHARD_SIZE, len(files))):
            path = files[sample]
            rel = str(path.relative_to(data))
            try:
                record = read_sequence(path)
                got, info = sequence_rows(model, record, sample)
            except FavorError as e:
                summary.skipped.append({"sequence": rel, "why": f"{e.type}: {e.detail}"})
                got, info, record = [], {}, None
            if progress is not None:
                progress(sample + 1, len(files), rel)
            if record is None:
                continue
            source = summary.by_source.setdefault(record.source, {"sequences": 0, "keyframes": 0})
            source["sequences"] += 1
            if not got:
                summary.skipped.append({"sequence": rel, "why": str(info.get("why", "no rows"))})
                continue
            for row in got:
                row["scene_index"] = len(scenes)
            scenes.append(record.scene)
            rows += got
            covered.append(sample)
            rms += info["spot_rms_mm"]
            source["keyframes"] += len(got)
            summary.with_rows += 1
        table = KeyframeTable.from_rows(rows, scenes, SEED)
        path = out / f"keyframes-{start // SHARD_SIZE:04d}.npz"
        write_shard(path, table, np.asarray(covered, dtype=np.int64), dtype)
        summary.shards.append(path.name)
        summary.keyframes += len(table)
        summary.passed += int(passes_gates(table).sum()) if len(table) else 0
    if rms:
        summary.spot_rms_mm = {"p50": float(np.median(rms)), "max": float(np.max(rms))}
    summary.wall_s = round(time.perf_counter() - t0, 2)
    write_json_atomic(out / SUMMARY_FILE, summary.as_dict())
    return summary


__all__ = ["SequenceKeyframesSummary", "SpotFit", "fit_spot", "keyframes_from_sequences", "sequence_rows"]
