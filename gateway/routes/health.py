"""Operations: ``GET /healthz`` (the process answers), ``/readyz`` (and reaches Redis) and
``/metrics`` (Prometheus text: requests, latency, stream lag, stage latency)."""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse, PlainTextResponse
from redis.exceptions import RedisError

from favor.errors import FavorError
from favor.queue.connection import explain
from gateway.deps import MetricsDep, StoreDep, problem_responses

router = APIRouter()


@router.get("/healthz")
async def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/readyz", responses=problem_responses(503))
async def readyz(store: StoreDep) -> Response:
    try:
        await store.ping()
    except (RedisError, OSError) as e:
        problem = explain(e)  # a TLS or login failure says which setting to fix
        raise FavorError("not-ready", f"Redis is not reachable: {problem.detail if problem else e}", 503) from e
    return JSONResponse({"status": "ready"})


@router.get("/metrics", response_class=PlainTextResponse)
async def prometheus(store: StoreDep, metrics: MetricsDep) -> Response:
    try:
        text = await metrics.render(store)
    except (RedisError, OSError) as e:
        raise FavorError("not-ready", f"Redis is not reachable: {e}", 503) from e
    return Response(text, media_type="text/plain; version=0.0.4; charset=utf-8")
