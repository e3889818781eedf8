"""Asynchronous job access for the gateway (the twin of :class:`favor.queue.JobStore`).

The routes' reads count the request against the caller's rate limit in the same script
(:class:`favor.queue.store.RateArgs`): one round trip per request for the count and the work.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import redis.asyncio as aioredis
from pydantic_core import from_json
from redis.exceptions import ResponseError

from favor.queue import CreateResult, Keys, QueueConfig, scripts
from favor.queue.store import (
    NO_RATE,
    RateArgs,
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

TERMINAL = ("succeeded", "failed")


class OverRateLimit(Exception):
    """The script counting the request found its caller over the limit; nothing else was done."""

    def __init__(self, rate: RateArgs) -> None:
        super().__init__(f"{rate.caller} is over {rate.limit} requests per minute")
        self.rate = rate


def is_terminal(event_data: bytes | str) -> bool:
    """Whether a job event (a JobStatus snapshot, JSON) says the job has ended."""
    return from_json(event_data).get("status") in TERMINAL


class AsyncJobStore:
    def __init__(self, client: aioredis.Redis, cfg: QueueConfig) -> None:
        # redis-py's reply types are unions over decode modes; replies are parsed at this boundary
        self.r: Any = client
        self.cfg = cfg
        self.keys = Keys(cfg.prefix)
        self._create = client.register_script(scripts.CREATE)
        self._result = client.register_script(scripts.RESULT)
        self._status = client.register_script(scripts.STATUS)
        self._events = client.register_script(scripts.EVENTS)

    async def create(
        self, request_obj: Any, stages: Sequence[str], idempotency: str | None, rate: RateArgs | None = None
    ) -> CreateResult:
        job_id = new_job_id()
        # stored in canonical form, so one encoding serves as the request and its fingerprint
        body = canonical_json(request_obj)
        k, a = create_args(self.keys, self.cfg, job_id, body, stages, fingerprint_of(body), idempotency, rate)
        outcome, jid = await self._create(keys=k, args=a)
        if outcome == b"limited":
            raise OverRateLimit(rate or NO_RATE)
        return CreateResult(outcome.decode(), jid.decode())

    async def status(self, job_id: str, rate: RateArgs | None = None) -> JobStatus | None:
        if rate is None:
            return status_from_hash(await self.r.hgetall(self.keys.job(job_id)))
        reply = await self._status(keys=[self.keys.job(job_id), rate.key], args=[rate.limit])
        if reply[0] == b"limited":
            raise OverRateLimit(rate)
        flat = reply[1]
        return status_from_hash(dict(zip(flat[::2], flat[1::2], strict=True)))

    async def exists(self, job_id: str) -> bool:
        return bool(await self.r.exists(self.keys.job(job_id)))

    async def result(
        self, job_id: str, rate: RateArgs | None = None
    ) -> tuple[JobStatus | None, bytes | None, str | None, str | None]:
        """The job's status and, when it succeeded, its last stage's output and that output's
        motion span (see :func:`favor.queue.store.encode_output`), in one round trip; when it did
        not, the id of its last event (where :meth:`wait_end` starts)."""
        rate = rate or NO_RATE
        reply = await self._result(
            keys=[self.keys.job(job_id), self.keys.events(job_id), rate.key],
            args=[self.keys.output(job_id, ""), rate.limit],
        )
        if reply[0] == b"limited":
            raise OverRateLimit(rate)
        flat, blob, last = reply[1], reply[2], reply[3]
        raw = dict(zip(flat[::2], flat[1::2], strict=True))
        st = status_from_hash(raw)
        last_event = last.decode() if last else None
        if st is None or not blob or not st.stages:
            return st, None, None, last_event
        span = raw.get(f"{list(st.stages)[-1]}.motion_span".encode())
        return st, blob, span.decode() if span else None, last_event

    async def first_events(
        self, job_id: str, after: str, rate: RateArgs | None = None
    ) -> tuple[bool, list[tuple[str, str]]]:
        """Whether the job exists and its stored events after ``after`` (up to 100), counting the
        request, in one round trip."""
        rate = rate or NO_RATE
        reply = await self._events(
            keys=[self.keys.job(job_id), self.keys.events(job_id), rate.key], args=[after, 100, rate.limit]
        )
        if reply[0] == b"limited":
            raise OverRateLimit(rate)
        flat = reply[2:]
        return bool(reply[1]), [(i.decode(), d.decode()) for i, d in zip(flat[::2], flat[1::2], strict=True)]

    async def output_bytes(self, job_id: str, stage: str) -> bytes | None:
        return await self.r.get(self.keys.output(job_id, stage))

    async def read_events(self, job_id: str, after: str, block_ms: int | None) -> list[tuple[str, str]]:
        got = await self.r.xread({self.keys.events(job_id): after}, count=100, block=block_ms)
        return [(i.decode(), f[b"data"].decode()) for _, entries in got or [] for i, f in entries]

    async def wait_end(self, job_id: str, after: str | None, timeout_s: float, block_s: float) -> bool:
        """Block until the job's event log (read after the event id ``after``) shows that the job
        ended, at most ``timeout_s`` (in blocking reads of at most ``block_s``); ``True`` when it
        ended.  One blocking read per batch of events, none of them decoded but the last."""
        deadline = time.monotonic() + timeout_s
        key, cursor = self.keys.events(job_id), after or "0-0"
        while (left := deadline - time.monotonic()) > 0:
            block = max(1, int(min(left, block_s) * 1000))
            got = await self.r.xread({key: cursor}, count=100, block=block)
            if not got:
                continue
            entries = got[0][1]
            cursor = entries[-1][0]
            # a job's last event is its terminal one: nothing is emitted after it ends
            if is_terminal(entries[-1][1][b"data"]):
                return True
        return False

    async def stream_stats(self, stage: str) -> tuple[int, int]:
        try:
            return stream_stats(await self.r.xinfo_groups(self.keys.stream(stage)))
        except ResponseError:
            return 0, 0

    async def stage_histogram(self, stage: str) -> tuple[list[tuple[str, float]], float, float]:
        return histogram_from_hash(await self.r.hgetall(self.keys.stage_metrics(stage)))

    async def hit_rate(self, key: str) -> int:
        """Count one request in the rate counter ``key`` (for routes without a counting script)."""
        # one round trip, no MULTI/EXEC: the count and its expiry need not be atomic together
        async with self.r.pipeline(transaction=False) as p:
            p.incr(key)
            p.expire(key, 120)
            n, _ = await p.execute()
        return int(n)


__all__ = ["AsyncJobStore", "OverRateLimit", "fingerprint", "is_terminal"]
