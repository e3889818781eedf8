"""The gateway's OpenAPI document: FastAPI's, with the request, problem and ingest-option
schemas the routes name by ``$ref`` (the routes read their bodies themselves), and every 422
answered as a problem rather than FastAPI's validation error body."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from favor.schemas.api import Problem, RearrangeRequest
from favor.schemas.ingest import IngestOptions
from gateway.deps import PROBLEM_CONTENT

_REF = "#/components/schemas/{model}"


def document(app: FastAPI) -> dict[str, Any]:
    """``app.openapi``: built once per app, then the same document."""
    if app.openapi_schema is None:
        spec = get_openapi(title=app.title, version=app.version, summary=app.summary, routes=app.routes)
        schema = RearrangeRequest.model_json_schema(ref_template=_REF, by_alias=True)
        comps = spec.setdefault("components", {}).setdefault("schemas", {})
        comps.update(schema.pop("$defs", {}))
        comps["RearrangeRequest"] = schema
        comps["Problem"] = Problem.model_json_schema(ref_template=_REF)
        # every validation failure is answered as a problem, not FastAPI's default body
        for comp in ("HTTPValidationError", "ValidationError"):
            comps.pop(comp, None)
        for ops in spec["paths"].values():
            for op in ops.values():
                if "422" in op.get("responses", {}):
                    op["responses"]["422"] = {"description": "a problem (RFC 9457)", "content": PROBLEM_CONTENT}
        # the capture upload's options part (POST /captures)
        options = IngestOptions.model_json_schema(ref_template=_REF, by_alias=True)
        for name, sub in options.pop("$defs", {}).items():
            comps.setdefault(name, sub)
        comps["IngestOptions"] = options
        app.openapi_schema = spec
    return app.openapi_schema
