"""The Redis Streams layer on a real Redis (DB 11, a fresh key prefix per test).

Stage functions are fakes passed to :class:`StageWorker` directly; no science runs here.
"""

from __future__ import annotations

import json
import os
import re
import threading
import time
import uuid
from datetime import UTC, datetime
from typing import Any

import pytest
import redis

from favor.queue import QueueConfig, StageWorker
from favor.queue.store import encode_output, motion_slice
from favor.queue.worker import HANDBACK_CONSUMER
from tests.integration.job_store import JobStore

pytestmark = pytest.mark.integration

STAGES = ("grounding", "keyframe", "inbetween")
REQUEST = {"scene": {"schema": "favor.scene/v1", "objects": []}, "instruction": "put it down", "options": {"seed": 7}}


@pytest.fixture
def r() -> Any:
    client = redis.Redis.from_url(os.environ.get("FAVOR_TEST_REDIS_URL", "redis://127.0.0.1:6379/11"))
    client.ping()
    yield client
    client.close()


@pytest.fixture
def cfg(r: redis.Redis) -> Any:
    c = QueueConfig(
        prefix=f"t{uuid.uuid4().hex[:10]}",
        lease_s=0.6,
        block_ms=50,
        reclaim_interval_s=0.05,
        retry_backoff_s=0.0,
        job_ttl_s=600,
    )
    yield c
    for key in r.scan_iter(f"{c.prefix}:*", count=1000):
        r.delete(key)


def echo(stage: str) -> Any:
    def handler(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        return {"stage": stage, "seed": request["options"]["seed"], "saw": sorted(previous)}

    return handler


def workers(r: redis.Redis, cfg: QueueConfig, **handlers: Any) -> dict[str, StageWorker]:
    out = {}
    for s in STAGES:
        w = StageWorker(s, handlers.get(s, echo(s)), r, f"{s}-1", cfg)
        w.ensure_group()
        out[s] = w
    return out


def drain(ws: dict[str, StageWorker], rounds: int = 20) -> None:
    for _ in range(rounds):
        if not any(w.step() for w in ws.values()):
            return


def test_job_runs_through_every_stage_and_outputs_are_stored_once(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    job = store.create(REQUEST, STAGES).job_id
    assert store.status(job).status == "queued"
    drain(workers(r, cfg))
    st = store.status(job)
    assert st.status == "succeeded"
    assert all(s.status == "succeeded" and s.attempts == 1 and s.finished_at for s in st.stages.values())
    assert store.output(job, "inbetween") == {"stage": "inbetween", "seed": 7, "saw": ["grounding", "keyframe"]}
    # the stream entries carry only the job id: request and outputs live once, by key
    for s in STAGES:
        for _, fields in r.xrange(cfg.prefix + f":stream:{s}"):
            assert set(fields) == {b"job_id"}
    # every record key expires
    for key in r.scan_iter(f"{cfg.prefix}:job:*"):
        assert 0 < r.ttl(key) <= cfg.job_ttl_s
    events = [e["status"] for _, e in store.events(job)]
    assert events[0] == "queued" and events[-1] == "succeeded" and "running" in events


def test_idempotency_key_same_body_same_job_other_body_conflict(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    idem = store.keys.idempotency("anon", "k1")
    a = store.create(REQUEST, STAGES, idempotency=idem)
    b = store.create(dict(reversed(list(REQUEST.items()))), STAGES, idempotency=idem)
    c = store.create({**REQUEST, "instruction": "other"}, STAGES, idempotency=idem)
    assert (a.outcome, b.outcome, c.outcome) == ("created", "existing", "conflict")
    assert a.job_id == b.job_id == c.job_id
    assert r.xlen(store.keys.stream("grounding")) == 1


def test_worker_drains_its_own_pending_entries_first(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    job = store.create(REQUEST, ["grounding"]).job_id
    w = StageWorker("grounding", echo("grounding"), r, "grounding-1", cfg)
    w.ensure_group()
    # a previous life of this replica read the entry and died
    r.xreadgroup(w.group, "grounding-1", {w.stream: ">"}, count=1)
    assert r.xreadgroup(w.group, "grounding-1", {w.stream: ">"}, count=1) == []
    assert w.step()
    assert store.status(job).status == "succeeded"
    assert r.xpending(w.stream, w.group)["pending"] == 0


def test_idle_entries_of_a_dead_consumer_are_reclaimed_with_a_moving_cursor(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    jobs = [store.create(REQUEST, ["grounding"]).job_id for _ in range(5)]
    w = StageWorker("grounding", echo("grounding"), r, "grounding-2", cfg)
    w.ensure_group()
    r.xreadgroup(w.group, "dead-replica", {w.stream: ">"}, count=5)
    assert not w._reclaim_one()  # not idle for a lease yet
    time.sleep(cfg.lease_s + 0.1)
    cursors = []
    for _ in range(5):
        assert w._reclaim_one()
        cursors.append(w._claim_cursor)
        assert w.step()
    assert len(set(cursors)) >= 4  # one claim per scan: the cursor walks the pending list
    assert all(store.status(j).status == "succeeded" for j in jobs)
    assert all(store.status(j).stages["grounding"].attempts == 1 for j in jobs)  # the dead one never began


def test_heartbeat_keeps_a_long_stage_from_being_reclaimed(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    job = store.create(REQUEST, ["grounding"]).job_id
    other = StageWorker("grounding", echo("grounding"), r, "grounding-b", cfg)
    stolen: list[bool] = []

    def slow(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        for _ in range(6):  # 3 leases long
            time.sleep(cfg.lease_s / 2)
            stolen.append(other._reclaim_one())
        return {"slow": True}

    w = StageWorker("grounding", slow, r, "grounding-a", cfg)
    w.ensure_group()
    assert w.step()
    assert stolen == [False] * 6
    st = store.status(job)
    assert st.status == "succeeded" and st.stages["grounding"].attempts == 1


def test_a_reclaimed_slow_attempt_is_fenced_and_cannot_overwrite(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    job = store.create(REQUEST, ["grounding", "keyframe"]).job_id
    b = StageWorker("grounding", lambda *_: {"by": "b"}, r, "grounding-b", cfg)

    def stalled(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        # while A stalls, its entry moves to B (as after a missed lease) and B finishes first
        entry = r.xpending_range(b.stream, b.group, "-", "+", 1)[0]["message_id"]
        r.xclaim(b.stream, b.group, "grounding-b", 0, [entry])
        assert b.step()
        return {"by": "a"}

    a = StageWorker("grounding", stalled, r, "grounding-a", cfg)
    a.ensure_group()
    outcomes: list[str] = []
    a.on_outcome = lambda o: outcomes.append(o.result)
    assert a.step()
    assert outcomes == ["fenced"]
    assert store.output(job, "grounding") == {"by": "b"}
    assert r.xlen(store.keys.stream("keyframe")) == 1
    assert store.status(job).stages["grounding"].attempts == 2


def test_double_delivery_gives_one_result_and_one_next_entry(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    calls: list[str] = []

    def counting(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        calls.append(job_id)
        return {"n": len(calls)}

    ws = workers(r, cfg, grounding=counting)
    job = store.create(REQUEST, STAGES).job_id
    r.xadd(store.keys.stream("grounding"), {"job_id": job})  # the forced duplicate
    drain(ws)
    assert calls == [job]
    assert store.output(job, "grounding") == {"n": 1}
    assert r.xlen(store.keys.stream("keyframe")) == 1
    assert store.status(job).status == "succeeded"
    assert r.xpending(store.keys.stream("grounding"), "grounding-svc")["pending"] == 0


def test_a_crashing_stage_goes_to_dead_letter_after_max_deliveries(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)

    def poison(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        raise RuntimeError("segfault-ish")

    ws = workers(r, cfg, keyframe=poison)
    job = store.create(REQUEST, STAGES).job_id
    drain(ws)
    st = store.status(job)
    assert st.status == "failed"
    assert st.stages["keyframe"].status == "failed" and st.stages["keyframe"].attempts == cfg.max_deliveries
    assert st.error["type"].endswith("/stage-failed") and st.error["stage"] == "keyframe"
    assert "segfault-ish" in st.error["last_error"]
    dl = store.dead_letters()
    assert len(dl) == 1 and dl[0]["job_id"] == job and dl[0]["stage"] == "keyframe"
    assert r.xpending(store.keys.stream("keyframe"), "keyframe-svc")["pending"] == 0
    assert r.exists(store.keys.output(job, "inbetween")) == 0


def test_a_user_error_fails_the_job_at_once_with_its_problem(r: redis.Redis, cfg: QueueConfig) -> None:
    from favor.errors import FavorError

    def not_found(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        raise FavorError("object-not-found", "nothing in the scene is a 'unicorn'", 422)

    store = JobStore(r, cfg)
    job = store.create(REQUEST, STAGES).job_id
    drain(workers(r, cfg, grounding=not_found))
    st = store.status(job)
    assert st.status == "failed" and st.stages["grounding"].attempts == 1
    assert st.error["type"].endswith("/object-not-found") and "unicorn" in st.error["detail"]
    assert st.stages["keyframe"].status == "pending"


def test_every_event_is_the_record_as_the_api_reads_it(r: redis.Redis, cfg: QueueConfig) -> None:
    """The scripts write each event from the record as they leave it, without reading it again:
    every event is a valid JobStatus, one per change, and the last is the record's status."""
    from favor.errors import FavorError
    from favor.schemas.api import JobStatus

    def poison(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        raise RuntimeError('a "quoted" \\ crash')

    def not_found(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        raise FavorError("object-not-found", 'no "unicorn" / here', 422)

    store = JobStore(r, cfg)
    ok = store.create(REQUEST, STAGES).job_id
    drain(workers(r, cfg))
    dead = store.create(REQUEST, STAGES).job_id
    drain(workers(r, cfg, keyframe=poison))
    failed = store.create(REQUEST, STAGES).job_id
    drain(workers(r, cfg, grounding=not_found))
    for job, changes in ((ok, 7), (dead, 2 + 2 + cfg.max_deliveries), (failed, 3)):
        events = [e for _, e in store.events(job)]
        assert len(events) == changes
        for e in events:
            assert JobStatus.model_validate(e).job_id == job
        assert events[-1] == json.loads(store.status(job).model_dump_json())
    assert [s["status"] for s in store.events(ok)[2][1]["stages"].values()] == ["succeeded", "pending", "pending"]


def _ended(r: redis.Redis, store: JobStore, job: str) -> list[str]:
    return [f[b"status"].decode() for _, f in r.xrange(store.keys.ended(job))]


def test_the_ended_entry_is_written_once_by_whatever_ends_the_job(r: redis.Redis, cfg: QueueConfig) -> None:
    from favor.errors import FavorError

    store = JobStore(r, cfg)

    def crash(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        raise RuntimeError("crash")

    def user_error(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        raise FavorError("object-not-found", "no unicorn", 422)

    # a job that runs: nothing while its stages run, one "succeeded" entry after the last commit
    ok = store.create(REQUEST, STAGES).job_id
    ws = workers(r, cfg)
    ws["grounding"].step()
    ws["keyframe"].step()
    assert store.status(ok).status == "running" and _ended(r, store, ok) == []
    ws["inbetween"].step()
    assert store.status(ok).status == "succeeded" and _ended(r, store, ok) == ["succeeded"]
    assert 0 < r.ttl(store.keys.ended(ok)) <= cfg.job_ttl_s
    # a duplicate delivery of the last stage (acknowledged as such) writes no second entry
    r.xadd(store.keys.stream("inbetween"), {"job_id": ok})
    ws["inbetween"].step()
    assert _ended(r, store, ok) == ["succeeded"]
    # a user error (FAIL) and the dead-letter limit (BEGIN) end jobs too
    failed = store.create(REQUEST, STAGES).job_id
    drain(workers(r, cfg, grounding=user_error))
    assert _ended(r, store, failed) == ["failed"]
    dead = store.create(REQUEST, STAGES).job_id
    drain(workers(r, cfg, keyframe=crash))
    assert store.status(dead).status == "failed" and _ended(r, store, dead) == ["failed"]


class _Spy:
    """The worker's redis-py client, recording its round trips (the first word of each command;
    a pipeline's commands together)."""

    def __init__(self, client: Any) -> None:
        self.client, self.sent = client, []

    @staticmethod
    def _name(args: tuple[Any, ...]) -> str:
        return str(args[0]) if args[0] != "EVALSHA" else f"EVALSHA {args[1]}"

    def execute_command(self, *args: Any, **options: Any) -> Any:
        self.sent.append([self._name(args)])
        return self.client.execute_command(*args, **options)

    def pipeline(self, transaction: bool = True) -> Any:
        pipe = self.client.pipeline(transaction=transaction)
        execute = pipe.execute

        def recorded(raise_on_error: bool = True) -> Any:
            self.sent.append([self._name(args) for args, _ in pipe.command_stack])
            return execute(raise_on_error=raise_on_error)

        pipe.execute = recorded
        return pipe

    def __getattr__(self, name: str) -> Any:
        # redis-py's command methods call self.execute_command: bound to the spy, they are recorded
        attr = getattr(type(self.client), name, None)
        if callable(attr):
            return attr.__get__(self)
        return getattr(self.client, name)


def test_a_new_entry_is_begun_by_the_round_trip_that_delivers_it(r: redis.Redis, cfg: QueueConfig) -> None:
    from favor.queue import scripts
    from favor.queue.connection import Lua

    cfg = cfg.model_copy(update={"reclaim_interval_s": 60.0})  # no idle scan due in the step watched
    store = JobStore(r, cfg)
    ws = workers(r, cfg)
    g = ws["grounding"]
    g.step()  # idle: loads the scripts, scans for idle entries once
    spy = _Spy(g.r)
    g.r = spy
    job = store.create(REQUEST, STAGES).job_id
    assert g.step()
    delivered, commit = Lua(scripts.BEGIN_DELIVERED).sha, Lua(scripts.COMMIT).sha
    # two round trips for the stage: the read with BEGIN_DELIVERED pipelined behind it, then COMMIT
    assert spy.sent == [["XREADGROUP", f"EVALSHA {delivered}"], [f"EVALSHA {commit}"]]
    st = store.status(job)
    assert st.stages["grounding"].status == "succeeded" and st.stages["grounding"].attempts == 1
    # started_at is Redis's clock in the record's format
    started = st.stages["grounding"].started_at
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z", started)
    seconds = datetime.fromisoformat(started.replace("Z", "+00:00")).timestamp()
    assert abs(seconds - time.time()) < 5
    drain(ws)
    assert store.status(job).status == "succeeded"


def test_the_lua_clock_formats_dates_as_now_iso_does(r: redis.Redis) -> None:
    from favor.queue import scripts

    # leap days, year and century ends, the epoch, and today
    stamps = [0, 951_782_400, 951_868_799, 1_078_012_800, 4_107_542_399, 1_703_980_800, int(time.time())]
    for secs in stamps:
        got = r.eval(scripts._PRELUDE + "return iso_utc(tonumber(ARGV[1]), 7)", 0, secs).decode()
        want = datetime.fromtimestamp(secs, UTC).strftime("%Y-%m-%dT%H:%M:%S") + ".007Z"
        assert got == want, secs


def test_an_entry_pending_before_a_read_is_begun_first_and_the_delivered_one_next(
    r: redis.Redis, cfg: QueueConfig
) -> None:
    store = JobStore(r, cfg)
    g = workers(r, cfg)["grounding"]
    first = store.create(REQUEST, STAGES).job_id
    r.xreadgroup(g.group, g.consumer, {g.stream: ">"}, count=1)  # pending, as after a lost reply
    g._check_own = False  # the worker does not know: it reads new entries
    second = store.create(REQUEST, STAGES).job_id
    assert g.step()
    assert store.status(first).stages["grounding"].status == "succeeded"
    assert store.status(second).stages["grounding"].status == "pending"
    assert g._check_own  # the delivered one is next, from the pending list
    assert g.step()
    assert store.status(second).stages["grounding"].status == "succeeded"
    assert r.xpending(g.stream, g.group)["pending"] == 0


def test_a_flushed_script_cache_or_a_malformed_entry_on_delivery(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    g = workers(r, cfg)["grounding"]
    outcomes: list[str] = []
    g.on_outcome = lambda o: outcomes.append(o.result)
    job = store.create(REQUEST, STAGES).job_id
    r.script_flush()  # a restarted Redis: the entry is still run in the step that delivered it
    assert g.step()
    assert store.status(job).stages["grounding"].status == "succeeded"
    r.xadd(g.stream, {"other": "x"})
    assert g.step()
    assert outcomes == ["committed", "malformed"]
    assert r.xpending(g.stream, g.group)["pending"] == 0


def test_a_client_whose_timeout_would_cut_a_blocking_read_is_refused(cfg: QueueConfig) -> None:
    short = redis.Redis(socket_timeout=cfg.block_ms / 1000 / 2)
    with pytest.raises(ValueError, match="socket_timeout"):
        StageWorker("grounding", echo("grounding"), short, "grounding-1", cfg)
    StageWorker("grounding", echo("grounding"), redis.Redis(socket_timeout=cfg.block_ms / 1000 + 1), "g-2", cfg)


def test_a_script_cache_flushed_mid_stage_is_reloaded_by_the_commit(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    outcomes: list[str] = []

    def flushing(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        r.script_flush()  # Redis restarted while the stage ran: COMMIT meets NOSCRIPT
        return {"ok": 1}

    g = StageWorker("grounding", flushing, r, "grounding-1", cfg, on_outcome=lambda o: outcomes.append(o.result))
    g.ensure_group()
    jobs = [store.create(REQUEST, ["grounding"]).job_id for _ in range(2)]
    assert g.run(max_entries=2) == 2
    assert outcomes == ["committed"] * 2
    assert [store.status(j).stages["grounding"].attempts for j in jobs] == [1, 1]
    assert all(store.status(j).status == "succeeded" for j in jobs)
    assert r.xpending(g.stream, g.group)["pending"] == 0


def test_trimming_keeps_pending_and_undelivered_entries(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    w = StageWorker("grounding", echo("grounding"), r, "grounding-1", cfg)
    w.ensure_group()
    ids = [r.xadd(w.stream, {"job_id": f"j{i}"}).decode() for i in range(10)]
    got = r.xreadgroup(w.group, "c", {w.stream: ">"}, count=6)[0][1]
    r.xack(w.stream, w.group, ids[0], ids[1], ids[3], ids[4], ids[5])  # ids[2] stays pending
    w._trim(r, [w.stream], [])
    left = [i.decode() for i, _ in r.xrange(w.stream)]
    assert left == ids[2:]
    assert len(got) == 6
    assert r.xpending(w.stream, w.group)["pending"] == 1
    r.xack(w.stream, w.group, ids[2])
    w._trim(r, [w.stream], [])
    assert [i.decode() for i, _ in r.xrange(w.stream)] == ids[5:]  # last delivered kept, undelivered kept
    assert store.lag("grounding") == (4, 0)


def test_stop_hands_back_pending_entries_for_immediate_reclaim(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    job = store.create(REQUEST, ["grounding"]).job_id
    a = StageWorker("grounding", echo("grounding"), r, "grounding-a", cfg)
    a.ensure_group()
    r.xreadgroup(a.group, "grounding-a", {a.stream: ">"}, count=1)
    assert a.hand_back() == 1
    p = r.xpending_range(a.stream, a.group, "-", "+", 1)[0]
    assert p["consumer"].decode() == HANDBACK_CONSUMER and p["time_since_delivered"] >= cfg.lease_s * 1000
    b = StageWorker("grounding", echo("grounding"), r, "grounding-b", cfg)
    assert b.step()
    assert store.status(job).status == "succeeded"


def test_stop_lets_the_running_stage_finish(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    job = store.create(REQUEST, ["grounding"]).job_id
    started = threading.Event()

    def slow(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        started.set()
        time.sleep(0.3)
        return {"ok": 1}

    w = StageWorker("grounding", slow, r, "grounding-1", cfg)
    t = threading.Thread(target=w.run)
    t.start()
    assert started.wait(5)
    w.stop()
    t.join(5)
    assert not t.is_alive()
    assert store.status(job).status == "succeeded"


def test_one_heartbeat_thread_serves_every_attempt_and_beats_on_after_stop(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    jobs = [store.create(REQUEST, ["grounding"]).job_id for _ in range(4)]
    other = StageWorker("grounding", echo("grounding"), r, "grounding-b", cfg)
    stolen: list[bool] = []
    beats: set[int] = set()
    w: StageWorker

    def handler(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        beats.add(id(w._beat._thread))
        if job_id == jobs[-1]:
            w.stop()  # SIGTERM mid-stage: the stage finishes, its entry is still kept alive
            for _ in range(4):  # 2 leases long
                time.sleep(cfg.lease_s / 2)
                stolen.append(other._reclaim_one())
        return {"ok": 1}

    w = StageWorker("grounding", handler, r, "grounding-a", cfg)
    threads_before = threading.active_count()
    assert w.run(max_entries=4) == 4
    assert len(beats) == 1  # the same thread for every attempt, not one started per attempt
    assert threading.active_count() <= threads_before + 1
    assert stolen == [False] * 4
    assert all(store.status(j).status == "succeeded" for j in jobs)
    w._beat._thread.join(2)  # the loop ended: so does its heartbeat
    assert not w._beat._thread.is_alive()


def test_begin_hands_over_the_request_and_earlier_outputs_in_one_round_trip(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    job = store.create(REQUEST, STAGES).job_id
    seen: dict[str, Any] = {}

    def inbetween(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        seen.update(request=request, previous=previous)
        return {"done": True}

    ws = workers(r, cfg, inbetween=inbetween)
    drain(ws)
    assert store.status(job).status == "succeeded"
    assert seen["request"] == REQUEST
    assert seen["previous"] == {
        "grounding": {"stage": "grounding", "seed": 7, "saw": []},
        "keyframe": {"stage": "keyframe", "seed": 7, "saw": ["grounding"]},
    }
    # an earlier output that expired fails the job with a clear problem instead of running blind
    job2 = store.create(REQUEST, STAGES).job_id
    ws["grounding"].step()
    r.delete(store.keys.output(job2, "grounding"))
    drain(ws)
    st = store.status(job2)
    assert st.status == "failed" and st.error["type"].endswith("/job-expired") and "grounding" in st.error["detail"]


def test_a_wrapped_motion_is_stored_once_with_its_span_and_a_non_json_output_is_a_stage_error(
    r: redis.Redis, cfg: QueueConfig
) -> None:
    store = JobStore(r, cfg)
    motion = {"schema": "favor.motion/v1", "num_frames": 2, "frames": {"transl": [[0.1, -0.9, 1e-7], [2.5, 3, 4]]}}

    def inbetween(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        return {"motion": motion, "note": "café", "n": float("nan")}

    ws = workers(r, cfg, inbetween=inbetween)
    job = store.create(REQUEST, STAGES).job_id
    drain(ws)
    assert store.status(job).status == "succeeded"
    blob = r.get(store.keys.output(job, "inbetween"))
    span = r.hget(store.keys.job(job), "inbetween.motion_span").decode()
    assert motion_slice(blob, span) is not None
    assert json.loads(motion_slice(blob, span)) == motion  # the span is exactly the motion document
    assert json.loads(blob) == {"motion": motion, "note": "café", "n": None}  # NaN is not JSON: null
    # outputs without a motion member carry no span
    assert r.hget(store.keys.job(job), "keyframe.motion_span") is None

    def not_json(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        return {"pose": object()}

    ws = workers(r, cfg, keyframe=not_json)
    job2 = store.create(REQUEST, STAGES).job_id
    seen: list[str] = []
    ws["keyframe"].on_outcome = lambda o: seen.append(o.result)
    ws["grounding"].step()
    assert ws["keyframe"].step()  # no exception out of the loop: an error outcome, entry still pending
    assert seen == ["error"] and r.xpending(store.keys.stream("keyframe"), "keyframe-svc")["pending"] == 1
    drain(ws)
    st = store.status(job2)
    assert st.status == "failed" and st.error["type"].endswith("/stage-failed")
    assert st.error["stage"] == "keyframe" and st.stages["keyframe"].attempts == cfg.max_deliveries


def test_the_stage_histogram_counts_its_buckets() -> None:
    from favor.queue.store import histogram_from_hash

    # COMMIT keeps buckets and a sum; the count is the buckets' total (a count field of older
    # workers is not added on top)
    buckets, count, total = histogram_from_hash({b"b:0.005": b"2", b"b:1.0": b"1", b"b:+Inf": b"1", b"sum": b"0.5"})
    assert count == 4 and total == 0.5 and buckets[0] == ("0.005", 2.0) and buckets[-1] == ("+Inf", 4.0)
    assert histogram_from_hash({"b:0.01": "3", "count": "3", "sum": "0.02"})[1] == 3


def test_encode_output_spans_only_motion_documents() -> None:
    bare = {"schema": "favor.motion/v1", "fps": 30}
    blob, span = encode_output(bare)
    assert span == "" and motion_slice(blob, span) == blob  # a bare motion is served as it is
    blob, span = encode_output({"motion": bare})
    assert json.loads(motion_slice(blob, span)) == bare and json.loads(blob) == {"motion": bare}
    blob, span = encode_output({"motion": {"schema": "other"}, "x": 1})
    assert span == "" and motion_slice(blob, span) is None


# -- scripts by SHA over redis-py (favor.queue.connection.Lua) ----------------------------------


def test_lua_loads_a_script_on_noscript_on_clients_and_pipelines(r: redis.Redis, cfg: QueueConfig) -> None:
    import asyncio

    import redis.asyncio
    from redis.exceptions import NoScriptError

    from favor.queue.connection import Lua

    key = f"{cfg.prefix}:lua"
    # a script this server has never seen: NOSCRIPT, loaded, run; binary arguments survive
    script = Lua(f"-- {uuid.uuid4().hex}\nreturn {{redis.call('INCR', KEYS[1]), ARGV[1], false}}")
    assert script(r, [key], [b"a\x00\xff"]) == [1, b"a\x00\xff", None]
    assert script(r, [key], ["b"]) == [2, b"b", None]
    # queued on a pipeline: NOSCRIPT comes back in its place (the caller loads it), the rest runs
    fresh = Lua(f"-- {uuid.uuid4().hex}\nreturn 7")
    pipe = r.pipeline(transaction=False)
    pipe.get(key)
    fresh.queue(pipe, [], [])
    got = pipe.execute(raise_on_error=False)
    assert got[0] == b"2" and isinstance(got[1], NoScriptError)
    fresh.load(r)
    pipe = r.pipeline(transaction=False)
    fresh.queue(pipe, [], [])
    assert pipe.execute() == [7]
    # an error inside the script is the script's, not a NOSCRIPT retry
    bad = Lua(f"-- {uuid.uuid4().hex}\nreturn redis.call('LPUSH', KEYS[1], 'x')")
    with pytest.raises(redis.ResponseError, match="WRONGTYPE"):
        bad(r, [key], [])

    async def go() -> None:
        client = redis.asyncio.Redis.from_url(_url(r))
        try:
            r.script_flush()
            assert await script.run_async(client, [key], ["c"]) == [3, b"c", None]
        finally:
            await client.aclose()

    asyncio.run(go())


def _url(r: redis.Redis) -> str:
    kw = r.get_connection_kwargs()
    return f"redis://{kw.get('host', '127.0.0.1')}:{kw.get('port', 6379)}/{kw.get('db', 0)}"


def test_a_job_stores_its_pipeline_and_a_worker_refuses_another_pipelines_job(r: redis.Redis, cfg: QueueConfig) -> None:
    store = JobStore(r, cfg)
    ingest = StageWorker("ingest", lambda *_: {"ok": 1}, r, "ingest-1", cfg, pipeline="ingest")
    ingest.ensure_group()
    # a capture job: its record names its pipeline, its payload is stored with it
    good = store.create({"filename": "a.c3d"}, ["ingest"], pipeline="ingest", payload=b"\x00\x01bytes").job_id
    assert store.pipeline(good) == "ingest" and store.payload(good) == b"\x00\x01bytes"
    assert 0 < r.ttl(store.keys.payload(good)) <= cfg.job_ttl_s
    # a rearrange job put on the ingest stream by mistake (its record names no pipeline: older)
    wrong = store.create(REQUEST, ["ingest"]).job_id
    r.hdel(store.keys.job(wrong), "pipeline")
    assert store.pipeline(wrong) == "rearrange" and store.pipeline("0" * 32) is None
    for _ in range(4):
        ingest.step()
    assert store.status(good).status == "succeeded"
    assert not r.exists(store.keys.payload(good)), "the payload is dropped when the job ends"
    st = store.status(wrong)
    assert st.status == "failed" and st.error["type"].endswith("/wrong-pipeline") and st.stages["ingest"].attempts == 1
    # a rearrange worker (no pipeline given) runs whatever its stream holds, as before
    job = store.create(REQUEST, ["grounding"]).job_id
    w = StageWorker("grounding", echo("grounding"), r, "grounding-1", cfg)
    w.ensure_group()
    w.step()
    assert store.status(job).status == "succeeded" and store.pipeline(job) == "rearrange"
