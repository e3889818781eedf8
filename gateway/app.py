"""The HTTP API (docs/contracts.md#http-api): validate, store, route.  No science runs here.

``create_app`` builds the app from settings: the job store and its Redis clients, the rate
limiter, the metrics and the export cache on ``app.state``, the middleware, the problem
handlers, and the routers of :mod:`gateway.routes` (one module per resource);
``python -m gateway`` serves it with uvicorn.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from functools import partial

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

import favor
from favor.queue import QueueConfig
from favor.queue.connection import RedisSettings, async_client
from gateway import exports, openapi, problems
from gateway.deps import AppParts
from gateway.metrics import GatewayMetrics, ObserveRequests
from gateway.routes import captures, health, jobs
from gateway.routes import exports as export_routes
from gateway.security import API_KEY_HEADER, RateLimiter, over_rate_limit
from gateway.settings import GatewaySettings
from gateway.store import PAYLOAD_TIMEOUT_S, AsyncJobStore, OverRateLimit


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    yield
    await app.state.store.close()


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
    # /metrics reports the ingest and export streams' lag, pending entries and stage latency too
    others = (*captures.STAGES, *exports.EXPORT_STAGES)
    metrics = GatewayMetrics([*settings.stages, *(s for s in others if s not in settings.stages)])

    app = FastAPI(
        title="FAVORITE as a service",
        version=favor.__version__,
        summary="Instruction-guided full-body object rearrangement motion (docs/contracts.md#http-api)",
        lifespan=_lifespan,
    )
    app.state.settings, app.state.store, app.state.metrics = settings, store, metrics
    app.state.limiter = RateLimiter(store, settings)
    app.state.exports, app.state.viewer = exports.Exports(store, settings), exports.ViewerPage()
    state = app.state
    app.state.parts = AppParts(state.settings, state.store, state.limiter, state.metrics, state.exports)

    problems.install(app)
    app.exception_handler(OverRateLimit)(over_rate_limit)

    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST", "OPTIONS"],
            allow_headers=["Content-Type", "Idempotency-Key", "Last-Event-ID", API_KEY_HEADER, "Authorization"],
            expose_headers=["Location", "Idempotent-Replayed", "Retry-After"],
        )
    app.add_middleware(ObserveRequests, metrics=metrics)

    app.include_router(jobs.router)
    app.include_router(export_routes.router)
    app.mount("/viewer/static", exports.ViewerStatic(directory=exports.STATIC, check_dir=False), name="viewer-static")
    app.include_router(health.router)
    app.include_router(captures.router)
    app.openapi = partial(openapi.document, app)  # type: ignore[method-assign]
    return app
