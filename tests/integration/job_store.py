"""The tests' synchronous job store: jobs created, read and waited for over redis-py's blocking
client, with the same scripts and reply parsers as the gateway (:mod:`favor.queue.store`)."""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from typing import Any

import redis

from favor.queue import QueueConfig, scripts
from favor.queue.keys import Keys
from favor.queue.store import (
    CreateResult,
    canonical_json,
    create_args,
    fingerprint_of,
    new_job_id,
    status_from_hash,
    stream_stats,
)
from favor.schemas.api import JobStatus


def _s(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


class JobStore:
    """Synchronous access to jobs, for tests: create, read, wait (the product's store is
    ``gateway/store.py``'s :class:`~gateway.store.AsyncJobStore`)."""

    def __init__(self, client: redis.Redis, cfg: QueueConfig | None = None) -> None:
        # redis-py's reply types are unions over decode modes; replies are parsed at this boundary
        self.r: Any = client
        self.cfg = cfg or QueueConfig()
        self.keys = Keys(self.cfg.prefix)
        self._create = client.register_script(scripts.CREATE)

    def create(
        self,
        request_obj: Any,
        stages: Sequence[str],
        idempotency: str | None = None,
        job_id: str | None = None,
        pipeline: str = "rearrange",
        payload: bytes | None = None,
    ) -> CreateResult:
        job_id = job_id or new_job_id()
        body = canonical_json(request_obj)
        k, a = create_args(
            self.keys, self.cfg, job_id, body, stages, fingerprint_of(body), idempotency, None, pipeline, payload
        )
        outcome, jid = self._create(keys=k, args=a)
        return CreateResult(_s(outcome), _s(jid))  # type: ignore[arg-type]

    def status(self, job_id: str) -> JobStatus | None:
        return status_from_hash(self.r.hgetall(self.keys.job(job_id)))

    def request(self, job_id: str) -> Any | None:
        raw = self.r.get(self.keys.request(job_id))
        return None if raw is None else json.loads(raw)

    def pipeline(self, job_id: str) -> str | None:
        """The job's pipeline name (``rearrange`` for records older than named pipelines); ``None``
        when there is no such job."""
        name, exists = self.r.hmget(self.keys.job(job_id), "pipeline", "job_id")
        if exists is None:
            return None
        return _s(name) if name else "rearrange"

    def payload(self, job_id: str) -> bytes | None:
        blob: bytes | None = self.r.get(self.keys.payload(job_id))
        return blob

    def output(self, job_id: str, stage: str) -> Any | None:
        raw = self.r.get(self.keys.output(job_id, stage))
        return None if raw is None else json.loads(raw)

    def events(self, job_id: str, after: str = "0-0") -> list[tuple[str, dict[str, Any]]]:
        out = self.r.xrange(self.keys.events(job_id), min=f"({after}" if after != "0-0" else "-")
        return [(_s(i), json.loads(f[b"data"])) for i, f in out]

    def dead_letters(self) -> list[dict[str, str]]:
        return [{_s(k): _s(v) for k, v in f.items()} for _, f in self.r.xrange(self.keys.dead_letter)]

    def lag(self, stage: str) -> tuple[int, int]:
        try:
            return stream_stats(self.r.xinfo_groups(self.keys.stream(stage)))
        except redis.ResponseError:
            return 0, 0

    def wait(self, job_id: str, timeout_s: float, poll_s: float = 0.05) -> JobStatus | None:
        """Poll until the job ends (tests and benchmarks); ``None`` on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            st = self.status(job_id)
            if st is not None and st.status in ("succeeded", "failed"):
                return st
            time.sleep(poll_s)
        return None
