"""Asynchronous job access for the gateway: the job routes' Redis work, one round trip each.

The routes' reads count the request against the caller's rate limit in the same script
(:class:`favor.queue.store.RateArgs`): one round trip per request for the count and the work.
Everything goes through redis-py's asyncio client: ``client`` (a short socket timeout) for the
per-request commands, metrics and health, ``blocking`` (a timeout longer than the longest
blocking read, and than a capture upload) for the event reads that wait and the large writes, so
a short timeout never cuts a wait and a wait never holds up a small command (each command takes
a pooled connection of its own).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import redis.asyncio as aioredis
from pydantic_core import from_json
from redis.exceptions import NoScriptError, ResponseError

from favor.queue import CreateResult, Keys, QueueConfig, scripts
from favor.queue.connection import Lua, stream_entries
from favor.queue.store import (
    NO_RATE,
    RateArgs,
    canonical_json,
    create_args,
    fingerprint_of,
    histogram_from_hash,
    new_job_id,
    status_from_hash,
    stream_stats,
)
from favor.schemas.api import JobStatus

TERMINAL = ("succeeded", "failed")
PAYLOAD_TIMEOUT_S = 60.0
"""Longest a job's creation with a payload (a capture of up to 64 MiB) may take in Redis."""


class OverRateLimit(Exception):
    """The script counting the request found its caller over the limit; nothing else was done."""

    def __init__(self, rate: RateArgs) -> None:
        super().__init__(f"{rate.caller} is over {rate.limit} requests per minute")
        self.rate = rate


def is_terminal(event_data: bytes | str) -> bool:
    """Whether a job event (a JobStatus snapshot, JSON) says the job has ended."""
    return from_json(event_data).get("status") in TERMINAL


class AsyncJobStore:
    def __init__(self, client: aioredis.Redis, cfg: QueueConfig, blocking: aioredis.Redis | None = None) -> None:
        """``blocking``: the client for waits and uploads (its socket timeout must outlast them);
        default ``client`` (whose timeout then must)."""
        # redis-py's reply types are unions over decode modes; replies are parsed at this boundary
        self.r: Any = client
        self.blocking: Any = blocking if blocking is not None else client
        self.cfg = cfg
        self.keys = Keys(cfg.prefix)
        self._create, self._result = Lua(scripts.CREATE), Lua(scripts.RESULT)
        self._status, self._events, self._hit = Lua(scripts.STATUS), Lua(scripts.EVENTS), Lua(scripts.HIT)

    async def ping(self) -> None:
        """One PING on the per-request client (``/readyz``); raises what redis-py raises."""
        await self.r.ping()

    async def close(self) -> None:
        await self.r.aclose()
        if self.blocking is not self.r:
            await self.blocking.aclose()

    async def create(
        self,
        request_obj: Any,
        stages: Sequence[str],
        idempotency: str | None,
        rate: RateArgs | None = None,
        pipeline: str = "rearrange",
        payload: bytes | None = None,
        ttl_s: int | None = None,
    ) -> CreateResult:
        """``ttl_s``: the job's lifetime when not the queue's ``job_ttl_s`` (the gateway's own export jobs)."""
        job_id = new_job_id()
        # stored in canonical form, so one encoding serves as the request and its fingerprint
        body = canonical_json(request_obj)
        cfg = self.cfg if ttl_s is None else self.cfg.model_copy(update={"job_ttl_s": ttl_s})
        k, a = create_args(
            self.keys, cfg, job_id, body, stages, fingerprint_of(body), idempotency, rate, pipeline, payload
        )
        # megabytes of payload go through the client whose timeout is sized for them
        outcome, jid = await self._create.run_async(self.r if payload is None else self.blocking, k, a)
        if outcome == b"limited":
            raise OverRateLimit(rate or NO_RATE)
        return CreateResult(outcome.decode(), jid.decode())

    async def status(self, job_id: str, rate: RateArgs | None = None) -> JobStatus | None:
        rate = rate or NO_RATE
        reply = await self._status.run_async(
            self.r, [self.keys.job(job_id), rate.key or self.keys.unused(job_id)], [rate.limit]
        )
        if reply[0] == b"limited":
            raise OverRateLimit(rate)
        flat = reply[1]
        return status_from_hash(dict(zip(flat[::2], flat[1::2], strict=True)))

    async def result(
        self, job_id: str, rate: RateArgs | None = None
    ) -> tuple[JobStatus | None, bytes | None, str | None]:
        """The job's status and, when it succeeded, its last stage's output and that output's
        motion span (see :func:`favor.queue.store.encode_output`), in one round trip."""
        rate = rate or NO_RATE
        reply = await self._result.run_async(self.r, *self._result_args(job_id, rate))
        if reply[0] == b"limited":
            raise OverRateLimit(rate)
        return self._parse_result(reply)

    async def pipeline_result(
        self, job_id: str, rate: RateArgs | None = None
    ) -> tuple[JobStatus | None, str, bytes | None, str | None]:
        """:meth:`result` and the job's pipeline (``rearrange`` for a record that names none), in
        the same one round trip (the record the RESULT script reads holds it)."""
        rate = rate or NO_RATE
        reply = await self._result.run_async(self.r, *self._result_args(job_id, rate))
        if reply[0] == b"limited":
            raise OverRateLimit(rate)
        st, blob, span = self._parse_result(reply)
        flat = reply[1]
        raw = dict(zip(flat[::2], flat[1::2], strict=True))
        name = raw.get(b"pipeline")
        return st, name.decode() if name else "rearrange", blob, span

    def _result_args(self, job_id: str, rate: RateArgs) -> tuple[list[Any], list[Any]]:
        rate_key = rate.key or self.keys.unused(job_id)
        return [self.keys.job(job_id), rate_key], [self.keys.output(job_id, ""), rate.limit]

    @staticmethod
    def _parse_result(reply: list[Any]) -> tuple[JobStatus | None, bytes | None, str | None]:
        flat, blob = reply[1], reply[2]
        raw = dict(zip(flat[::2], flat[1::2], strict=True))
        st = status_from_hash(raw)
        if st is None or not blob or not st.stages:
            return st, None, None
        span = raw.get(f"{list(st.stages)[-1]}.motion_span".encode())
        return st, blob, span.decode() if span else None

    async def first_events(
        self, job_id: str, after: str, rate: RateArgs | None = None
    ) -> tuple[bool, list[tuple[str, str]]]:
        """Whether the job exists and its stored events after ``after`` (up to 100), counting the
        request, in one round trip."""
        rate = rate or NO_RATE
        reply = await self._events.run_async(
            self.r,
            [self.keys.job(job_id), self.keys.events(job_id), rate.key or self.keys.unused(job_id)],
            [after, 100, rate.limit],
        )
        if reply[0] == b"limited":
            raise OverRateLimit(rate)
        flat = reply[2:]
        return bool(reply[1]), [(i.decode(), d.decode()) for i, d in zip(flat[::2], flat[1::2], strict=True)]

    async def request_bytes(self, job_id: str) -> bytes | None:
        """The job's stored request (canonical JSON), ``None`` once it has expired."""
        blob: bytes | None = await self.r.get(self.keys.request(job_id))
        return blob

    async def drop(self, job_id: str, stages: Sequence[str] = ("export",)) -> None:
        """Delete an ended job's keys (the gateway's export jobs, once their file is taken)."""
        k = self.keys
        names = [k.job(job_id), k.request(job_id), k.payload(job_id), k.events(job_id), k.ended(job_id)]
        await self.r.delete(*names, *(k.output(job_id, s) for s in stages))

    async def output_bytes(self, job_id: str, stage: str) -> bytes | None:
        blob: bytes | None = await self.r.get(self.keys.output(job_id, stage))
        return blob

    async def _xread(self, job_id: str, after: str, block_ms: int | None) -> list[tuple[bytes, dict[bytes, bytes]]]:
        key = self.keys.events(job_id)
        if block_ms is None:
            return stream_entries(await self.r.xread({key: after}, count=100))
        return stream_entries(await self.blocking.xread({key: after}, count=100, block=block_ms))

    async def read_events(self, job_id: str, after: str, block_ms: int | None) -> list[tuple[str, str]]:
        return [(i.decode(), f[b"data"].decode()) for i, f in await self._xread(job_id, after, block_ms)]

    async def wait_result(
        self, job_id: str, timeout_s: float, block_s: float, rate: RateArgs | None = None
    ) -> tuple[JobStatus | None, bytes | None, str | None]:
        """:meth:`result` once the job has ended (or is gone), or after ``timeout_s`` as it is then.

        The request is counted (``rate``) by a first :meth:`result`, which answers at once when the
        job has ended or is gone.  Then each wait is a blocking read of the job's "ended" stream
        (:meth:`Keys.ended`, written by the script that ends the job; the read returns at once when
        it has ended already) with the RESULT script pipelined right behind it on the same
        connection: Redis runs it as soon as the read returns, so the gateway is woken once, at the
        end, with the result in hand.  The wait is cut into reads of at most ``block_s``; the
        result after each says whether the job ended meanwhile without the entry (by workers older
        than it, during a rolling upgrade) or expired.
        """
        deadline = time.monotonic() + timeout_s
        got = await self.result(job_id, rate)
        if got[0] is None or got[0].status in TERMINAL:
            return got
        key = self.keys.ended(job_id)
        keys, args = self._result_args(job_id, NO_RATE)
        while (left := deadline - time.monotonic()) > 0:
            block_ms = max(1, int(min(left, block_s) * 1000))
            pipe = self.blocking.pipeline(transaction=False)
            pipe.xread({key: "0-0"}, count=1, block=block_ms)
            self._result.queue(pipe, keys, args)
            _, reply = await pipe.execute(raise_on_error=False)
            if isinstance(reply, NoScriptError):  # a restarted Redis: load it, and ask again
                got = await self.result(job_id)
            elif isinstance(reply, BaseException):
                raise reply
            else:
                got = self._parse_result(reply)
            if got[0] is None or got[0].status in TERMINAL:
                return got
        return got

    async def stream_stats(self, stage: str) -> tuple[int, int]:
        try:
            return stream_stats(await self.r.xinfo_groups(self.keys.stream(stage)))
        except ResponseError:
            return 0, 0

    async def stage_histogram(self, stage: str) -> tuple[list[tuple[str, float]], float, float]:
        return histogram_from_hash(await self.r.hgetall(self.keys.stage_metrics(stage)))

    async def hit_rate(self, key: str) -> int:
        """Count one request in the rate counter ``key`` (for routes without a counting script)."""
        return int(await self._hit.run_async(self.r, [key], []))


__all__ = ["AsyncJobStore", "OverRateLimit", "is_terminal"]
