"""One dataset sequence (docs/contracts.md#dataset-sequence): AMASS / SMPL-X layout, the moved object, key frames.

File layout (``np.savez_compressed``, no pickles):

====================  =========================  ===============================================
key                   shape / type               meaning
====================  =========================  ===============================================
``poses``             ``(T, 165)`` float         axis-angle, the 55 SMPL-X joints in AMASS order
``trans``             ``(T, 3)`` float           metres, z-up world (global_orient holds the turn)
``betas``             ``(10,)`` float            shape coefficients
``mocap_framerate``   scalar float               frames per second
``gender``            str                        ``"neutral"`` | ``"male"`` | ``"female"``
``object_id``         str                        the (first) moved object, ``""`` when none
``object_poses``      ``(T, 4, 4)`` float        ``T_world_object`` of ``object_id`` (identity when none)
``grasp_frame``       scalar int                 first grasp, ``-1`` when none
``release_frame``     scalar int                 first release, ``-1`` when none
``scene``             str                        the ``favor.scene/v1`` JSON, ``""`` when unknown
``instruction``       str                        the instruction, ``""`` when unknown
``events``            str                        JSON list of ``{"frame", "type", "object", "hand"}``
``source``            str                        ``"capture"`` or ``"synthetic"``
``body_model``        str                        the body model the parameters are for
====================  =========================  ===============================================

Optional keys: ``object_ids`` ``(K,)`` str and ``objects_poses`` ``(K, T, 4, 4)`` for every moved
object (multi-step sequences); ``marker_labels`` ``(M,)`` str and ``marker_positions`` ``(T, M, 3)``
(metres, NaN where unseen) for ingested captures; ``grounding`` str (the ``favor.motion/v1`` grounding
object as JSON: program and steps with each step's relation) and ``generator`` str (JSON of what made a
synthetic sequence: seed, index, template, clutter) -- both ``""`` or absent when unknown.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from favor.errors import FavorError

POSE_DIM = 165
NUM_BETAS = 10
_FLOAT_DTYPES = (np.float16, np.float32, np.float64)


@dataclass
class SequenceRecord:
    """A dataset sequence in memory (arrays as stored; see the module docstring for the layout)."""

    name: str
    poses: np.ndarray
    trans: np.ndarray
    betas: np.ndarray
    fps: float
    gender: str = "neutral"
    object_id: str = ""
    object_poses: np.ndarray | None = None
    grasp_frame: int = -1
    release_frame: int = -1
    scene: str = ""
    instruction: str = ""
    events: list[dict[str, Any]] = field(default_factory=list)
    source: str = "synthetic"
    body_model: str = "mannequin"
    object_ids: tuple[str, ...] = ()
    objects_poses: np.ndarray | None = None
    marker_labels: tuple[str, ...] = ()
    marker_positions: np.ndarray | None = None
    grounding: dict[str, Any] | None = None
    generator: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        problems = _check(self)
        if problems:
            raise FavorError("invalid-sequence", f"sequence {self.name!r}: " + "; ".join(problems))

    @property
    def num_frames(self) -> int:
        return int(self.poses.shape[0])

    @property
    def duration_s(self) -> float:
        return self.num_frames / self.fps


def _check(r: SequenceRecord) -> list[str]:
    out: list[str] = []
    t = r.poses.shape[0] if r.poses.ndim == 2 else -1
    if r.poses.ndim != 2 or r.poses.shape[1] != POSE_DIM:
        out.append(f"poses must be (T, {POSE_DIM}), got {r.poses.shape}")
    if r.trans.shape != (t, 3):
        out.append(f"trans must be ({t}, 3), got {r.trans.shape}")
    if r.betas.shape != (NUM_BETAS,):
        out.append(f"betas must be ({NUM_BETAS},), got {r.betas.shape}")
    if not (np.isfinite(r.fps) and 0 < r.fps <= 1000):
        out.append(f"fps must be in (0, 1000], got {r.fps}")
    if r.object_poses is not None and r.object_poses.shape != (t, 4, 4):
        out.append(f"object_poses must be ({t}, 4, 4), got {r.object_poses.shape}")
    if r.objects_poses is not None and r.objects_poses.shape != (len(r.object_ids), t, 4, 4):
        out.append(f"objects_poses must be ({len(r.object_ids)}, {t}, 4, 4), got {r.objects_poses.shape}")
    if r.marker_positions is not None and r.marker_positions.shape != (t, len(r.marker_labels), 3):
        out.append(f"marker_positions must be ({t}, {len(r.marker_labels)}, 3), got {r.marker_positions.shape}")
    for key in ("poses", "trans", "betas", "object_poses", "objects_poses"):
        a = getattr(r, key)
        if a is not None and not np.isfinite(a).all():
            out.append(f"{key} has non-finite values")
    for key in ("grasp_frame", "release_frame"):
        f = getattr(r, key)
        if not -1 <= f < max(t, 0):
            out.append(f"{key} must be -1 or a frame index below {t}, got {f}")
    return out


def write_sequence(path: str | Path, record: SequenceRecord, dtype: type = np.float32) -> Path:
    """Write ``record`` to ``path`` (``.npz``) atomically: a reader never sees a half-written file.

    ``dtype`` is the storage type of the float arrays (float16 for compact committed shards).
    """
    if dtype not in _FLOAT_DTYPES:
        raise ValueError(f"dtype must be one of float16, float32, float64, got {dtype}")
    path = Path(path)
    arrays: dict[str, Any] = {
        "poses": record.poses.astype(dtype),
        "trans": record.trans.astype(dtype),
        "betas": record.betas.astype(dtype),
        "mocap_framerate": np.float64(record.fps),
        "gender": np.str_(record.gender),
        "object_id": np.str_(record.object_id),
        "object_poses": (
            record.object_poses if record.object_poses is not None else np.tile(np.eye(4), (record.num_frames, 1, 1))
        ).astype(dtype),
        "grasp_frame": np.int64(record.grasp_frame),
        "release_frame": np.int64(record.release_frame),
        "scene": np.str_(record.scene),
        "instruction": np.str_(record.instruction),
        "events": np.str_(json.dumps(record.events)),
        "source": np.str_(record.source),
        "body_model": np.str_(record.body_model),
    }
    if record.objects_poses is not None:
        arrays["object_ids"] = np.array(record.object_ids, dtype=np.str_)
        arrays["objects_poses"] = record.objects_poses.astype(dtype)
    if record.marker_positions is not None:
        arrays["marker_labels"] = np.array(record.marker_labels, dtype=np.str_)
        arrays["marker_positions"] = record.marker_positions.astype(dtype)
    if record.grounding is not None:
        arrays["grounding"] = np.str_(json.dumps(record.grounding))
    if record.generator:
        arrays["generator"] = np.str_(json.dumps(record.generator))
    return write_npz_atomic(path, arrays)


def write_npz_atomic(path: str | Path, arrays: dict[str, Any]) -> Path:
    """``np.savez_compressed`` to ``path`` through a temporary file and a rename: a reader sees the old file
    or the whole new one, never a half-written one (a killed writer leaves at most a ``.npz.tmp``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".npz.tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would keep a dataset file from other users
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_sequence(path: str | Path) -> SequenceRecord:
    """Read a sequence written by :func:`write_sequence` (or any AMASS-style npz with the required keys).

    Floats come back as float32 (the stored dtype widened).  A missing key, a wrong shape or a file that
    is not an npz is an ``invalid-sequence`` problem naming the file.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise FavorError("invalid-sequence", f"{path.name}: not a readable .npz sequence ({e})") from e
    missing = [k for k in ("poses", "trans", "betas", "mocap_framerate") if k not in data]
    if missing:
        raise FavorError("invalid-sequence", f"{path.name}: missing {', '.join(missing)}")

    def text(key: str, default: str = "") -> str:
        return str(data[key]) if key in data else default

    def f32(key: str) -> np.ndarray | None:
        return data[key].astype(np.float32) if key in data else None

    betas = data["betas"].astype(np.float32).reshape(-1)[:NUM_BETAS]
    betas = np.pad(betas, (0, NUM_BETAS - betas.shape[0]))

    def doc(key: str, default: str) -> Any:
        try:
            return json.loads(text(key) or default)
        except json.JSONDecodeError as e:
            raise FavorError("invalid-sequence", f"{path.name}: {key} is not JSON ({e})") from e

    events = doc("events", "[]")
    grounding = doc("grounding", "null")
    generator = doc("generator", "{}")
    return SequenceRecord(
        name=path.stem,
        poses=data["poses"].astype(np.float32),
        trans=data["trans"].astype(np.float32),
        betas=betas,
        fps=float(data["mocap_framerate"]),
        gender=text("gender", "neutral"),
        object_id=text("object_id"),
        object_poses=f32("object_poses"),
        grasp_frame=int(data["grasp_frame"]) if "grasp_frame" in data else -1,
        release_frame=int(data["release_frame"]) if "release_frame" in data else -1,
        scene=text("scene"),
        instruction=text("instruction"),
        events=events if isinstance(events, list) else [],
        source=text("source", "capture"),
        body_model=text("body_model", "smplx"),
        object_ids=tuple(str(s) for s in data["object_ids"]) if "object_ids" in data else (),
        objects_poses=f32("objects_poses"),
        marker_labels=tuple(str(s) for s in data["marker_labels"]) if "marker_labels" in data else (),
        marker_positions=f32("marker_positions"),
        grounding=grounding if isinstance(grounding, dict) else None,
        generator=generator if isinstance(generator, dict) else {},
    )
