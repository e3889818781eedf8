"""Asynchronous job access for the gateway (the twin of :class:`favor.queue.JobStore`)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import redis.asyncio as aioredis
from redis.exceptions import ResponseError

from favor.queue import CreateResult, Keys, QueueConfig, scripts
from favor.queue.store import (
    create_args,
    fingerprint,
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

    async def create(self, request_obj: Any, stages: Sequence[str], idempotency: str | None) -> CreateResult:
        job_id = new_job_id()
        body = json.dumps(request_obj, separators=(",", ":"))
        k, a = create_args(self.keys, self.cfg, job_id, body, stages, fingerprint(request_obj), idempotency)
        outcome, jid = await self._create(keys=k, args=a)
        return CreateResult(outcome.decode(), jid.decode())

    async def status(self, job_id: str) -> JobStatus | None:
        return status_from_hash(await self.r.hgetall(self.keys.job(job_id)))

    async def exists(self, job_id: str) -> bool:
        return bool(await self.r.exists(self.keys.job(job_id)))

    async def last_stage(self, job_id: str) -> str | None:
        raw = await self.r.hget(self.keys.job(job_id), "stages")
        return raw.decode().split(",")[-1] if raw else None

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
