"""Asynchronous job access for the gateway (the twin of :class:`favor.queue.JobStore`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import redis.asyncio as aioredis
from redis.exceptions import ResponseError

from favor.queue import CreateResult, Keys, QueueConfig, scripts
from favor.queue.store import (
    canonical_json,
    create_args,
    fingerprint,
    fingerprint_of,
    histogram_from_hash,
    new_job_id,
    status_from_hash,
    stream_stats,
)
from favor.schemas.api import JobStatus


class AsyncJobStore:
    def __init__(self, client: aioredis.Redis, cfg: QueueConfig) -> None:
        # redis-py's reply types are unions over decode modes; replies are parsed at this boundary
        self.r: Any = client
        self.cfg = cfg
        self.keys = Keys(cfg.prefix)
        self._create = client.register_script(scripts.CREATE)
        self._result = client.register_script(scripts.RESULT)

    async def create(self, request_obj: Any, stages: Sequence[str], idempotency: str | None) -> CreateResult:
        job_id = new_job_id()
        # stored in canonical form, so one encoding serves as the request and its fingerprint
        body = canonical_json(request_obj)
        k, a = create_args(self.keys, self.cfg, job_id, body, stages, fingerprint_of(body), idempotency)
        outcome, jid = await self._create(keys=k, args=a)
        return CreateResult(outcome.decode(), jid.decode())

    async def status(self, job_id: str) -> JobStatus | None:
        return status_from_hash(await self.r.hgetall(self.keys.job(job_id)))

    async def exists(self, job_id: str) -> bool:
        return bool(await self.r.exists(self.keys.job(job_id)))

    async def result(self, job_id: str) -> tuple[JobStatus | None, bytes | None, str | None]:
        """The job's status and, when it succeeded, its last stage's output and that output's
        motion span (see :func:`favor.queue.store.encode_output`), in one round trip."""
        flat, blob = await self._result(keys=[self.keys.job(job_id)], args=[self.keys.output(job_id, "")])
        raw = dict(zip(flat[::2], flat[1::2], strict=True))
        st = status_from_hash(raw)
        if st is None or not blob or not st.stages:
            return st, None, None
        span = raw.get(f"{list(st.stages)[-1]}.motion_span".encode())
        return st, blob, span.decode() if span else None

    async def output_bytes(self, job_id: str, stage: str) -> bytes | None:
        return await self.r.get(self.keys.output(job_id, stage))

    async def read_events(self, job_id: str, after: str, block_ms: int | None) -> list[tuple[str, str]]:
        got = await self.r.xread({self.keys.events(job_id): after}, count=100, block=block_ms)
        return [(i.decode(), f[b"data"].decode()) for _, entries in got or [] for i, f in entries]

    async def stream_stats(self, stage: str) -> tuple[int, int]:
        try:
            return stream_stats(await self.r.xinfo_groups(self.keys.stream(stage)))
        except ResponseError:
            return 0, 0

    async def stage_histogram(self, stage: str) -> tuple[list[tuple[str, float]], float, float]:
        return histogram_from_hash(await self.r.hgetall(self.keys.stage_metrics(stage)))

    async def hit_rate(self, client: str, window: int) -> int:
        key = self.keys.rate(client, window)
        # one round trip, no MULTI/EXEC: the count and its expiry need not be atomic together
        async with self.r.pipeline(transaction=False) as p:
            p.incr(key)
            p.expire(key, 120)
            n, _ = await p.execute()
        return int(n)


__all__ = ["AsyncJobStore", "fingerprint"]
