"""KNET's training arrays: keyframe rows -> conditions, target poses and the object's surface in S.

The rows are the generator's (:mod:`favor.datagen.keyframes`): every packed shard of a folder and,
so a run in progress can be trained on, the finished samples still in its ``parts/*.jsonl``
(:func:`read_all`).  Only rows within the keyframe gates are kept; grasp and place rows alike;
left-hand rows are mirrored to the right by :mod:`favor.knet.features` itself.

The split is by *sample* (a sample's grasp and place keyframes never straddle splits), with the
dataset index's rule on the sample's name (:func:`favor.dataset.index.split_of`, 8:1:1).

Besides the condition and the pose, each row carries what the training losses need and the
network never sees: :data:`OBJECT_POINTS` surface samples of the right-handed object with their
outward normals, in the standing frame S (the frame the body losses are computed in, see
:func:`favor.knet.train.standing_frame_params`).  Features cost ~70 ms a row, so they are cached
on disk by a digest of the row's content (:func:`build_arrays` ``cache``).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from favor.dataset.keyframes import GRASP, LEFT, KeyframeTable, passes_gates, read_shard, shard_files
from favor.errors import FavorError

OBJECT_POINTS = 1024
"""Surface samples per row for the contact and penetration losses."""
OBJECT_POINTS_SEED = 1
CACHE_VERSION = 1
_SYNTH_NAME = re.compile(r"^synth-s(\d+)-\d+$")


def read_all(folder: str | Path) -> KeyframeTable:
    """Every keyframe row of a generator folder: the packed shards, then the part files' samples not yet packed."""
    from favor.datagen.keyframes import PARTS_DIR, _read_part

    folder = Path(folder)
    if not folder.is_dir():
        raise FavorError("invalid-keyframes", f"{folder}: not a folder")
    tables, seen = [], set()
    seed = 0
    for p in shard_files(folder):
        table, samples = read_shard(p)
        seed = table.seed
        tables.append(table)
        seen |= {int(s) for s in samples}
    for part in sorted((folder / PARTS_DIR).glob("keyframes-*.jsonl")):
        for doc in _read_part(part):
            if int(doc["index"]) in seen or not doc.get("rows"):
                continue
            seen.add(int(doc["index"]))
            rows = [r | {"scene_index": 0} for r in doc["rows"]]
            tables.append(KeyframeTable.from_rows(rows, [doc["scene"]], seed))
    if not tables:
        raise FavorError("invalid-keyframes", f"{folder}: no keyframe shards or part files")
    return KeyframeTable.concat(tables)


@dataclass
class KnetArrays:
    """Training rows (all float32 unless noted)."""

    conditions: np.ndarray
    """``(N, 1047)``"""
    poses: np.ndarray
    """``(N, 225)`` targets"""
    betas: np.ndarray
    """``(N, 10)``"""
    points: np.ndarray
    """``(N, OBJECT_POINTS, 3)`` object surface samples in S, metres"""
    normals: np.ndarray
    """``(N, OBJECT_POINTS, 3)`` their outward unit normals"""
    spacing: np.ndarray
    """``(N,)`` mean distance between neighbouring samples, metres (``sqrt(area / OBJECT_POINTS)``)"""
    kind: np.ndarray
    """``(N,)`` int8 grasp 0 / place 1"""
    hand: np.ndarray
    """``(N,)`` int8 right 0 / left 1 (as solved; the arrays are all right-handed)"""
    sample: np.ndarray
    """``(N,)`` int64 generator sample index (of the row's source; the split follows its name)"""
    name: np.ndarray
    """``(N,)`` str the row's sample name"""
    split: np.ndarray
    """``(N,)`` str ``train`` | ``val`` | ``test``"""

    def __len__(self) -> int:
        return int(self.conditions.shape[0])

    def select(self, mask: np.ndarray) -> KnetArrays:
        return KnetArrays(**{k: v[mask] for k, v in self.__dict__.items()})

    def of_split(self, name: str) -> KnetArrays:
        return self.select(self.split == name)

    def digest(self) -> str:
        """sha256 of the rows' conditions and poses (what the network learns from), in order."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.conditions).tobytes())
        h.update(np.ascontiguousarray(self.poses).tobytes())
        return h.hexdigest()


def split_of_sample(seed: int, index: int) -> str:
    """The split of generator sample ``index`` of ``seed``: the dataset index's rule on its name."""
    from favor.dataset.index import sample_name, split_of

    return split_of(sample_name(seed, index))


def read_many(folders: list[str | Path] | tuple[str | Path, ...]) -> KeyframeTable:
    """The rows of several keyframe folders as one table (:func:`read_all` of each; the rows' names keep
    each sample's split, whatever seed or source it came from)."""
    if not folders:
        raise FavorError("invalid-keyframes", "no keyframe folder given")
    return KeyframeTable.concat([read_all(f) for f in folders])


def row_key(table: KeyframeTable, i: int) -> str:
    """A digest of everything row ``i``'s features depend on (the cache key)."""
    h = hashlib.sha256(f"v{CACHE_VERSION}".encode())
    for name in ("hand", "spot", "betas", "global_orient", "transl", "body_pose", "left_hand_pose",
                 "right_hand_pose", "object_pose", "grasp_type", "object"):  # fmt: skip
        a = np.asarray(getattr(table, name)[i])
        h.update(a.tobytes() if a.dtype.kind != "U" else str(a).encode("utf-8"))
    return h.hexdigest()[:32]


def row_features(model: Any, table: KeyframeTable, i: int) -> dict[str, np.ndarray]:
    """Condition, pose target, object surface samples and normals (in S) of row ``i``."""
    import trimesh

    from favor.knet import features as F

    (problem,) = F.problems_from_table(table, np.asarray([i]))
    cond = F.condition(problem)
    pose = F.pose_target(model, problem, F.params_from_table(table, i))
    rh, mesh, _ = F.right_handed(problem)
    pts, faces = trimesh.sample.sample_surface(mesh, OBJECT_POINTS, seed=OBJECT_POINTS_SEED)
    normals = np.asarray(mesh.face_normals)[faces]
    R_S = F.frame_rotation(rh.spot.yaw)
    origin = np.array([rh.spot.x, rh.spot.y, 0.0])
    return {
        "condition": cond,
        "pose": pose,
        "points": ((np.asarray(pts) - origin) @ R_S).astype(np.float32),
        "normals": (normals @ R_S).astype(np.float32),
        "spacing": np.float32(np.sqrt(float(mesh.area) / OBJECT_POINTS)),
    }


def _load_cache(path: Path | None) -> dict[str, dict[str, np.ndarray]]:
    if path is None or not path.is_file():
        return {}
    try:
        with np.load(path, allow_pickle=False) as z:
            if int(z["version"]) != CACHE_VERSION:
                return {}
            keys = [str(k) for k in z["keys"]]
            cols = {n: z[n] for n in ("condition", "pose", "points", "normals", "spacing")}
    except (OSError, ValueError, KeyError, EOFError):
        return {}  # a damaged cache is recomputed, never trusted
    return {k: {n: c[j] for n, c in cols.items()} for j, k in enumerate(keys)}


def _save_cache(path: Path, cache: dict[str, dict[str, np.ndarray]]) -> None:
    keys = sorted(cache)
    if not keys:
        return
    cols: dict[str, Any] = {
        n: np.stack([cache[k][n] for k in keys]) for n in ("condition", "pose", "points", "normals", "spacing")
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".npz.tmp", dir=path.parent)
    with os.fdopen(fd, "wb") as fh:
        np.savez(fh, keys=np.asarray(keys), version=np.asarray(CACHE_VERSION, dtype=np.int64), **cols)
    os.replace(tmp, path)


def build_arrays(
    table: KeyframeTable,
    *,
    passed_only: bool = True,
    cache: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> KnetArrays:
    """The training arrays of ``table``'s rows (within the gates when ``passed_only``), in row order.

    ``cache``: an ``.npz`` file of computed rows, read first and rewritten with the new ones.
    ``progress(done, total)`` is called after each row.
    """
    from favor.body import get_body_model

    rows = np.flatnonzero(passes_gates(table)) if passed_only else np.arange(len(table))
    if not len(rows):
        raise FavorError("invalid-keyframes", "no keyframe rows within the gates to train on")
    cache_path = Path(cache) if cache is not None else None
    cached = _load_cache(cache_path)
    model = get_body_model()
    feats, fresh = [], 0
    for n, i in enumerate(rows):
        key = row_key(table, int(i))
        f = cached.get(key)
        if f is None:
            f = cached[key] = row_features(model, table, int(i))
            fresh += 1
        feats.append(f)
        if progress is not None:
            progress(n + 1, len(rows))
    if cache_path is not None and fresh:
        _save_cache(cache_path, cached)
    from favor.dataset.index import split_of

    names = table.name[rows]
    splits = {str(n): split_of(str(n)) for n in np.unique(names)}
    return KnetArrays(
        conditions=np.stack([f["condition"] for f in feats]).astype(np.float32),
        poses=np.stack([f["pose"] for f in feats]).astype(np.float32),
        betas=table.betas[rows].astype(np.float32),
        points=np.stack([f["points"] for f in feats]).astype(np.float32),
        normals=np.stack([f["normals"] for f in feats]).astype(np.float32),
        spacing=np.asarray([f["spacing"] for f in feats], dtype=np.float32),
        kind=table.kind[rows].astype(np.int8),
        hand=table.hand[rows].astype(np.int8),
        sample=table.sample[rows].astype(np.int64),
        name=names.astype(np.str_),
        split=np.asarray([splits[str(n)] for n in names]),
    )


def summary(table: KeyframeTable, arrays: KnetArrays, source: str | Path) -> dict[str, Any]:
    """What the model card says about the data."""
    objects = set()
    for s in table.object:
        doc = json.loads(str(s))
        objects.add(json.dumps(doc.get("shape", doc), sort_keys=True))
    counts = {s: int((arrays.split == s).sum()) for s in ("train", "val", "test")}
    return {
        "source": str(source),
        "rows_read": len(table),
        "rows": len(arrays),
        "grasp": int((arrays.kind == GRASP).sum()),
        "place": int((arrays.kind != GRASP).sum()),
        "left": int((arrays.hand == LEFT).sum()),
        "samples": len(np.unique(arrays.name)),
        "objects": len(objects),
        "seeds": sorted({int(m.group(1)) for n in np.unique(arrays.name) if (m := _SYNTH_NAME.match(str(n)))}),
        "other_samples": int(sum(not _SYNTH_NAME.match(str(n)) for n in np.unique(arrays.name))),
        **counts,
        "hash": arrays.digest(),
        "generator_commit": _git_head(Path(source)),
    }


def _git_head(path: Path) -> str:
    """HEAD of the git repository holding ``path`` (the generator's code when the data was read), or ``unknown``."""
    import subprocess

    try:
        out = subprocess.run(["git", "-C", str(path if path.is_dir() else path.parent), "rev-parse", "--short=12",
                              "HEAD"], capture_output=True, text=True, timeout=10, check=False)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


__all__ = ["OBJECT_POINTS", "KnetArrays", "build_arrays", "read_all", "read_many", "split_of_sample", "summary"]
