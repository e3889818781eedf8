"""Summary numbers of an indexed dataset (``favor dataset stats``).

Read from ``DIR/index.json`` (:mod:`favor.dataset.index`): sequence and frame counts, total and
mean durations (seconds) overall and per split, how often each object category, relation and
source appears, and how many files the build skipped.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from favor.dataset.index import INDEX_SCHEMA, SPLITS

STATS_SCHEMA = "favor.dataset-stats/v1"


def _durations(entries: list[dict[str, Any]]) -> dict[str, Any]:
    total = sum(float(e["duration_s"]) for e in entries)
    return {
        "sequences": len(entries),
        "frames": sum(int(e["frames"]) for e in entries),
        "total_duration_s": round(total, 3),
        "mean_duration_s": round(total / len(entries), 3) if entries else None,
    }


def _sorted(counter: Counter[str]) -> dict[str, int]:
    return dict(sorted(counter.items(), key=lambda kv: (-kv[1], kv[0])))


def dataset_stats(index: dict[str, Any]) -> dict[str, Any]:
    """The ``favor.dataset-stats/v1`` summary of a ``favor.dataset-index/v1`` document.

    Returns ``{"schema", "sequences", "frames", "total_duration_s", "mean_duration_s",
    "splits": {split: {sequences, frames, total_duration_s, mean_duration_s, share}},
    "objects": {category: n}, "relations": {relation: n}, "sources": {source: n},
    "body_models": {model: n}, "fps": {fps: n}, "skipped": n}``; ``share`` is the split's part of
    the sequences (0-1).
    """
    if index.get("schema") != INDEX_SCHEMA:
        raise ValueError(f"not a {INDEX_SCHEMA} document")
    entries: list[dict[str, Any]] = list(index.get("sequences", []))
    out: dict[str, Any] = {"schema": STATS_SCHEMA, **_durations(entries)}
    splits = {}
    for s in SPLITS:
        part = [e for e in entries if e["split"] == s]
        splits[s] = {**_durations(part), "share": round(len(part) / len(entries), 4) if entries else None}
    out["splits"] = splits
    out["objects"] = _sorted(Counter(o["category"] for e in entries for o in e.get("objects", [])))
    out["relations"] = _sorted(Counter(r["relation"] for e in entries for r in e.get("relations", [])))
    out["sources"] = _sorted(Counter(str(e["source"]) for e in entries))
    out["body_models"] = _sorted(Counter(str(e["body_model"]) for e in entries))
    out["fps"] = _sorted(Counter(f"{float(e['fps']):g}" for e in entries))
    out["skipped"] = len(index.get("skipped", []))
    return out
