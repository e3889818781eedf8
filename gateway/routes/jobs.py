"""The job resource (docs/contracts.md#http-api): ``POST /rearrange`` creates a job;
``GET /jobs/{id}`` (its status), ``/jobs/{id}/events`` (Server-Sent Events), ``/jobs/{id}/motion``
and ``/jobs/{id}/outputs/{stage}`` follow it.  No science runs here: validate, store, route.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator

from fastapi import APIRouter, Request, Response
from fastapi.responses import StreamingResponse
from pydantic_core import to_json
from redis.exceptions import RedisError

from favor.errors import FavorError, invalid_request
from favor.queue.store import motion_slice
from favor.schemas.api import JobAccepted, JobStatus
from favor.schemas.validate import parse_json, request_from_obj
from gateway import exports as motion_exports
from gateway import problems
from gateway.deps import (
    EVENT_ID,
    JOB_ID,
    Caller,
    StoreDep,
    app_parts,
    applied_wait,
    documented,
    idempotency_key,
    job_not_found,
    prefer_wait,
    problem_responses,
    read_body,
    who,
)
from gateway.exports import Exports
from gateway.security import RateLimiter
from gateway.settings import GatewaySettings
from gateway.store import TERMINAL, AsyncJobStore, is_terminal

router = APIRouter()


@router.post(
    "/rearrange",
    status_code=202,
    response_model=JobAccepted,
    responses=problem_responses(400, 401, 413, 415, 422, 429),
    openapi_extra=documented(
        "Idempotency-Key",
        requestBody={
            "required": True,
            "content": {"application/json": {"schema": {"$ref": "#/components/schemas/RearrangeRequest"}}},
        },
    ),
)
async def rearrange(request: Request) -> Response:
    """Accept a rearrangement job; the motion is fetched from ``motion_url`` when it succeeds."""
    parts = app_parts(request)
    settings, store, limiter, metrics = parts.settings, parts.store, parts.limiter, parts.metrics
    caller_id = who(request)
    try:
        key = idempotency_key(request.headers.get("idempotency-key"))
        ctype = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
        if ctype != "application/json" and not ctype.endswith("+json"):
            raise FavorError("unsupported-media-type", f"the body must be application/json, not {ctype!r}", 415)
        body = parse_json(await read_body(request, settings.max_body_bytes), what="request")
        try:
            req = request_from_obj(body)
        except ImportError as e:
            raise invalid_request(f"this build cannot check this scene's shapes ({e.name or e} is missing)") from e
    except FavorError:
        await limiter.check(caller_id)  # a refused request counts too (429 first when over the limit)
        raise
    canonical = req.model_dump(mode="json", by_alias=True)
    idem = store.keys.idempotency(caller_id, key) if key else None
    # the request is counted against the caller's limit by the same script that creates the job
    result = await store.create(canonical, settings.stages, idem, limiter.args(caller_id))
    if result.outcome == "conflict":
        raise FavorError(
            "idempotency-key-reused",
            "this Idempotency-Key was already used with a different request body",
            422,
            extra={"job_id": result.job_id},
        )
    headers = {"Location": f"/jobs/{result.job_id}"}
    if result.outcome == "existing":
        headers["Idempotent-Replayed"] = "true"
    else:
        metrics.jobs.inc()
    # the JobAccepted body, written directly: FastAPI would validate and encode it once more
    accepted = {
        "job_id": result.job_id,
        "status_url": f"/jobs/{result.job_id}",
        "motion_url": f"/jobs/{result.job_id}/motion",
    }
    return Response(to_json(accepted), status_code=202, headers=headers, media_type="application/json")


async def _well_formed(job_id: str, caller_id: str, limiter: RateLimiter) -> None:
    """404 for an id that cannot be a job's, counted like any request."""
    if not JOB_ID.match(job_id):
        await limiter.check(caller_id)
        raise job_not_found(job_id)


@router.get(
    "/jobs/{job_id}",
    response_model=JobStatus,
    responses=problem_responses(401, 404, 429),
    openapi_extra=documented(),
)
async def job_status(request: Request, job_id: str) -> Response:
    parts = app_parts(request)
    store, limiter = parts.store, parts.limiter
    caller_id = who(request)
    await _well_formed(job_id, caller_id, limiter)
    st = await store.status(job_id, limiter.args(caller_id))
    if st is None:
        raise job_not_found(job_id)
    # built from the record just read: encoded as it is, not validated again by FastAPI
    return Response(st.model_dump_json(), media_type="application/json")


@router.get(
    "/jobs/{job_id}/events",
    responses={
        200: {"content": {"text/event-stream": {}}, "description": "status events"},
        **problem_responses(401, 404, 429),
    },
    openapi_extra=documented("Last-Event-ID"),
)
async def job_events(request: Request, job_id: str) -> StreamingResponse:
    """Server-Sent Events: one ``status`` event (a JobStatus) per change, ending with the job."""
    parts = app_parts(request)
    settings, store, limiter = parts.settings, parts.store, parts.limiter
    caller_id = who(request)
    last_event_id = request.headers.get("last-event-id")
    await _well_formed(job_id, caller_id, limiter)
    start = last_event_id.strip() if last_event_id and EVENT_ID.match(last_event_id.strip()) else "0-0"
    # what is stored already, read before answering, with the rate count and (only when there
    # is nothing to replay) a look at the record, in one round trip
    exists, first = await store.first_events(job_id, start, limiter.args(caller_id))
    if not exists:
        raise job_not_found(job_id)
    return StreamingResponse(
        _sse(store, job_id, start, first, settings),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


@router.get(
    "/jobs/{job_id}/motion",
    responses={200: {"description": "a favor.motion/v1 document"}, **problem_responses(401, 404, 409, 422, 429)},
    openapi_extra=documented("Prefer"),
)
async def job_motion(request: Request, job_id: str) -> Response:
    """The motion when the job succeeded; 409 while it runs; the job's problem when it failed.

    ``Prefer: wait=N`` (RFC 7240) holds the request until the job ends, at most N seconds
    (capped by ``FAVOR_GATEWAY_MAX_WAIT_S``), then answers the same way: a client that only
    wants the motion needs no event stream.
    """
    p = app_parts(request)
    return await motion_answer(request, job_id, p.settings, p.store, p.limiter, p.exports)


async def motion_answer(
    request: Request,
    job_id: str,
    settings: GatewaySettings,
    store: AsyncJobStore,
    limiter: RateLimiter,
    exports: Exports,
) -> Response:
    """The answer of ``GET /jobs/{id}/motion`` (also what the ``/motion.{fmt}`` routes convert):
    the motion JSON (or, when ``Accept`` prefers it, the GLB), the job's stored problem when it
    failed (a response, not raised), or a raised problem (409, 404, 410)."""
    caller_id = who(request)
    await _well_formed(job_id, caller_id, limiter)
    wait = prefer_wait(request.headers.get("prefer"), settings.max_wait_s)
    if wait > 0:
        # counted once, by the result read ahead of the wait (one round trip in all)
        st, blob, span = await store.wait_result(job_id, wait, settings.sse_keepalive_s, limiter.args(caller_id))
    else:
        st, blob, span = await store.result(job_id, limiter.args(caller_id))
    applied = applied_wait(wait)
    if st is None:
        raise job_not_found(job_id)
    if st.status == "failed" and st.error:
        return problems.raw_problem_response(st.error, headers=applied)
    if st.status != "succeeded":
        raise problems.job_not_finished(f"job {job_id}", st.status, st.stage, applied)
    if blob is None:
        raise FavorError("job-expired", f"the motion of job {job_id} is no longer stored", 410)
    last = list(st.stages)[-1]
    motion = motion_slice(blob, span)
    if motion is None:
        motion = await _motion_document(blob)  # an output stored without a span (older workers)
    if motion is None:
        raise FavorError(
            "motion-not-produced",
            f"job {job_id} ran {', '.join(st.stages)}, which ends before a motion is made; "
            f"its result is at /jobs/{job_id}/outputs/{last}",
            404,
            "No motion",
            extra={"stages": list(st.stages)},
        )
    if motion_exports.wants_glb(request):
        return await motion_exports.negotiated_glb(request, exports, job_id, motion, applied)
    return Response(motion, media_type="application/json", headers=applied)


@router.get(
    "/jobs/{job_id}/outputs/{stage}",
    responses={200: {"description": "the stage's output (JSON)"}, **problem_responses(401, 404, 409, 429)},
)
async def job_output(job_id: str, stage: str, _: Caller, store: StoreDep) -> Response:
    """One stage's stored output (e.g. ``grounding``), once that stage has succeeded."""
    st = await store.status(job_id) if JOB_ID.match(job_id) else None
    if st is None:
        raise job_not_found(job_id)
    if stage not in st.stages:
        raise FavorError(
            "stage-not-found", f"job {job_id} has no stage {stage[:64]!r}; its stages: {', '.join(st.stages)}", 404
        )
    if st.stages[stage].status != "succeeded":
        raise FavorError(
            "stage-not-finished",
            f"the {stage} stage of job {job_id} is {st.stages[stage].status}",
            409,
            extra={"stage_status": st.stages[stage].status},
        )
    blob = await store.output_bytes(job_id, stage)
    if blob is None:
        raise FavorError("job-expired", f"the {stage} output of job {job_id} is no longer stored", 410)
    return Response(blob, media_type="application/json")


_MOTION_PREFIX = b'{"schema":"favor.motion/v1"'


async def _motion_document(blob: bytes) -> bytes | None:
    """The favor.motion/v1 document in a stage output: the output itself, or its ``motion``
    member (the library's stages answer ``{"motion": ...}``); ``None`` when it holds none."""
    if blob.startswith(_MOTION_PREFIX):
        return blob

    def extract() -> bytes | None:
        obj = json.loads(blob)
        if isinstance(obj, dict) and obj.get("schema") == "favor.motion/v1":
            return blob
        motion = obj.get("motion") if isinstance(obj, dict) else None
        if isinstance(motion, dict) and motion.get("schema") == "favor.motion/v1":
            return json.dumps(motion, separators=(",", ":"), ensure_ascii=False).encode()
        return None

    # a motion is megabytes of JSON: parse it off the event loop
    return await asyncio.to_thread(extract)


async def _sse(
    store: AsyncJobStore, job_id: str, after: str, first: list[tuple[str, str]], settings: GatewaySettings
) -> AsyncIterator[str]:
    """``first`` (the stored events after ``after``), then each new event as it is written.

    One blocking XREAD per wake-up: the events themselves say when the job ended, so the job
    record is read only after an empty read (nothing to replay, or a keepalive period without
    events: the job may have ended or expired, or ``after`` may lie past its last event).
    Events that arrive together go out as one chunk; the first chunk carries ``retry`` too.
    """
    deadline = time.monotonic() + settings.sse_max_s
    keepalive_ms = int(settings.sse_keepalive_s * 1000)
    lead = "retry: 2000\n\n"
    events = first
    while True:
        if events:
            chunk = [lead]
            for event_id, data in events:
                after = event_id
                chunk.append(f"id: {event_id}\nevent: status\ndata: {data}\n\n")
                if is_terminal(data):
                    yield "".join(chunk)
                    return
            yield "".join(chunk)
        elif lead:
            yield lead
        lead = ""
        if time.monotonic() >= deadline:
            return
        try:
            if not events:
                st = await store.status(job_id)
                if st is None or st.status in TERMINAL:
                    # its last events may have landed between the empty read and this look
                    events = await store.read_events(job_id, after, None)
                    if not events:
                        return
                    continue
            events = await store.read_events(job_id, after, keepalive_ms)
        except RedisError:
            # the client reconnects after `retry` with Last-Event-ID and resumes where it was
            return
        if not events:
            yield ": keepalive\n\n"
