"""What every stage worker shares: settings base, stage loading, metrics, signals, the run loop.

Each ``services/<stage>/app.py`` is a settings class with its own env prefix and one call to
:func:`main`.  The stage function comes from :func:`favor.pipeline.get_stage`; a worker for a stage
this build lacks refuses to start (exit code 78, EX_CONFIG) rather than run anything else.
"""

from __future__ import annotations

import importlib
import logging
import os
import signal
import socket
import sys
import time
from collections.abc import Callable
from typing import Annotated, Any

import redis
from prometheus_client import CollectorRegistry, Counter, Histogram
from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode

from favor import pipeline
from favor.errors import FavorError
from favor.queue import Keys, QueueConfig, StageWorker
from favor.queue.connection import RedisSettings, check, sync_client
from favor.queue.worker import Handler, Outcome
from services.capabilities import CAPABILITIES, STAGE_CAPABILITIES, missing_required, probe
from services.health import serve_health
from services.logs import setup_logging

EX_CONFIG = 78
"""Exit status of a worker that cannot run in this build; the local runner does not restart it."""

log = logging.getLogger("favor.worker")


def _default_redis_url() -> str:
    return os.environ.get("FAVOR_REDIS_URL", "redis://127.0.0.1:6379/0")


def _default_consumer() -> str:
    # stable across restarts of one replica: compose keeps the container's hostname (pid 1 inside),
    # the local runner sets FAVOR_REPLICA_NAME; a stable name lets a restart drain its own pending
    return os.environ.get("FAVOR_REPLICA_NAME") or f"{socket.gethostname()}-{os.getpid()}"


class WorkerSettings(BaseSettings):
    """Fields every worker has; subclasses set ``env_prefix`` (``FAVOR_KEYFRAME_`` ...)."""

    redis_url: str = Field(default_factory=_default_redis_url, description="falls back to FAVOR_REDIS_URL")
    consumer: str = Field(
        default_factory=_default_consumer,
        pattern=r"^[A-Za-z0-9_.:-]{1,128}$",
        description="this replica's consumer name; falls back to FAVOR_REPLICA_NAME, then host-pid",
    )
    health_host: str = Field("127.0.0.1", description="bind address of /healthz, /readyz, /metrics")
    health_port: int = Field(8080, ge=0, le=65535, description="0 picks a free port")
    log_level: str = Field("INFO", pattern=r"^(DEBUG|INFO|WARNING|ERROR)$")
    stage_modules: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="extra modules that register stage functions, imported after the built-in ones "
        "(their registration wins; tests plug fake stages in this way, never implicitly)",
    )

    require: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="optional capabilities that must be present (renderer, embeddings, detector, body_model): "
        "a missing one stops the worker at start (exit 78) instead of running without it",
    )

    @field_validator("stage_modules", "require", mode="before")
    @classmethod
    def _csv(cls, v: object) -> object:
        return [s.strip() for s in v.split(",") if s.strip()] if isinstance(v, str) else v

    @field_validator("require")
    @classmethod
    def _known(cls, v: list[str]) -> list[str]:
        unknown = [c for c in v if c not in CAPABILITIES]
        if unknown:
            raise ValueError(f"unknown capabilities {', '.join(unknown)}; known: {', '.join(CAPABILITIES)}")
        return v


def check_capabilities(stage: str, required: list[str]) -> dict[str, dict[str, object]]:
    """Probe the stage's optional capabilities, log them, and exit 78 when a required one is
    missing; their report for ``/readyz``."""
    found = probe(STAGE_CAPABILITIES.get(stage, ()))
    report = {name: c.as_dict() for name, c in found.items()}
    have = ", ".join(f"{n} {'yes' if c.available else 'NO'} ({c.detail})" for n, c in found.items()) or "none"
    log.info("capabilities: %s", have, extra={"stage": stage, "capabilities": report})
    missing = missing_required(found, required)
    if missing:
        log.error(
            "required capabilities missing, so this worker does not start: %s",
            "; ".join(f"{c.name}: {c.detail}" for c in missing),
            extra={"stage": stage},
        )
        sys.exit(EX_CONFIG)
    return report


def load_stage(stage: str, extra_modules: list[str]) -> pipeline.StageFn:
    """The stage function, or exit 78 with a message saying what this build has."""
    builtin = pipeline.stage_names(pipeline.pipeline_of(stage).name)
    for module in extra_modules:
        importlib.import_module(module)
        log.warning("stage functions from %s registered by configuration", module, extra={"stage": stage})
    try:
        return pipeline.get_stage(stage)
    except KeyError:
        have = ", ".join(builtin) or "none"
        log.error(
            "the %s stage is not part of this build, so this worker cannot start; stages this build runs: %s",
            stage,
            have,
            extra={"stage": stage},
        )
        sys.exit(EX_CONFIG)


PayloadReader = Callable[[str], bytes | None]
"""``read(job_id) -> the job's payload`` (``None`` when it is gone)."""


def adapter(
    fn: pipeline.StageFn,
    stage: str = "grounding",
    payloads: PayloadReader | None = None,
    configure: Callable[[Any], None] | None = None,
) -> Handler:
    """Queue handler around a stage function: the stored request is validated again at this
    boundary, by the model of the stage's pipeline (:func:`favor.pipeline.pipeline_of`); a
    pipeline whose jobs carry a payload (the capture file) has it read by ``payloads`` inside the
    attempt (a Redis error there is the attempt's, retried).  ``configure`` sets the worker's own
    limits on the input (the ingest worker's frame limit)."""
    pipe = pipeline.pipeline_of(stage)

    def handle(job_id: str, request_obj: Any, previous: dict[str, Any]) -> dict[str, Any]:
        payload = payloads(job_id) if pipe.payload and payloads is not None else None
        inp = pipe.build_input(request_obj, job_id, payload)
        inp.previous = dict(previous)
        if configure is not None:
            configure(inp)
        return fn(inp)

    return handle


class _Metrics:
    def __init__(self, stage: str) -> None:
        self.registry = CollectorRegistry()
        self.entries = Counter("favor_worker_entries", "entries handled", ["stage", "result"], registry=self.registry)
        self.seconds = Histogram(
            "favor_worker_stage_seconds",
            "stage run time",
            ["stage"],
            registry=self.registry,
            buckets=(0.01, 0.05, 0.1, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600),
        )
        self.stage = stage
        # the labelled children, looked up once (a lookup takes a lock and a dict of label tuples)
        self._entries: dict[str, Any] = {}
        self._seconds = self.seconds.labels(stage)

    def __call__(self, o: Outcome) -> None:
        counter = self._entries.get(o.result)
        if counter is None:
            counter = self._entries[o.result] = self.entries.labels(self.stage, o.result)
        counter.inc()
        if o.result == "committed":
            self._seconds.observe(o.seconds)


def main(
    stage: str,
    settings_cls: type[WorkerSettings],
    configure: Callable[[WorkerSettings, Any], None] | None = None,
    warm: Callable[[pipeline.StageFn], None] | None = None,
) -> None:
    """Run one replica of ``stage``'s service until SIGTERM; ``configure(settings, input)`` applies
    a worker's own settings to each stage input; ``warm(stage_fn)`` does a stage's start-up work
    (imports, models) once, before the worker serves."""
    settings = settings_cls()
    setup_logging(f"{stage}-worker", settings.log_level)
    fn = load_stage(stage, settings.stage_modules)  # loads the stage's models once, here
    if warm is not None:
        started = time.monotonic()
        warm(fn)
        log.info("warmed up in %.1f s", time.monotonic() - started, extra={"stage": stage})
    capabilities = check_capabilities(stage, settings.require)
    queue = QueueConfig()
    client = connect(settings.redis_url, RedisSettings(), queue, stage)
    metrics = _Metrics(stage)
    keys = Keys(queue.prefix)

    def payload(job_id: str) -> bytes | None:
        blob = client.get(keys.payload(job_id))
        return blob if isinstance(blob, bytes) or blob is None else str(blob).encode()

    handler = adapter(fn, stage, payload, None if configure is None else lambda inp: configure(settings, inp))
    worker = StageWorker(
        stage,
        handler,
        client,
        settings.consumer,
        queue,
        on_outcome=metrics,
        pipeline=pipeline.pipeline_of(stage).name,
    )

    def _stop(signum: int, _frame: Any) -> None:
        log.info("signal %d: finishing the entry in progress, then stopping", signum, extra={"stage": stage})
        worker.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)

    def ready() -> bool:
        try:
            return bool(client.ping())
        except redis.RedisError:
            return False

    server = serve_health(
        settings.health_host, settings.health_port, lambda: not worker.stopping, ready, metrics.registry, capabilities
    )
    log.info(
        "serving stream %s as %s (health on port %d)",
        worker.stream,
        settings.consumer,
        server.server_port,
        extra={"stage": stage, "consumer": settings.consumer},
    )
    serve(worker)
    server.shutdown()
    log.info("stopped", extra={"stage": stage})


def connect(url: str, conn: RedisSettings, queue: QueueConfig, stage: str) -> redis.Redis:
    """The worker's redis-py client (its socket timeout outlasts a blocking read), checked once:
    a TLS or login failure that only a setting can fix stops the worker (exit 78) with the
    setting to fix; Redis not up yet is ridden out by :func:`serve`."""
    try:
        client = sync_client(
            url,
            conn,
            health_check_interval=30,
            socket_keepalive=True,
            socket_connect_timeout=5,
            socket_timeout=queue.block_ms / 1000 + 5,
        )
        check(client)
    except FavorError as e:
        log.error("cannot use Redis: %s", e.detail, extra={"stage": stage, "problem": e.type})
        sys.exit(EX_CONFIG)
    except redis.RedisError as e:
        log.warning("redis not reachable yet (%s); the worker keeps trying", e, extra={"stage": stage})
    return client


def serve(worker: StageWorker) -> None:
    """Run the worker, riding out Redis restarts and outages (it reconnects and carries on)."""
    delay = 0.2
    while not worker.stopping:
        try:
            worker.run()
            return
        except (redis.ConnectionError, redis.TimeoutError) as e:
            log.warning("redis unavailable (%s); retrying in %.1f s", e, delay, extra={"stage": worker.stage})
        except redis.ResponseError as e:
            if "NOGROUP" not in str(e) and "LOADING" not in str(e):
                raise
            log.warning("redis: %s; recreating the group", e, extra={"stage": worker.stage})
        time.sleep(delay)
        delay = min(delay * 2, 5.0)
