"""A finished job whose motion is a real one (the example can, 10 fps), on a real Redis, and
the export worker that converts it.

The stages are in-process :class:`StageWorker`s around fakes: grounding and keyframe answer
placeholders, the in-between stage answers the synthesized motion of
:func:`tests.unit.export_case.can_motion`, so the gateway serves a motion a player can show.
The ``export`` stage is the real one (:mod:`favor.export.stage`), run by :class:`ExportWorker`
in a thread, as the export service runs it (``services.runtime.adapter``, the payload read from Redis).
"""

from __future__ import annotations

import os
import threading
import uuid
from types import TracebackType
from typing import Any

import redis

from favor.queue import Keys, QueueConfig, StageWorker
from tests.unit.export_case import can_motion

REDIS_URL = os.environ.get("FAVOR_TEST_GATEWAY_REDIS_URL", "redis://127.0.0.1:6379/12")
STAGES = ("grounding", "keyframe", "inbetween")
INSTRUCTION = "move the can a little to the right"


def new_queue() -> QueueConfig:
    return QueueConfig(prefix=f"x{uuid.uuid4().hex[:10]}", block_ms=20, lease_s=5, retry_backoff_s=0)


def drop_queue(cfg: QueueConfig) -> None:
    r = redis.Redis.from_url(REDIS_URL)
    for key in r.scan_iter(f"{cfg.prefix}:*", count=1000):
        r.delete(key)
    r.close()


def request_body() -> dict[str, Any]:
    scene, _ = can_motion()
    return {"scene": scene.model_dump(mode="json", by_alias=True, exclude_none=True), "instruction": INSTRUCTION}


def run_stages(cfg: QueueConfig) -> None:
    """Run every queued job through the three stages (the last answers the can motion)."""
    _, motion = can_motion()

    def handler(stage: str) -> Any:
        def fn(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
            if stage != "inbetween":
                return {"stage": stage}
            return motion.model_copy(update={"job_id": job_id}).dump()

        return fn

    r = redis.Redis.from_url(REDIS_URL)
    workers = [StageWorker(s, handler(s), r, f"{s}-x", cfg) for s in STAGES]
    for w in workers:
        w.ensure_group()
    for _ in range(10):
        if not any(w.step() for w in workers):
            break
    r.close()


class ExportWorker:
    """The real ``export`` stage served from a thread while the block runs (``with ExportWorker(cfg):``)."""

    def __init__(self, cfg: QueueConfig) -> None:
        from favor.pipeline import get_stage
        from services.runtime import adapter

        self.r = redis.Redis.from_url(REDIS_URL)
        keys = Keys(cfg.prefix)
        handler = adapter(get_stage("export"), "export", lambda job_id: self.r.get(keys.payload(job_id)))
        self.worker = StageWorker("export", handler, self.r, "export-x", cfg, pipeline="export")
        self.worker.ensure_group()
        self._thread = threading.Thread(target=self.worker.run, daemon=True)

    def __enter__(self) -> ExportWorker:
        self._thread.start()
        return self

    def __exit__(self, *exc: type[BaseException] | BaseException | TracebackType | None) -> None:
        self.worker.stop()
        self._thread.join(timeout=10)
        self.r.close()
