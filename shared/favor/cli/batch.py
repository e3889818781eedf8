"""``favor rearrange --batch JOBS.jsonl -o DIR``: many rearrangements in one process.

Models, caches and imports are loaded once, so a job costs its warm time.  ``JOBS.jsonl`` has one JSON
object a line::

    {"id": "mug-1", "scene": "examples/breakfast_table.json", "instruction": "put the red mug on the plate",
     "options": {"fps": 30, "hand": "auto", "seed": 0}}

``scene`` is a path (relative to the jobs file) or an inline ``favor.scene/v1`` object; ``id``
(``[A-Za-z0-9_-]{1,64}``, default ``job-<line>``) names the output ``DIR/<id>.json``; ``options`` as in
``POST /rearrange``.  Every job's outcome is a line of ``DIR/results.jsonl`` (``id``, ``status``
succeeded / failed / skipped, ``seconds``, ``motion`` or the RFC 9457 ``problem``).  A failing job
never stops the batch; a rerun skips the jobs whose motion already exists (resume).
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from favor.cli import progress
from favor.errors import FavorError, invalid_request
from favor.schemas.api import RearrangeRequest

ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
MAX_LINE_BYTES = 32 * 1024 * 1024


def _job(line: str, number: int, base_dir: Path) -> tuple[str, RearrangeRequest]:
    """``(id, request)`` of one line, validated as ``POST /rearrange`` is (``invalid-request`` otherwise)."""
    from favor.schemas.validate import load_scene, request_from_obj

    try:
        doc = json.loads(line)
    except json.JSONDecodeError as e:
        raise invalid_request(f"line {number} is not JSON: {e.msg}") from e
    if not isinstance(doc, dict):
        raise invalid_request(f"line {number} must be a JSON object")
    unknown = sorted(set(doc) - {"id", "scene", "instruction", "options"})
    if unknown:
        raise invalid_request(f"line {number}: unknown fields {unknown}; allowed: id, scene, instruction, options")
    job_id = doc.get("id", f"job-{number}")
    if not isinstance(job_id, str) or not ID_RE.match(job_id):
        raise invalid_request(f"line {number}: id must match [A-Za-z0-9_-]{{1,64}}, got {job_id!r}")
    scene = doc.get("scene")
    if isinstance(scene, str):  # a scene file, read as `favor rearrange SCENE.json` reads it
        scene = load_scene((base_dir / scene).resolve()).dump()
    body = {"scene": scene, "instruction": doc.get("instruction"), "options": doc.get("options") or {}}
    try:
        return job_id, request_from_obj(body)
    except FavorError as e:
        raise replace(e, detail=f"line {number}: {e.detail}") from e


def run_batch(jobs_path: Path, out_dir: Path) -> dict[str, Any]:
    """Run every job of ``jobs_path`` into ``out_dir``; the summary (also the CLI's stdout)."""
    from favor.cli.commands import _write_motion
    from favor.motion.stage import rearrange

    try:
        lines = jobs_path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise FavorError("invalid-request", f"cannot read the jobs file {jobs_path}: {e}") from e
    jobs = [(k + 1, line) for k, line in enumerate(lines) if line.strip()]
    out_dir.mkdir(parents=True, exist_ok=True)
    results_path = out_dir / "results.jsonl"
    counts = {"succeeded": 0, "failed": 0, "skipped": 0}
    seen: set[str] = set()
    seconds: list[float] = []
    with results_path.open("a", encoding="utf-8") as results:
        for k, (number, line) in enumerate(jobs):
            t0 = time.perf_counter()
            row: dict[str, Any]
            job_id = f"job-{number}"
            try:
                if len(line.encode("utf-8")) > MAX_LINE_BYTES:
                    raise invalid_request(f"line {number} is larger than {MAX_LINE_BYTES} bytes")
                job_id, req = _job(line, number, jobs_path.parent)
                if job_id in seen:
                    raise invalid_request(f"line {number}: id {job_id!r} is used twice")
                seen.add(job_id)
                target = out_dir / f"{job_id}.json"
                if target.exists():
                    row = {"id": job_id, "status": "skipped", "motion": str(target)}
                else:
                    motion = rearrange(req.scene, req.instruction, req.options, job_id=job_id)
                    _write_motion(motion.dump(), target)
                    row = {"id": job_id, "status": "succeeded", "motion": str(target)}
            except FavorError as e:
                row = {"id": job_id, "status": "failed", "problem": e.problem()}
            row["seconds"] = round(time.perf_counter() - t0, 3)
            if row["status"] == "succeeded":
                seconds.append(row["seconds"])
            counts[row["status"]] += 1
            results.write(json.dumps(row) + "\n")
            results.flush()
            progress(f"[{k + 1}/{len(jobs)}] {job_id} {row['status']} {row['seconds']:.1f} s")
    ordered = sorted(seconds)
    return {
        "jobs": len(jobs),
        **counts,
        "seconds": {
            "first": seconds[0] if seconds else None,
            "p50": ordered[len(ordered) // 2] if ordered else None,
            "total": round(sum(seconds), 3),
        },
        "results": str(results_path),
    }
