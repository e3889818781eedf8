"""Asynchronous job access for the gateway (the twin of :class:`favor.queue.JobStore`).

The routes' reads count the request against the caller's rate limit in the same script
(:class:`favor.queue.store.RateArgs`): one round trip per request for the count and the work.
The per-request commands go over lean connections (:mod:`favor.queue.resp`: one shared
connection, and one lent per blocking read); metrics and health use the redis-py client.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import redis.asyncio as aioredis
from pydantic_core import from_json
from redis.exceptions import NoScriptError, ResponseError

from favor.queue import CreateResult, Keys, QueueConfig, scripts
from favor.queue.resp import AsyncLeanConnection, AsyncLeanPool, Script, stream_entries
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
    def __init__(self, client: aioredis.Redis, cfg: QueueConfig) -> None:
        # redis-py's reply types are unions over decode modes; replies are parsed at this boundary
        self.r: Any = client
        self.cfg = cfg
        self.keys = Keys(cfg.prefix)
        self.lean = AsyncLeanConnection(client)
        self.blocking = AsyncLeanPool(client)
        self._create, self._result = Script(scripts.CREATE), Script(scripts.RESULT)
        self._status, self._events, self._hit = Script(scripts.STATUS), Script(scripts.EVENTS), Script(scripts.HIT)

    def close(self) -> None:
        self.lean.close()
        self.blocking.close()

    async def create(
        self,
        request_obj: Any,
        stages: Sequence[str],
        idempotency: str | None,
        rate: RateArgs | None = None,
        pipeline: str = "rearrange",
        payload: bytes | None = None,
    ) -> CreateResult:
        job_id = new_job_id()
        # stored in canonical form, so one encoding serves as the request and its fingerprint
        body = canonical_json(request_obj)
        k, a = create_args(
            self.keys, self.cfg, job_id, body, stages, fingerprint_of(body), idempotency, rate, pipeline, payload
        )
        if payload is None:
            outcome, jid = await self.lean.script(self._create, k, a)
        else:
            # megabytes: on a connection of its own, so the shared one's small commands do not
            # queue behind the upload (and its timeout, sized for them, does not cut it)
            outcome, jid = await self._lent_script(self._create, k, a, PAYLOAD_TIMEOUT_S)
        if outcome == b"limited":
            raise OverRateLimit(rate or NO_RATE)
        return CreateResult(outcome.decode(), jid.decode())

    async def _lent_script(self, script: Script, keys: list[Any], args: list[Any], timeout: float) -> Any:
        try:
            return await self.blocking.call(*script.command(keys, args), timeout=timeout)
        except NoScriptError:
            await self.blocking.call("SCRIPT", "LOAD", script.source, timeout=timeout)
            return await self.blocking.call(*script.command(keys, args), timeout=timeout)

    async def status(self, job_id: str, rate: RateArgs | None = None) -> JobStatus | None:
        rate = rate or NO_RATE
        reply = await self.lean.script(self._status, [self.keys.job(job_id), rate.key], [rate.limit])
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
        reply = await self.lean.script(self._result, *self._result_args(job_id, rate))
        if reply[0] == b"limited":
            raise OverRateLimit(rate)
        return self._parse_result(reply)

    async def pipeline_result(
        self, job_id: str, rate: RateArgs | None = None
    ) -> tuple[JobStatus | None, str, bytes | None, str | None]:
        """:meth:`result` and the job's pipeline (``rearrange`` for a record that names none), in
        the same one round trip (the record the RESULT script reads holds it)."""
        rate = rate or NO_RATE
        reply = await self.lean.script(self._result, *self._result_args(job_id, rate))
        if reply[0] == b"limited":
            raise OverRateLimit(rate)
        st, blob, span = self._parse_result(reply)
        flat = reply[1]
        raw = dict(zip(flat[::2], flat[1::2], strict=True))
        name = raw.get(b"pipeline")
        return st, name.decode() if name else "rearrange", blob, span

    def _result_args(self, job_id: str, rate: RateArgs) -> tuple[list[Any], list[Any]]:
        return [self.keys.job(job_id), rate.key], [self.keys.output(job_id, ""), rate.limit]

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
        reply = await self.lean.script(
            self._events, [self.keys.job(job_id), self.keys.events(job_id), rate.key], [after, 100, rate.limit]
        )
        if reply[0] == b"limited":
            raise OverRateLimit(rate)
        flat = reply[2:]
        return bool(reply[1]), [(i.decode(), d.decode()) for i, d in zip(flat[::2], flat[1::2], strict=True)]

    async def output_bytes(self, job_id: str, stage: str) -> bytes | None:
        blob: bytes | None = await self.lean.call("GET", self.keys.output(job_id, stage))
        return blob

    async def _xread(self, job_id: str, after: str, block_ms: int | None) -> list[tuple[bytes, dict[bytes, bytes]]]:
        key = self.keys.events(job_id)
        if block_ms is None:
            return stream_entries(await self.lean.call("XREAD", "COUNT", 100, "STREAMS", key, after))
        # a connection of its own: a blocking read would hold up every command behind it
        got = await self.blocking.call(
            "XREAD", "COUNT", 100, "BLOCK", block_ms, "STREAMS", key, after, timeout=block_ms / 1000 + 5
        )
        return stream_entries(got)

    async def read_events(self, job_id: str, after: str, block_ms: int | None) -> list[tuple[str, str]]:
        return [(i.decode(), f[b"data"].decode()) for i, f in await self._xread(job_id, after, block_ms)]

    async def wait_result(
        self, job_id: str, timeout_s: float, block_s: float, rate: RateArgs | None = None
    ) -> tuple[JobStatus | None, bytes | None, str | None]:
        """:meth:`result` once the job has ended (or is gone), or after ``timeout_s`` as it is then.

        Each wait is a blocking read of the job's "ended" stream (:meth:`Keys.ended`, written by the
        script that ends the job; the read returns at once when it has ended already) with the
        RESULT script sent right behind it on the same connection: Redis runs it as soon as the
        read returns, so the gateway is woken once, at the end, with the result in hand (no round
        trip after the wake, and no wake-up per event).  The wait is cut into reads of at most
        ``block_s``; the result after each says whether the job ended meanwhile without the entry
        (by workers older than it, during a rolling upgrade) or expired.

        The request's own RESULT (``rate`` counts it) goes ahead of the first read in the same
        write, so a request that waits costs one round trip in all.  Its reply comes back before
        the read blocks: when it already settles the request (over the rate limit, no such job,
        the job ended) the rest is not waited for (the connection is dropped, which ends the read).
        """
        deadline = time.monotonic() + timeout_s
        key = self.keys.ended(job_id)
        result = self._result.command(*self._result_args(job_id, NO_RATE))
        ahead = self._result.command(*self._result_args(job_id, rate)) if rate is not None else None
        got: tuple[JobStatus | None, bytes | None, str | None] = (None, None, None)

        def settled(reply: Any) -> bool:
            nonlocal got
            if isinstance(reply, ResponseError) or reply[0] == b"limited":
                return True  # NOSCRIPT (a restarted Redis), an error or over the limit: judged below
            got = self._parse_result(reply)
            return got[0] is None or got[0].status in TERMINAL

        while (left := deadline - time.monotonic()) > 0:
            block_ms = max(1, int(min(left, block_s) * 1000))
            read = ("XREAD", "COUNT", 1, "BLOCK", block_ms, "STREAMS", key, "0-0")
            if ahead is None:
                _, reply = await self.blocking.pipeline(read, result, timeout=block_ms / 1000 + 5)
            else:
                first, _, reply = await self.blocking.pipeline(
                    ahead, read, result, timeout=block_ms / 1000 + 5, enough=settled
                )
                ahead = None
                if not isinstance(first, ResponseError) and first[0] == b"limited":
                    raise OverRateLimit(rate or NO_RATE)
                if isinstance(first, NoScriptError):  # a restarted Redis: count and load it, and go on
                    got = await self.result(job_id, rate)
                    if got[0] is None or got[0].status in TERMINAL:
                        return got
                    continue
                if isinstance(first, ResponseError):
                    raise first
                if reply is None:  # settled by the first reply
                    return got
            if isinstance(reply, NoScriptError):  # a restarted Redis: load it, and ask again
                got = await self.result(job_id)
            elif isinstance(reply, ResponseError):
                raise reply
            else:
                got = self._parse_result(reply)
            if got[0] is None or got[0].status in TERMINAL:
                return got
        if ahead is not None:  # no time to wait at all: the request is counted all the same
            return await self.result(job_id, rate)
        return await self.result(job_id) if got[0] is None else got

    async def stream_stats(self, stage: str) -> tuple[int, int]:
        try:
            return stream_stats(await self.r.xinfo_groups(self.keys.stream(stage)))
        except ResponseError:
            return 0, 0

    async def stage_histogram(self, stage: str) -> tuple[list[tuple[str, float]], float, float]:
        return histogram_from_hash(await self.r.hgetall(self.keys.stage_metrics(stage)))

    async def hit_rate(self, key: str) -> int:
        """Count one request in the rate counter ``key`` (for routes without a counting script)."""
        return int(await self.lean.script(self._hit, [key], []))


__all__ = ["AsyncJobStore", "OverRateLimit", "fingerprint", "is_terminal"]
