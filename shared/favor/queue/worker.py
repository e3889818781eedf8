"""One replica of one stage's service: read, run, commit; reclaim what dead replicas left.

The loop, one entry at a time so replicas share a stream fairly:

1. the replica's own pending entries first (left by a crash of this same
   replica, or by a stage that raised: they are its retry queue);
2. every ``reclaim_interval_s``, XAUTOCLAIM one entry idle for longer than the
   lease from any consumer (the cursor is kept between scans, so a long
   pending list is walked, not rescanned from the start);
3. otherwise XREADGROUP ``>`` for new entries, blocking ``block_ms``, with the
   BEGIN_DELIVERED script pipelined behind it on the same connection, so the
   wake-up that delivers an entry also brings its go-ahead and inputs: a new
   entry costs two round trips (that one and COMMIT), a pending or reclaimed
   one three (the read, BEGIN, COMMIT).

While a stage runs, the worker's heartbeat thread (one per worker, not one per
attempt) resets the entry's idle time every lease/3 (only while this consumer still
owns it), so the lease need not outlast the longest stage.
A stage attempt is fenced by its attempt number: a replica whose entry was
reclaimed meanwhile cannot commit over the new owner.

Every command goes through the redis-py client (its pool serves the loop and the heartbeat
thread); scripts are called by SHA1 and loaded on ``NOSCRIPT`` (:class:`favor.queue.connection.Lua`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import redis
from pydantic_core import from_json
from redis.exceptions import NoScriptError

from favor.errors import FavorError
from favor.queue import scripts
from favor.queue.config import QueueConfig
from favor.queue.connection import Lua, stream_entries
from favor.queue.keys import Keys
from favor.queue.store import bucket_label, dead_letter_problem, encode_output, now_iso

log = logging.getLogger("favor.queue.worker")

HANDBACK_CONSUMER = "handback"
"""Entries a stopping replica could not finish are parked here, idle past the lease, for any replica."""

Handler = Callable[[str, Any, dict[str, Any]], dict[str, Any]]
"""``handler(job_id, request_obj, previous_outputs) -> output``; raises FavorError for user errors."""


@dataclass
class Outcome:
    """What happened to one entry (for logs, metrics and tests)."""

    entry_id: str
    job_id: str | None
    result: str
    attempt: int = 0
    seconds: float = 0.0


@dataclass
class _Begun:
    """An entry BEGIN_DELIVERED began as it was delivered, with BEGIN's reply."""

    entry_id: str
    job_id: str
    reply: list[Any]


class StageWorker:
    def __init__(
        self,
        stage: str,
        handler: Handler,
        client: redis.Redis,
        consumer: str,
        cfg: QueueConfig | None = None,
        on_outcome: Callable[[Outcome], None] | None = None,
        pipeline: str | None = None,
    ) -> None:
        self.stage = stage
        self.handler = handler
        # the pipeline this replica's stage belongs to: a job whose record names another one is
        # failed (``wrong-pipeline``) instead of being run with a request of another shape
        self.pipeline = pipeline
        # redis-py's reply types are unions over decode modes; replies are parsed at this boundary
        self.r: Any = client
        self.consumer = consumer
        self.cfg = cfg or QueueConfig()
        self.keys = Keys(self.cfg.prefix)
        self.stream = self.keys.stream(stage)
        self.group = self.keys.group(stage)
        self.on_outcome = on_outcome
        self._stop = threading.Event()
        self._claim_cursor = "0-0"
        self._last_reclaim = 0.0
        self._last_trim = 0.0
        # own pending entries exist only after a restart, a reclaim or a failed attempt: the
        # check costs a round trip, so it is skipped while none can be there
        self._check_own = True
        # the client's socket timeout must outlast a blocking read (services.runtime sets it so)
        timeout = client.connection_pool.connection_kwargs.get("socket_timeout")
        if timeout is not None and timeout <= self.cfg.block_ms / 1000:
            raise ValueError(
                f"the Redis client's socket_timeout ({timeout} s) must be longer than a blocking read "
                f"(FAVOR_QUEUE_BLOCK_MS={self.cfg.block_ms})"
            )
        self._begin, self._commit, self._fail = Lua(scripts.BEGIN), Lua(scripts.COMMIT), Lua(scripts.FAIL)
        self._begin_delivered = Lua(scripts.BEGIN_DELIVERED)
        self._heartbeat, self._trim = Lua(scripts.HEARTBEAT), Lua(scripts.TRIM)
        self._autoclaim = Lua(scripts.AUTOCLAIM)
        self._dead_problem = json.dumps(dead_letter_problem(stage, self.cfg.max_deliveries))
        self._beat = _Heartbeat(self)
        self.busy = False
        # the same BEGIN_DELIVERED arguments every time
        self._delivered_keys = [self.stream, self.keys.dead_letter]
        self._delivered_args = [
            self.stage,
            self.group,
            self.consumer,
            self.cfg.max_deliveries,
            self._dead_problem,
            self.cfg.job_ttl_s,
            self.cfg.events_maxlen,
            self.cfg.dead_letter_maxlen,
            self.keys.job_prefix,
        ]

    # -- lifecycle ------------------------------------------------------------------------------

    def ensure_group(self) -> None:
        """Create the service's group at the stream's start ('0'), so entries added before any
        worker existed are still delivered."""
        try:
            self.r.xgroup_create(self.stream, self.group, id="0", mkstream=True)
        except redis.ResponseError as e:
            if "BUSYGROUP" not in str(e):
                raise

    def stop(self) -> None:
        """Stop reading; the entry in progress is finished first (SIGTERM calls this)."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def run(self, max_entries: int | None = None, idle_exit_s: float | None = None) -> int:
        """Serve until :meth:`stop` (or ``max_entries`` handled, or idle ``idle_exit_s``)."""
        self.ensure_group()
        self._check_own = True  # a restart of the loop (e.g. after a Redis outage) may have left some
        handled = 0
        idle_since = time.monotonic()
        try:
            while not self._stop.is_set():
                if self.step():
                    handled += 1
                    idle_since = time.monotonic()
                    if max_entries is not None and handled >= max_entries:
                        break
                elif idle_exit_s is not None and time.monotonic() - idle_since > idle_exit_s:
                    break
        finally:
            self.hand_back()
            if self._stop.is_set():
                self._beat.close()
        return handled

    def step(self) -> bool:
        """Handle at most one entry; ``True`` when one was handled."""
        self._maybe_trim()
        entry = self._own_pending() if self._check_own else None
        if entry is None:
            self._check_own = False
        if entry is None and self._reclaim_due():
            self._last_reclaim = time.monotonic()
            if self._reclaim_one():
                entry = self._own_pending()
        if entry is None:
            taken = self._read_new()
            if taken is None:
                return False
            if isinstance(taken, Outcome):
                return True
            if isinstance(taken, _Begun):
                self._after_begin(taken.entry_id, taken.job_id, taken.reply)
                return True
            entry = taken
        self.handle(*entry)
        return True

    def hand_back(self) -> int:
        """Park this replica's pending entries, idle past the lease, so another replica takes them
        at once instead of after a lease.  (The delivery count is not bumped.)"""
        parked = 0
        with contextlib.suppress(redis.RedisError):
            for p in self.r.xpending_range(self.stream, self.group, "-", "+", 100, consumername=self.consumer):
                self.r.xclaim(
                    self.stream,
                    self.group,
                    HANDBACK_CONSUMER,
                    0,
                    [p["message_id"]],
                    idle=int(self.cfg.lease_s * 1000) + 1,
                    justid=True,
                )
                parked += 1
        if parked:
            log.info("handed back %d pending entries", parked, extra={"stage": self.stage})
        return parked

    # -- reading --------------------------------------------------------------------------------

    def _own_pending(self) -> tuple[str, dict[bytes, bytes] | None] | None:
        got = self.r.xreadgroup(self.group, self.consumer, {self.stream: "0"}, count=1)
        for entry_id, fields in stream_entries(got):
            return _s(entry_id), fields
        return None

    def _read_new(
        self,
    ) -> _Begun | tuple[str, dict[bytes, bytes] | None] | Outcome | None:
        """Wait up to ``block_ms`` for a new entry: :class:`_Begun` when one came and was begun;
        (entry id, fields) when it came but was not (for :meth:`handle`); the outcome of a
        malformed one; ``None`` when none came.

        BEGIN_DELIVERED is pipelined behind the blocking XREADGROUP on the same connection, so Redis
        begins the entry as the read returns: the wake-up that delivers it brings the go-ahead and
        the inputs (two round trips per stage, not three).  Only called with nothing of this
        consumer's pending, so the entry begun is the one delivered; if it is not, the delivered
        one is taken from the pending list next; if the script was not loaded, it is loaded and
        the delivered entry goes through BEGIN.
        """
        if self._stop.is_set():
            return None
        pipe = self.r.pipeline(transaction=False)
        pipe.xreadgroup(self.group, self.consumer, {self.stream: ">"}, count=1, block=self.cfg.block_ms)
        self._begin_delivered.queue(pipe, self._delivered_keys, self._delivered_args)
        got, begun = pipe.execute(raise_on_error=False)
        if isinstance(got, redis.ResponseError):
            raise got  # NOGROUP after a flush, LOADING: the run loop's caller handles them
        delivered = [(_s(i), f) for i, f in stream_entries(got)]
        if isinstance(begun, NoScriptError):
            self._begin_delivered.load(self.r)
            return delivered[0] if delivered else None
        if isinstance(begun, redis.ResponseError):
            raise begun
        kind = _s(begun[0])
        if kind == "none":  # nothing pending: nothing was delivered
            return delivered[0] if delivered else None
        entry_id = _s(begun[1])
        if delivered and entry_id != delivered[0][0]:
            self._check_own = True  # the delivered entry waits in this consumer's pending list
        if kind == "malformed":
            self.r.xack(self.stream, self.group, entry_id)
            return self._report(Outcome(entry_id, None, "malformed"))
        return _Begun(entry_id, _s(begun[2]), begun[3:])

    def _reclaim_one(self) -> bool:
        """XAUTOCLAIM one idle entry; the cursor carries over between calls."""
        reply = self._autoclaim(
            self.r, [self.stream], [self.group, self.consumer, int(self.cfg.lease_s * 1000), self._claim_cursor]
        )
        cursor, claimed = reply[0], reply[1]
        self._claim_cursor = _s(cursor)
        if claimed:
            self._check_own = True
            log.info("reclaimed idle entry %s", _s(claimed[0]), extra={"stage": self.stage})
        return bool(claimed)

    def _reclaim_due(self) -> bool:
        return time.monotonic() - self._last_reclaim >= self.cfg.reclaim_interval_s

    def _trim_due(self) -> bool:
        return time.monotonic() - self._last_trim >= self.cfg.trim_interval_s

    def _maybe_trim(self) -> None:
        if not self._trim_due():
            return
        self._last_trim = time.monotonic()
        with contextlib.suppress(redis.ResponseError):
            self._trim(self.r, [self.stream], [])

    # -- one entry ------------------------------------------------------------------------------

    def handle(self, entry_id: str, fields: dict[bytes, bytes] | None) -> Outcome:
        if not fields or b"job_id" not in fields:
            # deleted from the stream (XDEL) or malformed: nothing to run, nothing to keep
            self.r.xack(self.stream, self.group, entry_id)
            return self._report(Outcome(entry_id, None, "malformed"))
        job_id = _s(fields[b"job_id"])
        reply: list[Any] = self._begin(
            self.r,
            [
                self.keys.job(job_id),
                self.stream,
                self.keys.events(job_id),
                self.keys.dead_letter,
                self.keys.request(job_id),
                self.keys.ended(job_id),
            ],
            [
                self.stage,
                self.group,
                entry_id,
                self.cfg.max_deliveries,
                now_iso(),
                self._dead_problem,
                self.cfg.job_ttl_s,
                self.cfg.events_maxlen,
                self.cfg.dead_letter_maxlen,
                self.consumer,
                self.keys.output(job_id, ""),
            ],
        )
        return self._after_begin(entry_id, job_id, reply)

    def _after_begin(self, entry_id: str, job_id: str, reply: list[Any]) -> Outcome:
        """Run the attempt BEGIN (or BEGIN_DELIVERED) went ahead with, or report why not."""
        kind, attempt = _s(reply[0]), int(reply[1])
        if kind != "run":
            level = logging.WARNING if kind == "dead" else logging.INFO
            log.log(level, "entry %s: %s", entry_id, kind, extra={"job_id": job_id, "stage": self.stage})
            return self._report(Outcome(entry_id, job_id, kind, attempt))
        if attempt > 1:
            # a retry: back off so a crash loop does not spin (doubles per attempt)
            self._stop.wait(min(self.cfg.retry_backoff_s * 2 ** (attempt - 2), 10.0))
        return self._run_attempt(entry_id, job_id, attempt, _s(reply[2]).split(","), reply[3:])

    def _run_attempt(
        self, entry_id: str, job_id: str, attempt: int, stages: list[str], blobs: list[bytes | None]
    ) -> Outcome:
        extra = {"job_id": job_id, "stage": self.stage, "attempt": attempt}
        # retries are news; a first attempt's start is in the job's event log already
        log.log(logging.INFO if attempt > 1 else logging.DEBUG, "stage started", extra=extra)
        started = time.monotonic()
        self._beat.hold(entry_id)
        self.busy = True
        try:
            request, previous = self._inputs(job_id, stages, blobs)
            self._check_pipeline(job_id, stages, blobs)
            output = self.handler(job_id, request, previous)
            # encoded here, inside the attempt: an output that is not JSON is the stage's error
            # (retried, then dead-lettered), not a crash of the worker loop
            blob, motion_span = encode_output(output)
        except FavorError as e:
            problem = e.problem(instance=f"/jobs/{job_id}")
            problem.setdefault("stage", self.stage)
            self._fail(
                self.r,
                [self.keys.job(job_id), self.stream, self.keys.events(job_id), self.keys.ended(job_id)],
                [
                    self.stage,
                    self.group,
                    entry_id,
                    attempt,
                    json.dumps(problem),
                    now_iso(),
                    self.cfg.job_ttl_s,
                    self.cfg.events_maxlen,
                ],
            )
            log.info("stage failed: %s", e, extra=extra)
            return self._report(Outcome(entry_id, job_id, "failed", attempt, time.monotonic() - started))
        except Exception as e:
            # unexpected: leave the entry pending; the next step retries it (own pending first)
            # until max_deliveries, then it goes to the dead-letter stream
            self._check_own = True
            reason = f"{type(e).__name__}: {e}"[:2000]
            with contextlib.suppress(redis.RedisError):
                self.r.hset(self.keys.job(job_id), f"{self.stage}.last_error", reason)
            log.exception("stage raised (attempt %d of %d)", attempt, self.cfg.max_deliveries, extra=extra)
            return self._report(Outcome(entry_id, job_id, "error", attempt, time.monotonic() - started))
        finally:
            self._beat.release()
            self.busy = False
        seconds = time.monotonic() - started
        kind, nxt = self._commit(
            self.r,
            [
                self.keys.job(job_id),
                self.keys.output(job_id, self.stage),
                self.stream,
                self.keys.events(job_id),
                self.keys.stage_metrics(self.stage),
                self.keys.ended(job_id),
            ],
            [
                self.stage,
                self.group,
                entry_id,
                attempt,
                blob,
                now_iso(),
                self.cfg.job_ttl_s,
                self.cfg.events_maxlen,
                self.keys.stream_prefix,
                f"{seconds:.6f}",
                bucket_label(seconds),
                motion_span,
            ],
        )
        kind = _s(kind)
        log.info("stage %s in %.3f s%s", kind, seconds, f", next {_s(nxt)}" if _s(nxt) else "", extra=extra)
        return self._report(Outcome(entry_id, job_id, "committed" if kind == "ok" else kind, attempt, seconds))

    def _inputs(self, job_id: str, stages: list[str], raw: list[bytes | None]) -> tuple[Any, dict[str, Any]]:
        """The stored request and the outputs of the stages before this one, as BEGIN read them
        (each stored once, by key)."""
        before = stages[: stages.index(self.stage)] if self.stage in stages else []
        raw = raw[: 1 + len(before)]
        if not raw or raw[0] is None:
            raise FavorError("job-expired", f"the request of job {job_id} is no longer stored", 410)
        previous: dict[str, Any] = {}
        for s, blob in zip(before, raw[1:], strict=True):
            if blob is None:
                raise FavorError("job-expired", f"the {s} output of job {job_id} is no longer stored", 410)
            previous[s] = from_json(blob)
        return from_json(raw[0]), previous

    def _check_pipeline(self, job_id: str, stages: list[str], raw: list[bytes | None]) -> None:
        """BEGIN's reply ends with the job's pipeline (after the request and the earlier outputs);
        a record without one is a ``rearrange`` job (written before pipelines had names)."""
        if self.pipeline is None:
            return
        before = stages.index(self.stage) if self.stage in stages else 0
        tail = raw[1 + before] if len(raw) > 1 + before else None
        name = _s(tail) if tail else "rearrange"
        if name != self.pipeline:
            raise FavorError(
                "wrong-pipeline",
                f"job {job_id} belongs to the {name} pipeline, but the {self.stage} stage is "
                f"{self.pipeline}'s (the job's stage list is {','.join(stages)})",
                500,
                "Wrong pipeline",
            )

    def _report(self, outcome: Outcome) -> Outcome:
        if self.on_outcome is not None:
            self.on_outcome(outcome)
        return outcome


class _Heartbeat:
    """The worker's one heartbeat thread: resets the running entry's idle time every lease/3,
    while this consumer still owns it.

    It starts with the worker's first entry and idles between entries, so an attempt costs a lock,
    not a thread start and join.  It keeps beating after :meth:`StageWorker.stop` until the entry in
    progress is done (the grace period covers a stage), and ends when the run loop does.
    """

    def __init__(self, worker: StageWorker) -> None:
        self._w = worker
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closed = False
        self._entry: str | None = None
        self._since = 0.0  # monotonic time of the hold or of the last beat
        self._thread: threading.Thread | None = None

    def hold(self, entry_id: str) -> None:
        """Beat for ``entry_id`` from now on (its first beat is due lease/3 from now)."""
        with self._lock:
            self._entry, self._since = entry_id, time.monotonic()
            if self._closed:  # a run loop after a stopped one (tests): beat again
                self._closed = False
                self._wake.clear()
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._loop, name=f"heartbeat-{self._w.stage}", daemon=True)
                self._thread.start()

    def release(self) -> None:
        with self._lock:
            self._entry = None

    def close(self) -> None:
        self._closed = True
        self._wake.set()

    def _loop(self) -> None:
        w, period = self._w, self._w.cfg.heartbeat_s
        while not self._closed:
            with self._lock:
                entry, due = self._entry, self._since + period - time.monotonic()
            if entry is None or due > 0:
                # idle, or not due yet: a hold made meanwhile is due at least a period after it
                self._wake.wait(period if entry is None else due)
                continue
            try:
                owned = w._heartbeat(w.r, [w.stream], [w.group, w.consumer, entry])
            except redis.RedisError as e:
                owned = True  # keep trying: the lease is three beats long
                log.warning("heartbeat failed: %s", e)
            with self._lock:
                if self._entry == entry:
                    self._since = time.monotonic()
                    if not owned:
                        log.warning("lost entry %s to another replica; its commit will be fenced", entry)
                        self._entry = None


def _s(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)
