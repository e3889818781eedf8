"""The dataset index: every sequence under a folder, validated, with its split (``favor dataset build``).

``DIR/index.json`` (schema ``favor.dataset-index/v1``, written atomically)::

    {"schema": "favor.dataset-index/v1", "root": ".", "split_rule": "sha256(name) ...",
     "counts": {"train": n, "val": n, "test": n},
     "sequences": [{"name", "path", "frames", "fps", "duration_s", "source", "body_model",
                    "objects": [{"id", "category"}], "instruction",
                    "relations": [{"object", "relation", "reference", "region"}], "split"}],
     "skipped": [{"path", "problem"}]}

The split is by sequence and deterministic: the first 8 hex digits of ``sha256(name)`` read as a
number in [0, 1) put a sequence in ``train`` below 0.8, ``val`` below 0.9, ``test`` above.  A
sequence keeps its split when others are added or removed.  A file that does not read as a
sequence is listed in ``skipped`` with its problem and never stops the build.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from favor.dataset.sequence import SequenceRecord, read_sequence
from favor.errors import FavorError

INDEX_SCHEMA = "favor.dataset-index/v1"
INDEX_FILE = "index.json"
SPLITS = ("train", "val", "test")
SPLIT_BOUNDS = (0.8, 0.9)
SPLIT_RULE = "u = int(sha256(name)[:8], 16) / 2**32; train if u < 0.8, val if u < 0.9, else test"


@dataclass(frozen=True)
class RelationInfo:
    """One placement of a sequence: the moved object, its relation (docs/contracts.md#relations), reference/region."""

    object: str
    relation: str
    reference: str | None = None
    region: str | None = None


@dataclass(frozen=True)
class IndexEntry:
    """One sequence of the index (``path`` relative to the dataset root, POSIX separators)."""

    name: str
    path: str
    frames: int
    fps: float
    duration_s: float
    source: str
    body_model: str
    objects: list[dict[str, str]]
    instruction: str
    relations: list[RelationInfo]
    split: str


@dataclass
class DatasetIndex:
    """The index of one dataset folder."""

    sequences: list[IndexEntry] = field(default_factory=list)
    skipped: list[dict[str, str]] = field(default_factory=list)

    def counts(self) -> dict[str, int]:
        return {s: sum(e.split == s for e in self.sequences) for s in SPLITS}

    def as_dict(self) -> dict[str, Any]:
        return {
            "schema": INDEX_SCHEMA,
            "root": ".",
            "split_rule": SPLIT_RULE,
            "counts": self.counts(),
            "sequences": [asdict(e) for e in self.sequences],
            "skipped": list(self.skipped),
        }


def sample_name(seed: int, index: int) -> str:
    """The name of generator sample ``index`` of ``seed`` (sequences and keyframe samples alike)."""
    return f"synth-s{seed}-{index:06d}"


def split_of(name: str) -> str:
    """``train`` / ``val`` / ``test`` for a sequence name (8:1:1 over many names; see the module docstring)."""
    u = int(hashlib.sha256(name.encode("utf-8")).hexdigest()[:8], 16) / 2**32
    return SPLITS[0] if u < SPLIT_BOUNDS[0] else SPLITS[1] if u < SPLIT_BOUNDS[1] else SPLITS[2]


def sequence_files(root: Path) -> list[Path]:
    """Every ``*.npz`` under ``root`` (recursively), skipping hidden files and folders (temp files), sorted."""
    out = []
    for p in root.rglob("*.npz"):
        rel = p.relative_to(root)
        if any(part.startswith(".") for part in rel.parts) or not p.is_file():
            continue
        out.append(p)
    return sorted(out)


def _categories(scene_json: str) -> dict[str, str]:
    if not scene_json:
        return {}
    try:
        doc = json.loads(scene_json)
        return {str(o["id"]): str(o.get("category", o["id"])) for o in doc.get("objects", [])}
    except (json.JSONDecodeError, AttributeError, KeyError, TypeError):
        return {}


def relations_from_instruction(scene_json: str, instruction: str) -> list[RelationInfo]:
    """The placements the offline rule parser reads in ``instruction`` over the scene ([] when it cannot)."""
    if not scene_json or not instruction:
        return []
    from favor.grounding.llm import get_llm
    from favor.grounding.program import Locate, Place, parse_program
    from favor.schemas.scene import Scene

    try:
        scene = Scene.model_validate_json(scene_json)
        program = parse_program(get_llm("rules").write_program(instruction, scene))
    except (FavorError, ValueError):
        return []
    phrases = {s.var: s.phrase for s in program.statements if isinstance(s, Locate)}
    return [
        RelationInfo(phrases.get(s.obj, s.obj), s.relation, phrases.get(s.reference or "", s.reference), s.region)
        for s in program.statements
        if isinstance(s, Place)
    ]


def relations_of(record: SequenceRecord) -> list[RelationInfo]:
    """The sequence's placements: its grounding steps when stored, else what the instruction says."""
    steps = (record.grounding or {}).get("steps") or []
    if steps:
        return [
            RelationInfo(str(s.get("object")), str(s.get("relation")), s.get("reference"), s.get("region"))
            for s in steps
            if isinstance(s, dict)
        ]
    return relations_from_instruction(record.scene, record.instruction)


def entry_of(record: SequenceRecord, rel_path: str) -> IndexEntry:
    cats = _categories(record.scene)
    ids = list(record.object_ids) or ([record.object_id] if record.object_id else [])
    return IndexEntry(
        name=record.name,
        path=rel_path,
        frames=record.num_frames,
        fps=record.fps,
        duration_s=round(record.duration_s, 4),
        source=record.source,
        body_model=record.body_model,
        objects=[{"id": i, "category": cats.get(i, i)} for i in ids],
        instruction=record.instruction,
        relations=relations_of(record),
        split=split_of(record.name),
    )


def build_index(root: Path, on_skip: Callable[[str, str], None] | None = None) -> DatasetIndex:
    """Scan ``root`` for sequences and index them (bad files go to ``skipped``; ``on_skip(path, problem)``)."""
    root = Path(root)
    if not root.is_dir():
        raise FavorError("invalid-request", f"{root} is not a folder")
    index = DatasetIndex()
    seen: dict[str, str] = {}
    for path in sequence_files(root):
        rel = path.relative_to(root).as_posix()
        try:
            record = read_sequence(path)
            if record.name in seen:
                raise FavorError(
                    "invalid-sequence", f"duplicate sequence name {record.name!r} (also {seen[record.name]})"
                )
        except FavorError as e:
            index.skipped.append({"path": rel, "problem": f"{e.type}: {e.detail}"})
            if on_skip is not None:
                on_skip(rel, f"{e.type}: {e.detail}")
            continue
        seen[record.name] = rel
        index.sequences.append(entry_of(record, rel))
    return index


def write_json_atomic(path: Path, doc: Any) -> Path:
    """Write ``doc`` as JSON to ``path`` through a temp file and a rename (no half-written file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=1)
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would keep a dataset file from other users
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_index(root: Path, index: DatasetIndex) -> Path:
    return write_json_atomic(Path(root) / INDEX_FILE, index.as_dict())


def load_index(root: Path) -> dict[str, Any]:
    """``DIR/index.json`` as a dict (``invalid-dataset-index`` when missing or not this schema)."""
    path = Path(root) / INDEX_FILE
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise FavorError(
            "invalid-dataset-index", f"{path}: cannot read the index ({e}); run `favor dataset build`"
        ) from e
    if not isinstance(doc, dict) or doc.get("schema") != INDEX_SCHEMA:
        raise FavorError("invalid-dataset-index", f"{path}: not a {INDEX_SCHEMA} document")
    return doc
