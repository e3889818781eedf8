"""JSON Schema files generated from the contract models (docs/schemas/)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from favor.schemas.api import JobAccepted, JobStatus, Problem, RearrangeRequest
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

SCHEMA_FILES: dict[str, tuple[type[BaseModel], str]] = {
    "favor.scene.v1.json": (Scene, "favor.scene/v1 — the scene contract (docs/contracts.md#scene)"),
    "favor.motion.v1.json": (Motion, "favor.motion/v1 — the motion contract (docs/contracts.md#motion)"),
    "rearrange-request.json": (RearrangeRequest, "POST /rearrange body (docs/contracts.md#http-api)"),
    "job-accepted.json": (JobAccepted, "202 answer of POST /rearrange"),
    "job-status.json": (JobStatus, "GET /jobs/{id}"),
    "problem.json": (Problem, "RFC 9457 problem details"),
}


def schema_documents() -> dict[str, dict[str, Any]]:
    docs: dict[str, dict[str, Any]] = {}
    for filename, (model, title) in SCHEMA_FILES.items():
        doc = model.model_json_schema(by_alias=True, mode="validation")
        doc = {"$schema": "https://json-schema.org/draft/2020-12/schema", "$id": filename, "description": title} | doc
        docs[filename] = doc
    return docs


def render(doc: dict[str, Any]) -> str:
    return json.dumps(doc, indent=2, sort_keys=True) + "\n"


def write_schemas(out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for filename, doc in schema_documents().items():
        path = out_dir / filename
        path.write_text(render(doc), encoding="utf-8")
        written.append(path)
    return written


def stale_schemas(out_dir: Path) -> list[str]:
    """Files under ``out_dir`` that differ from what the models generate now."""
    stale = []
    for filename, doc in schema_documents().items():
        path = out_dir / filename
        if not path.exists() or path.read_text(encoding="utf-8") != render(doc):
            stale.append(filename)
    return stale
