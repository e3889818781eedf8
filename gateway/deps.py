"""What the route modules share: the app's state as FastAPI dependencies, the caller's identity
and rate count, and the request helpers and OpenAPI fragments more than one resource uses.

:func:`gateway.app.create_app` puts the settings, the job store, the rate limiter, the metrics
and the export cache on ``app.state``; a route takes them as parameters (``store: StoreDep``).
The accessors are ``async`` so FastAPI calls them on the event loop, not in its thread pool.
The job routes (the per-job hot path: ``POST /rearrange``, ``GET /jobs/{id}``, ``/events``,
``/motion``) take only the request and read the same objects with :func:`app_parts`: FastAPI
solves every dependency again on each request, which for their four or five cost ~0.3 ms of CPU
per request (measured: a quarter of the gateway's CPU per job; docs/services.md).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import Depends, Request, Security
from fastapi.security import APIKeyHeader

from favor.errors import FavorError
from gateway import problems
from gateway.exports import Exports, ViewerPage
from gateway.metrics import GatewayMetrics
from gateway.security import API_KEY_HEADER, RateLimiter, client_id
from gateway.settings import GatewaySettings
from gateway.store import AsyncJobStore

JOB_ID = re.compile(r"^[0-9a-f]{32}$")
EVENT_ID = re.compile(r"^\d{1,20}-\d{1,20}$")
PROBLEM_CONTENT = {problems.PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}}


async def _settings(request: Request) -> GatewaySettings:
    settings: GatewaySettings = request.app.state.settings
    return settings


async def _store(request: Request) -> AsyncJobStore:
    store: AsyncJobStore = request.app.state.store
    return store


async def _limiter(request: Request) -> RateLimiter:
    limiter: RateLimiter = request.app.state.limiter
    return limiter


async def _metrics(request: Request) -> GatewayMetrics:
    metrics: GatewayMetrics = request.app.state.metrics
    return metrics


async def _exports(request: Request) -> Exports:
    exports: Exports = request.app.state.exports
    return exports


async def _viewer(request: Request) -> ViewerPage:
    page: ViewerPage = request.app.state.viewer
    return page


@dataclass(frozen=True)
class AppParts:
    """The objects of ``app.state`` the job routes use, in one attribute (``app.state.parts``)."""

    settings: GatewaySettings
    store: AsyncJobStore
    limiter: RateLimiter
    metrics: GatewayMetrics
    exports: Exports


def app_parts(request: Request) -> AppParts:
    """The app's :class:`AppParts` (what the Dep accessors give, without a dependency to solve)."""
    parts: AppParts = request.app.state.parts
    return parts


SettingsDep = Annotated[GatewaySettings, Depends(_settings)]
StoreDep = Annotated[AsyncJobStore, Depends(_store)]
LimiterDep = Annotated[RateLimiter, Depends(_limiter)]
MetricsDep = Annotated[GatewayMetrics, Depends(_metrics)]
ExportsDep = Annotated[Exports, Depends(_exports)]
ViewerDep = Annotated[ViewerPage, Depends(_viewer)]

API_KEY_SCHEME = APIKeyHeader(name=API_KEY_HEADER, auto_error=False, description="required when keys are set")


async def identify(request: Request, _key: Annotated[str | None, Security(API_KEY_SCHEME)] = None) -> str:
    """The authenticated caller's id (the API key's digest or the client address), refused at once
    when it is already known to be over its rate limit; the route counts the request itself."""
    return who(request)


async def caller(request: Request, who: Annotated[str, Depends(identify)]) -> str:
    """:func:`identify`, and the request counted against the rate limit in its own round trip (for
    the routes whose Redis work does not count it)."""
    await request.app.state.limiter.check(who)
    return who


Caller = Annotated[str, Depends(caller)]


def who(request: Request) -> str:
    """:func:`identify`, called from a job route's body: the job routes take the request and read
    their headers themselves (each counts the request in its own Redis script, so the order of
    the checks is the route's); :func:`documented` puts the headers and the key requirement into
    the OpenAPI document."""
    caller_id = client_id(request, request.app.state.settings)
    request.app.state.limiter.refuse_known(caller_id)
    return caller_id


def problem_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The OpenAPI ``responses`` entries of a route's problem answers."""
    return {c: {"description": "a problem (RFC 9457)", "content": PROBLEM_CONTENT} for c in codes}


def documented(*headers: str, **extra: Any) -> dict[str, Any]:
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


def job_not_found(job_id: str) -> FavorError:
    return FavorError("job-not-found", f"no job {job_id!r} (unknown, or expired)", 404, "Job not found")


def idempotency_key(raw: str | None) -> str | None:
    """The draft's Idempotency-Key is a structured-field string; a bare token is accepted too."""
    if raw is None:
        return None
    key = raw.strip()
    if len(key) >= 2 and key[0] == key[-1] == '"':
        key = key[1:-1]
    if not 1 <= len(key) <= 255 or not all(33 <= ord(c) <= 126 for c in key):
        raise FavorError("invalid-idempotency-key", "Idempotency-Key must be 1 to 255 visible ASCII characters", 400)
    return key


async def read_body(request: Request, limit: int) -> bytes:
    """The request body, refused (413) as soon as it passes ``limit`` bytes, declared or read."""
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


_PREFER_WAIT = re.compile(r'^\s*wait\s*=\s*"?(\d{1,9})"?\s*$', re.IGNORECASE)


def prefer_wait(header: str | None, limit_s: float) -> float:
    """Seconds of an RFC 7240 ``Prefer: wait=N`` (capped at ``limit_s``); 0 without one."""
    if not header:
        return 0.0
    for pref in header.split(","):
        m = _PREFER_WAIT.match(pref.split(";", 1)[0])
        if m:
            return min(float(m.group(1)), limit_s)
    return 0.0


def applied_wait(wait: float) -> dict[str, str]:
    """The ``Preference-Applied`` header of a wait that was honoured (none for 0)."""
    return {"Preference-Applied": f"wait={wait:g}"} if wait > 0 else {}
