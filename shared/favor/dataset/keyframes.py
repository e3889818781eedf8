"""Keyframe shards: grasp and place body poses with the object they hold (KNET's training data).

One shard file ``DIR/keyframes-XXXX.npz`` holds the keyframes of samples ``XXXX * SHARD_SIZE ..
(XXXX + 1) * SHARD_SIZE - 1`` of one generator seed (:mod:`favor.datagen.keyframes`), one row per
keyframe (``np.savez_compressed``, no pickles):

=========================  ===================  =====================================================
key                        shape / type         meaning
=========================  ===================  =====================================================
``sample``                 ``(K,)`` int32       generator sample index (the run's seed is ``seed``)
``step``                   ``(K,)`` int8        grounding step of the sample
``kind``                   ``(K,)`` int8        0 grasp, 1 place (the object at its target pose)
``hand``                   ``(K,)`` int8        0 right, 1 left (solved mirrored; stored as it is)
``spot``                   ``(K, 3)`` float32   standing spot ``x, y`` (metres) and ``yaw`` (radians)
``betas``                  ``(K, 10)``          shape coefficients
``global_orient``          ``(K, 3)``           axis-angle, world frame
``transl``                 ``(K, 3)`` float32   metres, world frame
``body_pose``              ``(K, 21, 3)``       axis-angle, SMPL-X joints 1-21
``left_hand_pose``         ``(K, 15, 3)``       axis-angle offsets from the mean hand
``right_hand_pose``        ``(K, 15, 3)``       the same, right hand
``object_pose``            ``(K, 4, 4)`` f32    ``T_world_object`` at this keyframe
``support_height``         ``(K,)`` float32     the object's lowest point at this keyframe (its support's top)
``grasp_type``             ``(K,)`` str         ``side`` | ``top`` | ``pinch`` (the grasp plan's)
``object``                 ``(K,)`` str         the scene object as JSON (``favor.scene/v1`` object, shape)
``hand_object_mm``         ``(K,)`` float32     nearest hand vertex to the object (0 touching)
``siv_cm3``                ``(K,)`` float32     object volume inside the body (grasp rows; NaN on place)
``static_penetration_mm``  ``(K,)`` float32     deepest body vertex inside a static object (the step's)
``seconds``                ``(K,)`` float32     the optimizer's time for this keyframe
``iterations``             ``(K,)`` int32       the optimizer's iterations for this keyframe
``scene_index``            ``(K,)`` int32       row of ``scenes`` the keyframe was solved in
``name``                   ``(K,)`` str         the sample's name, whose split it follows (optional: a shard
                                                without it names its rows ``sample_name(seed, sample)``)
``scenes``                 ``(S,)`` str         the scenes (``favor.scene/v1`` JSON), objects at the sample's start
``seed``                   scalar int64         generator seed
``samples``                ``(N,)`` int32       every sample index of the shard that succeeded
``version``                scalar int64         :data:`FORMAT_VERSION`
=========================  ===================  =====================================================

Rows without a key marked float32 are stored float16 when the shard is compact (:func:`write_shard`
``dtype``).  :func:`read_keyframes` reads every shard of a folder into one :class:`KeyframeTable`.
"""

from __future__ import annotations

import re
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from favor.dataset.index import sample_name
from favor.dataset.sequence import write_npz_atomic
from favor.errors import FavorError

FORMAT_VERSION = 1
SHARD_SIZE = 500
"""Samples per shard file."""
SHARD_RE = re.compile(r"^keyframes-(\d{4,})\.npz$")

GRASP, PLACE = 0, 1
RIGHT, LEFT = 0, 1

_PRECISE = {"spot", "transl", "object_pose", "support_height", "hand_object_mm", "siv_cm3",
            "static_penetration_mm", "seconds"}  # fmt: skip
"""Float columns always stored float32 (positions: float16 is ~2 mm at 2-4 m from the origin)."""


@dataclass
class KeyframeTable:
    """Keyframe rows (see the module docstring for the columns); ``scenes`` indexed by ``scene_index``."""

    sample: np.ndarray
    step: np.ndarray
    kind: np.ndarray
    hand: np.ndarray
    spot: np.ndarray
    betas: np.ndarray
    global_orient: np.ndarray
    transl: np.ndarray
    body_pose: np.ndarray
    left_hand_pose: np.ndarray
    right_hand_pose: np.ndarray
    object_pose: np.ndarray
    support_height: np.ndarray
    grasp_type: np.ndarray
    object: np.ndarray
    hand_object_mm: np.ndarray
    siv_cm3: np.ndarray
    static_penetration_mm: np.ndarray
    seconds: np.ndarray
    iterations: np.ndarray
    scene_index: np.ndarray
    name: np.ndarray
    scenes: np.ndarray
    seed: int = 0

    def __post_init__(self) -> None:
        problems = _check(self)
        if problems:
            raise FavorError("invalid-keyframes", "; ".join(problems))

    def __len__(self) -> int:
        return int(self.sample.shape[0])

    @classmethod
    def row_columns(cls) -> list[str]:
        return [f.name for f in fields(cls) if f.name not in ("scenes", "seed")]

    @classmethod
    def empty(cls, seed: int = 0) -> KeyframeTable:
        return cls.from_rows([], [], seed)

    @classmethod
    def from_rows(cls, rows: list[dict[str, Any]], scenes: list[str], seed: int = 0) -> KeyframeTable:
        """Rows as dicts of the row columns (``scene_index`` into ``scenes``; a row without ``name`` is
        generator sample ``sample`` of ``seed``)."""
        rows = [r if "name" in r else r | {"name": sample_name(seed, int(r["sample"]))} for r in rows]
        cols: dict[str, Any] = {}
        for name, (shape, dtype) in _COLUMNS.items():
            values = [np.asarray(r[name]) for r in rows]
            cols[name] = np.stack(values).astype(dtype) if values else np.zeros((0, *shape), dtype=dtype)
            if cols[name].shape[1:] != shape:
                raise FavorError("invalid-keyframes", f"column {name} must be (K, {shape}), got {cols[name].shape}")
        return cls(**cols, scenes=np.asarray(scenes, dtype=np.str_), seed=seed)

    def select(self, mask: np.ndarray) -> KeyframeTable:
        """The rows where ``mask`` (bool or indices) holds; the scenes kept whole."""
        cols = {name: getattr(self, name)[mask] for name in self.row_columns()}
        return KeyframeTable(**cols, scenes=self.scenes, seed=self.seed)

    @staticmethod
    def concat(tables: list[KeyframeTable]) -> KeyframeTable:
        """One table of several (scene indices shifted; ``seed`` the first table's)."""
        if not tables:
            return KeyframeTable.empty()
        cols: dict[str, Any] = {}
        offsets = np.cumsum([0] + [len(t.scenes) for t in tables[:-1]])
        for name in KeyframeTable.row_columns():
            parts = [getattr(t, name) for t in tables]
            if name == "scene_index":
                parts = [p + off for p, off in zip(parts, offsets, strict=True)]
            cols[name] = np.concatenate(parts)
        scenes = np.concatenate([t.scenes for t in tables])
        return KeyframeTable(**cols, scenes=scenes, seed=tables[0].seed)


_COLUMNS: dict[str, tuple[tuple[int, ...], Any]] = {
    "sample": ((), np.int32), "step": ((), np.int8), "kind": ((), np.int8), "hand": ((), np.int8),
    "spot": ((3,), np.float32), "betas": ((10,), np.float32), "global_orient": ((3,), np.float32),
    "transl": ((3,), np.float32), "body_pose": ((21, 3), np.float32), "left_hand_pose": ((15, 3), np.float32),
    "right_hand_pose": ((15, 3), np.float32), "object_pose": ((4, 4), np.float32),
    "support_height": ((), np.float32), "grasp_type": ((), np.str_), "object": ((), np.str_),
    "hand_object_mm": ((), np.float32), "siv_cm3": ((), np.float32), "static_penetration_mm": ((), np.float32),
    "seconds": ((), np.float32), "iterations": ((), np.int32), "scene_index": ((), np.int32),
    "name": ((), np.str_),
}  # fmt: skip


def _check(t: KeyframeTable) -> list[str]:
    out: list[str] = []
    k = t.sample.shape[0] if t.sample.ndim == 1 else -1
    for name, (shape, _) in _COLUMNS.items():
        a = getattr(t, name)
        if tuple(a.shape) != (k, *shape):
            out.append(f"{name} must be ({k}, {', '.join(map(str, shape))}), got {tuple(a.shape)}")
        elif a.dtype.kind == "f" and name != "siv_cm3" and not np.isfinite(a).all():
            out.append(f"{name} has non-finite values")
    if not out:
        if k and (t.scene_index.min() < 0 or t.scene_index.max() >= len(t.scenes)):
            out.append(f"scene_index must index the {len(t.scenes)} scenes")
        if not np.isin(t.kind, (GRASP, PLACE)).all() or not np.isin(t.hand, (RIGHT, LEFT)).all():
            out.append("kind and hand must be 0 or 1")
    return out


def shard_path(out_dir: str | Path, index: int) -> Path:
    """The shard file holding sample ``index``."""
    return Path(out_dir) / f"keyframes-{index // SHARD_SIZE:04d}.npz"


def write_shard(path: str | Path, table: KeyframeTable, samples: np.ndarray, dtype: type = np.float16) -> Path:
    """Write ``table`` (the keyframes of ``samples``) to ``path`` atomically.

    ``dtype``: storage of the float columns not in :data:`_PRECISE` (float16 for committed shards).
    """
    if dtype not in (np.float16, np.float32):
        raise ValueError(f"dtype must be float16 or float32, got {dtype}")
    path = Path(path)
    arrays: dict[str, Any] = {}
    for name in KeyframeTable.row_columns():
        a = getattr(table, name)
        arrays[name] = a.astype(dtype) if a.dtype.kind == "f" and name not in _PRECISE else a
    arrays |= {
        "scenes": table.scenes.astype(np.str_),
        "seed": np.int64(table.seed),
        "samples": np.asarray(sorted(set(int(s) for s in samples)), dtype=np.int32),
        "version": np.int64(FORMAT_VERSION),
    }
    return write_npz_atomic(path, arrays)


def read_shard(path: str | Path) -> tuple[KeyframeTable, np.ndarray]:
    """(the table, the sample indices the shard covers); floats widened to float32."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise FavorError("invalid-keyframes", f"{path.name}: not a readable keyframe shard ({e})") from e
    if "name" not in data and "sample" in data:
        data["name"] = np.asarray(
            [sample_name(int(data.get("seed", 0)), int(i)) for i in data["sample"]], dtype=np.str_
        )
    missing = [k for k in [*KeyframeTable.row_columns(), "scenes", "samples"] if k not in data]
    if missing:
        raise FavorError("invalid-keyframes", f"{path.name}: missing {', '.join(missing)}")
    version = int(data.get("version", FORMAT_VERSION))
    if version > FORMAT_VERSION:
        raise FavorError("invalid-keyframes", f"{path.name}: format version {version} is newer than {FORMAT_VERSION}")
    cols = {name: data[name].astype(_COLUMNS[name][1]) for name in KeyframeTable.row_columns()}
    try:
        table = KeyframeTable(**cols, scenes=data["scenes"].astype(np.str_), seed=int(data.get("seed", 0)))
    except FavorError as e:
        raise FavorError("invalid-keyframes", f"{path.name}: {e.detail}") from e
    return table, data["samples"].astype(np.int64)


def shard_files(folder: str | Path) -> list[Path]:
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if SHARD_RE.match(p.name))


def read_keyframes(folder: str | Path, *, passed_only: bool = False) -> KeyframeTable:
    """Every shard of ``folder`` as one table (shard order, rows as stored).

    ``passed_only``: only the rows within the keyframe gates (:func:`passes_gates`).
    """
    files = shard_files(folder)
    if not files:
        raise FavorError("invalid-keyframes", f"{folder}: no keyframes-XXXX.npz shards")
    table = KeyframeTable.concat([read_shard(p)[0] for p in files])
    return table.select(passes_gates(table)) if passed_only else table


HAND_OBJECT_MAX_MM = 5.0
SIV_MAX_CM3 = 2.0
STATIC_PENETRATION_MAX_MM = 5.0
"""The keyframe gates (issue 12; ``favor eval keyframes`` reports against the same)."""


def passes_gates(table: KeyframeTable) -> np.ndarray:
    """``(K,)`` bool: hand-object <= 5 mm, SIV <= 2 cm^3 (grasp rows), static penetration <= 5 mm."""
    siv_ok = np.where(np.isnan(table.siv_cm3), True, table.siv_cm3 <= SIV_MAX_CM3)
    return (
        (table.hand_object_mm <= HAND_OBJECT_MAX_MM)
        & siv_ok
        & (table.static_penetration_mm <= STATIC_PENETRATION_MAX_MM)
    )
