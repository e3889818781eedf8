"""The capture resource (docs/contracts.md#capture-routes-issue-18): upload a capture, follow its
ingest, fetch the results.

- ``POST /captures`` (multipart: ``file`` + optional JSON ``options``, :mod:`gateway.multipart`)
  → 202 :class:`CaptureAccepted` with ``Location``; a job of the ``ingest`` pipeline
  (:data:`favor.pipeline.PIPELINES`), its file stored beside the request as the job's payload
  (same TTL as the job).  ``Idempotency-Key`` as on ``/rearrange`` (keys scoped per caller and
  route: the same key on ``/rearrange`` is another key).
- ``GET /captures/{id}``: :class:`CaptureStatus`, the ``favor.ingest-report/v1`` once done, the
  job's problem (``error``) when it failed.
- ``GET /captures/{id}/sequence.npz``: the dataset sequence (docs/contracts.md#dataset-sequence),
  ``application/octet-stream``.
- ``GET /captures/{id}/motion``: the favor.motion/v1 document (served by its byte span).
  Both: 409 ``job-not-finished`` while queued or running, the job's problem when it failed;
  ``Prefer: wait=N`` (RFC 7240) holds the request until the job ends, as on ``/jobs/{id}/motion``.

An id that is not a capture's (unknown, expired, or a ``rearrange`` job's) is 404
``capture-not-found``.  The job itself is also at ``/jobs/{id}`` (status, events).
"""

from __future__ import annotations

import asyncio
import base64
import binascii
from typing import Any

from fastapi import APIRouter, Request, Response
from pydantic_core import from_json, to_json

from favor.errors import FavorError
from favor.pipeline import PIPELINES
from favor.queue.store import motion_slice
from favor.schemas.api import JobStatus
from favor.schemas.captures import SEQUENCE_MEDIA_TYPE, CaptureAccepted, CaptureStatus
from gateway.deps import (
    JOB_ID,
    LimiterDep,
    MetricsDep,
    SettingsDep,
    StoreDep,
    applied_wait,
    documented,
    idempotency_key,
    prefer_wait,
    problem_responses,
    who,
)
from gateway.multipart import read_capture_upload
from gateway.problems import StoredProblem, job_not_finished
from gateway.security import RateLimiter
from gateway.settings import GatewaySettings
from gateway.store import TERMINAL, AsyncJobStore

PIPELINE = "ingest"
STAGES = tuple(PIPELINES[PIPELINE].stages)
"""The stages of a capture job (``/metrics`` reports their streams too)."""

router = APIRouter()


def _not_found(capture_id: str) -> FavorError:
    return FavorError(
        "capture-not-found", f"no capture {capture_id[:64]!r} (unknown, or expired)", 404, "Capture not found"
    )


def _urls(capture_id: str) -> dict[str, str]:
    base = f"/captures/{capture_id}"
    return {"status_url": base, "sequence_url": f"{base}/sequence.npz", "motion_url": f"{base}/motion"}


_UPLOAD_BODY = {
    "required": True,
    "content": {
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "required": ["file"],
                "properties": {
                    "file": {
                        "type": "string",
                        "format": "binary",
                        "description": "the capture: .c3d, an AMASS-style .npz or a favor.motion/v1 .json",
                    },
                    "options": {"$ref": "#/components/schemas/IngestOptions"},
                },
            },
            "encoding": {"options": {"contentType": "application/json"}},
        }
    },
}


async def _result(
    request: Request,
    capture_id: str,
    settings: GatewaySettings,
    store: AsyncJobStore,
    limiter: RateLimiter,
    may_wait: bool = False,
) -> tuple[JobStatus, bytes | None, str | None, dict[str, str]]:
    """The capture's job, its output and motion span, and the ``Preference-Applied`` header
    of an RFC 7240 ``Prefer: wait=N`` (honoured where ``may_wait``: held until the job ends,
    at most N seconds, capped by ``FAVOR_GATEWAY_MAX_WAIT_S``)."""
    caller_id = who(request)
    if not JOB_ID.match(capture_id):
        await limiter.check(caller_id)
        raise _not_found(capture_id)
    st, pipeline, blob, span = await store.pipeline_result(capture_id, limiter.args(caller_id))
    if st is None or pipeline != PIPELINE:
        raise _not_found(capture_id)
    wait = prefer_wait(request.headers.get("prefer"), settings.max_wait_s) if may_wait else 0.0
    if wait > 0 and st.status not in TERMINAL:
        waited, blob, span = await store.wait_result(capture_id, wait, settings.sse_keepalive_s)
        if waited is None:
            raise _not_found(capture_id)
        st = waited
    return st, blob, span, applied_wait(wait)


def _finished(st: JobStatus, blob: bytes | None, headers: dict[str, str]) -> bytes:
    """The stored output of a succeeded capture job; the job's problem or 409 otherwise."""
    if st.status == "failed" and st.error:
        raise StoredProblem(st.error, headers)
    if st.status != "succeeded":
        raise job_not_finished(f"capture {st.job_id}", st.status, st.stage, headers)
    if blob is None:
        raise FavorError("job-expired", f"the results of capture {st.job_id} are no longer stored", 410)
    return blob


@router.post(
    "/captures",
    status_code=202,
    response_model=CaptureAccepted,
    responses=problem_responses(400, 401, 413, 415, 422, 429),
    openapi_extra=documented("Idempotency-Key", requestBody=_UPLOAD_BODY),
)
async def post_capture(
    request: Request, settings: SettingsDep, store: StoreDep, limiter: LimiterDep, metrics: MetricsDep
) -> Response:
    """Upload a capture to ingest; follow it at ``status_url``, fetch ``sequence_url`` and
    ``motion_url`` when it has succeeded."""
    caller_id = who(request)
    try:
        key = idempotency_key(request.headers.get("idempotency-key"))
        upload = await read_capture_upload(request, settings.max_capture_bytes)
    except FavorError:
        await limiter.check(caller_id)  # a refused request counts too (429 first when over the limit)
        raise
    canonical = upload.request.model_dump(mode="json", by_alias=True)
    idem = store.keys.idempotency(f"{caller_id}:captures", key) if key else None
    result = await store.create(canonical, STAGES, idem, limiter.args(caller_id), PIPELINE, upload.data)
    if result.outcome == "conflict":
        raise FavorError(
            "idempotency-key-reused",
            "this Idempotency-Key was already used with a different capture or options",
            422,
            extra={"capture_id": result.job_id, "job_id": result.job_id},
        )
    headers = {"Location": f"/captures/{result.job_id}"}
    if result.outcome == "existing":
        headers["Idempotent-Replayed"] = "true"
    else:
        metrics.jobs.inc()
    urls = _urls(result.job_id)
    body = {"capture_id": result.job_id, "job_id": result.job_id, **urls, "report_url": urls["status_url"]}
    return Response(to_json(body), status_code=202, headers=headers, media_type="application/json")


@router.get(
    "/captures/{capture_id}",
    response_model=CaptureStatus,
    responses=problem_responses(401, 404, 429),
    openapi_extra=documented(),
)
async def get_capture(
    request: Request, capture_id: str, settings: SettingsDep, store: StoreDep, limiter: LimiterDep
) -> Response:
    """The capture job's status; with the ingest report once it succeeded, its problem once it failed."""
    st, blob, _, _ = await _result(request, capture_id, settings, store, limiter)
    doc: dict[str, Any] = {
        "capture_id": capture_id,
        "status": st.status,
        "job": st.model_dump(mode="json"),
        "error": st.error,
        "report": None,
        "sequence_url": None,
        "motion_url": None,
    }
    if st.status == "succeeded" and blob is not None:
        output = await asyncio.to_thread(from_json, blob)
        doc["report"] = output.get("report") if isinstance(output, dict) else None
        urls = _urls(capture_id)
        doc["sequence_url"], doc["motion_url"] = urls["sequence_url"], urls["motion_url"]
    return Response(to_json(doc), media_type="application/json")


@router.get(
    "/captures/{capture_id}/sequence.npz",
    responses={
        200: {
            "description": "the dataset sequence (docs/contracts.md#dataset-sequence)",
            "content": {SEQUENCE_MEDIA_TYPE: {}},
        },
        **problem_responses(401, 404, 409, 422, 429),
    },
    openapi_extra=documented("Prefer"),
)
async def get_capture_sequence(
    request: Request, capture_id: str, settings: SettingsDep, store: StoreDep, limiter: LimiterDep
) -> Response:
    """The fitted sequence as the dataset's ``.npz`` file; ``Prefer: wait=N`` waits for it."""
    st, blob, _, applied = await _result(request, capture_id, settings, store, limiter, may_wait=True)
    data, name = await asyncio.to_thread(_sequence, _finished(st, blob, applied), capture_id)
    return Response(
        data,
        media_type=SEQUENCE_MEDIA_TYPE,
        headers={"Content-Disposition": f'attachment; filename="{name}.npz"', **applied},
    )


@router.get(
    "/captures/{capture_id}/motion",
    responses={200: {"description": "a favor.motion/v1 document"}, **problem_responses(401, 404, 409, 422, 429)},
    openapi_extra=documented("Prefer"),
)
async def get_capture_motion(
    request: Request, capture_id: str, settings: SettingsDep, store: StoreDep, limiter: LimiterDep
) -> Response:
    """The fitted sequence as a favor.motion/v1 document; ``Prefer: wait=N`` waits for it."""
    st, blob, span, applied = await _result(request, capture_id, settings, store, limiter, may_wait=True)
    motion = motion_slice(_finished(st, blob, applied), span)
    if motion is None:
        raise FavorError(
            "motion-not-produced",
            f"capture {capture_id} has no motion document; its sequence is at /captures/{capture_id}/sequence.npz",
            404,
            "No motion",
        )
    return Response(motion, media_type="application/json", headers=applied)


def _sequence(blob: bytes, capture_id: str) -> tuple[bytes, str]:
    """The ``.npz`` bytes and the sequence's name from an ``ingest`` output (base64 inside JSON)."""
    output = from_json(blob)
    seq = output.get("sequence") if isinstance(output, dict) else None
    if not isinstance(seq, dict) or seq.get("encoding") != "base64" or not isinstance(seq.get("data"), str):
        raise FavorError("sequence-not-produced", f"capture {capture_id} stored no sequence", 404, "No sequence")
    try:
        data = base64.b64decode(seq["data"], validate=True)
    except (binascii.Error, ValueError) as e:
        raise FavorError("sequence-not-produced", f"capture {capture_id}'s stored sequence is corrupt", 500) from e
    report = output.get("report") or {}
    name = str(report.get("sequence") or capture_id)
    safe = "".join(c for c in name if c.isalnum() or c in "-_")[:64] or capture_id
    return data, safe
