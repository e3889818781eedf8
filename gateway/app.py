"""The HTTP API of DESIGN §4: validate, store, route.  No science runs here.

``create_app`` builds the app from settings; ``python -m gateway`` serves it with uvicorn.
"""

from __future__ import annotations

import asyncio
import json
import re
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated, Any

from fastapi import Depends, FastAPI, Request, Response, Security
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse, PlainTextResponse, StreamingResponse
from fastapi.security import APIKeyHeader
from pydantic_core import to_json
from redis.exceptions import RedisError

import favor
from favor.errors import FavorError, invalid_request
from favor.queue import QueueConfig
from favor.queue.connection import RedisSettings, async_client, explain
from favor.queue.store import motion_slice
from favor.schemas.api import JobAccepted, JobStatus, Problem, RearrangeRequest
from favor.schemas.validate import parse_json, request_from_obj
from gateway import exports, problems
from gateway.metrics import GatewayMetrics
from gateway.problems import HeaderedProblem
from gateway.security import API_KEY_HEADER, RateLimiter, client_id
from gateway.settings import GatewaySettings
from gateway.store import PAYLOAD_TIMEOUT_S, TERMINAL, AsyncJobStore, OverRateLimit, is_terminal

JOB_ID = re.compile(r"^[0-9a-f]{32}$")
EVENT_ID = re.compile(r"^\d{1,20}-\d{1,20}$")
_PROBLEM_CONTENT = {problems.PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}}


def _problem_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    return {c: {"description": "a problem (RFC 9457)", "content": _PROBLEM_CONTENT} for c in codes}


def _job_not_found(job_id: str) -> FavorError:
    return FavorError("job-not-found", f"no job {job_id!r} (unknown, or expired)", 404, "Job not found")


def _idempotency_key(raw: str | None) -> str | None:
    """The draft's Idempotency-Key is a structured-field string; a bare token is accepted too."""
    if raw is None:
        return None
    key = raw.strip()
    if len(key) >= 2 and key[0] == key[-1] == '"':
        key = key[1:-1]
    if not 1 <= len(key) <= 255 or not all(33 <= ord(c) <= 126 for c in key):
        raise FavorError("invalid-idempotency-key", "Idempotency-Key must be 1 to 255 visible ASCII characters", 400)
    return key


async def _read_body(request: Request, limit: int) -> bytes:
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise FavorError("payload-too-large", f"the body is {declared} bytes; the limit is {limit} bytes", 413)
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise FavorError("payload-too-large", f"the body is over the limit of {limit} bytes", 413)
        chunks.append(chunk)
    return b"".join(chunks)


API_KEY_SCHEME = APIKeyHeader(name=API_KEY_HEADER, auto_error=False, description="required when keys are set")


async def identify(request: Request, _key: Annotated[str | None, Security(API_KEY_SCHEME)] = None) -> str:
    """The authenticated caller's id (the API key's digest or the client address), refused at once
    when it is already known to be over its rate limit; the route counts the request itself."""
    return _who(request)


async def caller(request: Request, who: Annotated[str, Depends(identify)]) -> str:
    """:func:`identify`, and the request counted against the rate limit in its own round trip (for
    the routes whose Redis work does not count it)."""
    await request.app.state.limiter.check(who)
    return who


Caller = Annotated[str, Depends(caller)]


def _who(request: Request) -> str:
    """:func:`identify`, called from a job route's body: the job routes take the request and read
    their headers themselves (each counts the request in its own Redis script, so the order of
    the checks is the route's); :func:`_documented` puts the headers and the key requirement into
    the OpenAPI document."""
    who = client_id(request, request.app.state.settings)
    request.app.state.limiter.refuse_known(who)
    return who


def _documented(*headers: str, **extra: Any) -> dict[str, Any]:
    """``openapi_extra`` of a job route: its optional headers and the API key scheme."""
    params = [
        {
            "in": "header",
            "name": h,
            "required": False,
            "schema": {"anyOf": [{"type": "string"}, {"type": "null"}], "title": h},
        }
        for h in headers
    ]
    return {"parameters": params, "security": [{"APIKeyHeader": []}], **extra}


_PREFER_WAIT = re.compile(r'^\s*wait\s*=\s*"?(\d{1,9})"?\s*$', re.IGNORECASE)


def _prefer_wait(header: str | None, limit_s: float) -> float:
    """Seconds of an RFC 7240 ``Prefer: wait=N`` (capped at ``limit_s``); 0 without one."""
    if not header:
        return 0.0
    for pref in header.split(","):
        m = _PREFER_WAIT.match(pref.split(";", 1)[0])
        if m:
            return min(float(m.group(1)), limit_s)
    return 0.0


def create_app(
    settings: GatewaySettings | None = None, queue: QueueConfig | None = None, redis: RedisSettings | None = None
) -> FastAPI:
    settings = settings or GatewaySettings()
    queue = queue or QueueConfig()
    redis = redis or RedisSettings()
    # two redis-py pools: short commands with a short timeout; the waits (SSE, Prefer: wait) and
    # capture uploads on connections whose timeout outlasts them (gateway/store.py)
    client = async_client(
        settings.redis_url, redis, health_check_interval=30, socket_timeout=5, socket_connect_timeout=5
    )
    blocking = async_client(
        settings.redis_url,
        redis,
        health_check_interval=30,
        socket_timeout=max(settings.sse_keepalive_s + 5, PAYLOAD_TIMEOUT_S),
        socket_connect_timeout=5,
    )
    store = AsyncJobStore(client, queue, blocking)
    metrics = GatewayMetrics(settings.stages)
    limiter = RateLimiter(store, settings)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        yield
        await store.close()

    app = FastAPI(
        title="FAVORITE as a service",
        version=favor.__version__,
        summary="Instruction-guided full-body object rearrangement motion (DESIGN §4)",
        lifespan=lifespan,
    )
    app.state.settings, app.state.store, app.state.metrics = settings, store, metrics
    app.state.limiter = limiter
    problems.install(app)

    @app.exception_handler(OverRateLimit)
    async def _limited(request: Request, exc: OverRateLimit) -> Response:
        err = limiter.refused(exc.rate)
        return problems.problem_response(err, request, err.headers)

    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST", "OPTIONS"],
            allow_headers=["Content-Type", "Idempotency-Key", "Last-Event-ID", API_KEY_HEADER, "Authorization"],
            expose_headers=["Location", "Idempotent-Replayed", "Retry-After"],
        )

    app.add_middleware(_Observe, metrics=metrics)

    @app.post(
        "/rearrange",
        status_code=202,
        response_model=JobAccepted,
        responses=_problem_responses(400, 401, 413, 415, 422, 429),
        openapi_extra=_documented(
            "Idempotency-Key",
            requestBody={
                "required": True,
                "content": {"application/json": {"schema": {"$ref": "#/components/schemas/RearrangeRequest"}}},
            },
        ),
    )
    async def rearrange(request: Request) -> Response:
        """Accept a rearrangement job; the motion is fetched from ``motion_url`` when it succeeds."""
        who = _who(request)
        try:
            key = _idempotency_key(request.headers.get("idempotency-key"))
            ctype = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
            if ctype != "application/json" and not ctype.endswith("+json"):
                raise FavorError("unsupported-media-type", f"the body must be application/json, not {ctype!r}", 415)
            body = parse_json(await _read_body(request, settings.max_body_bytes), what="request")
            try:
                req = request_from_obj(body)
            except ImportError as e:
                raise invalid_request(f"this build cannot check this scene's shapes ({e.name or e} is missing)") from e
        except FavorError:
            await limiter.check(who)  # a refused request counts too (429 first when over the limit)
            raise
        canonical = req.model_dump(mode="json", by_alias=True)
        idem = store.keys.idempotency(who, key) if key else None
        # the request is counted against the caller's limit by the same script that creates the job
        result = await store.create(canonical, settings.stages, idem, limiter.args(who))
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

    async def _status(job_id: str) -> JobStatus:
        st = await store.status(job_id) if JOB_ID.match(job_id) else None
        if st is None:
            raise _job_not_found(job_id)
        return st

    async def _well_formed(job_id: str, who: str) -> None:
        """404 for an id that cannot be a job's, counted like any request."""
        if not JOB_ID.match(job_id):
            await limiter.check(who)
            raise _job_not_found(job_id)

    @app.get(
        "/jobs/{job_id}",
        response_model=JobStatus,
        responses=_problem_responses(401, 404, 429),
        openapi_extra=_documented(),
    )
    async def job_status(request: Request, job_id: str) -> Response:
        who = _who(request)
        await _well_formed(job_id, who)
        st = await store.status(job_id, limiter.args(who))
        if st is None:
            raise _job_not_found(job_id)
        # built from the record just read: encoded as it is, not validated again by FastAPI
        return Response(st.model_dump_json(), media_type="application/json")

    @app.get(
        "/jobs/{job_id}/events",
        responses={
            200: {"content": {"text/event-stream": {}}, "description": "status events"},
            **_problem_responses(401, 404, 429),
        },
        openapi_extra=_documented("Last-Event-ID"),
    )
    async def job_events(request: Request, job_id: str) -> StreamingResponse:
        """Server-Sent Events: one ``status`` event (a JobStatus) per change, ending with the job."""
        who = _who(request)
        last_event_id = request.headers.get("last-event-id")
        await _well_formed(job_id, who)
        start = last_event_id.strip() if last_event_id and EVENT_ID.match(last_event_id.strip()) else "0-0"
        # what is stored already, read before answering, with the rate count and (only when there
        # is nothing to replay) a look at the record, in one round trip
        exists, first = await store.first_events(job_id, start, limiter.args(who))
        if not exists:
            raise _job_not_found(job_id)
        return StreamingResponse(
            _sse(store, job_id, start, first, settings),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    @app.get(
        "/jobs/{job_id}/motion",
        responses={200: {"description": "a favor.motion/v1 document"}, **_problem_responses(401, 404, 409, 422, 429)},
        openapi_extra=_documented("Prefer"),
    )
    async def job_motion(request: Request, job_id: str) -> Response:
        """The motion when the job succeeded; 409 while it runs; the job's problem when it failed.

        ``Prefer: wait=N`` (RFC 7240) holds the request until the job ends, at most N seconds
        (capped by ``FAVOR_GATEWAY_MAX_WAIT_S``), then answers the same way: a client that only
        wants the motion needs no event stream.
        """
        who = _who(request)
        await _well_formed(job_id, who)
        wait = _prefer_wait(request.headers.get("prefer"), settings.max_wait_s)
        if wait > 0:
            # counted once, by the result read ahead of the wait (one round trip in all)
            st, blob, span = await store.wait_result(job_id, wait, settings.sse_keepalive_s, limiter.args(who))
        else:
            st, blob, span = await store.result(job_id, limiter.args(who))
        applied = {"Preference-Applied": f"wait={wait:g}"} if wait > 0 else None
        if st is None:
            raise _job_not_found(job_id)
        if st.status == "failed" and st.error:
            return problems.raw_problem_response(st.error, headers=applied)
        if st.status != "succeeded":
            raise HeaderedProblem(
                "job-not-finished",
                f"job {job_id} is {st.status} (stage {st.stage}); retry when it has succeeded",
                409,
                "Job not finished",
                extra={"job_status": st.status, "stage": st.stage},
                headers=applied or {},
            )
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
        if exports.wants_glb(request):
            return await exports.negotiated_glb(request, job_id, motion, applied)
        return Response(motion, media_type="application/json", headers=applied)

    @app.get(
        "/jobs/{job_id}/outputs/{stage}",
        responses={200: {"description": "the stage's output (JSON)"}, **_problem_responses(401, 404, 409, 429)},
    )
    async def job_output(job_id: str, stage: str, _: Caller) -> Response:
        """One stage's stored output (e.g. ``grounding``), once that stage has succeeded."""
        st = await _status(job_id)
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

    exports.install(app, job_motion)  # /motion.glb, .npz, .bvh, /exports/glb, /viewer (gateway/exports.py)

    @app.get("/healthz")
    async def healthz() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/readyz", responses=_problem_responses(503))
    async def readyz() -> Response:
        try:
            await client.ping()
        except (RedisError, OSError) as e:
            problem = explain(e)  # a TLS or login failure says which setting to fix
            raise FavorError("not-ready", f"Redis is not reachable: {problem.detail if problem else e}", 503) from e
        return JSONResponse({"status": "ready"})

    @app.get("/metrics", response_class=PlainTextResponse)
    async def prometheus() -> Response:
        try:
            text = await metrics.render(store)
        except (RedisError, OSError) as e:
            raise FavorError("not-ready", f"Redis is not reachable: {e}", 503) from e
        return Response(text, media_type="text/plain; version=0.0.4; charset=utf-8")

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            spec = get_openapi(title=app.title, version=app.version, summary=app.summary, routes=app.routes)
            schema = RearrangeRequest.model_json_schema(ref_template="#/components/schemas/{model}", by_alias=True)
            comps = spec.setdefault("components", {}).setdefault("schemas", {})
            comps.update(schema.pop("$defs", {}))
            comps["RearrangeRequest"] = schema
            comps["Problem"] = Problem.model_json_schema(ref_template="#/components/schemas/{model}")
            # every validation failure is answered as a problem, not FastAPI's default body
            for comp in ("HTTPValidationError", "ValidationError"):
                comps.pop(comp, None)
            for ops in spec["paths"].values():
                for op in ops.values():
                    if "422" in op.get("responses", {}):
                        op["responses"]["422"] = {"description": "a problem (RFC 9457)", "content": _PROBLEM_CONTENT}
            app.openapi_schema = spec
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    from gateway import captures  # the capture routes (their own module; it imports this one)

    captures.install(app)
    return app


class _Observe:
    """Request count and latency per route (a plain ASGI middleware: Starlette's
    ``BaseHTTPMiddleware`` costs a task and a memory stream per request, and per streamed chunk)."""

    def __init__(self, app: Any, metrics: GatewayMetrics) -> None:
        self.app, self.metrics = app, metrics

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500

        async def observe_send(message: Any) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, observe_send)
        finally:
            route = scope.get("route")
            self.metrics.observe(
                scope["method"], getattr(route, "path", "unmatched"), status, time.perf_counter() - started
            )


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
