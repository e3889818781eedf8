"""The gateway's HTTP contract (docs/contracts.md#http-api) in-process over ASGI, on a real Redis (DB 12).

Stage work is done by in-process :class:`StageWorker`s around fake stage functions.
"""

from __future__ import annotations

import asyncio
import copy
import json
import os
import time
import uuid
from typing import Any

import httpx
import pytest
import redis

from favor.queue import QueueConfig, StageWorker
from gateway.app import create_app
from gateway.settings import GatewaySettings

pytestmark = pytest.mark.integration

REDIS_URL = os.environ.get("FAVOR_TEST_GATEWAY_REDIS_URL", "redis://127.0.0.1:6379/12")
STAGES = ("grounding", "keyframe", "inbetween")
SCENE = {
    "schema": "favor.scene/v1",
    "objects": [
        {
            "id": "table",
            "category": "table",
            "static": True,
            "shape": {"type": "box", "size": [1.4, 0.8, 0.75]},
            "position": [0, 0, 0],
        },
        {
            "id": "bottle_1",
            "category": "wine bottle",
            "shape": {"type": "cylinder", "radius": 0.04, "height": 0.3},
            "position": [0.2, 0.1, 0.75],
        },
    ],
}
BODY = {"scene": SCENE, "instruction": "put the wine bottle on the table", "options": {"seed": 3}}


@pytest.fixture
def queue() -> Any:
    cfg = QueueConfig(prefix=f"g{uuid.uuid4().hex[:10]}", block_ms=20, lease_s=5, retry_backoff_s=0)
    yield cfg
    r = redis.Redis.from_url(REDIS_URL)
    for key in r.scan_iter(f"{cfg.prefix}:*", count=1000):
        r.delete(key)
    r.close()


def make_client(queue: QueueConfig, **overrides: Any) -> httpx.AsyncClient:
    settings = GatewaySettings(redis_url=REDIS_URL, **{"rate_limit_per_minute": 0, **overrides})
    app = create_app(settings, queue)
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://gw")


def run_workers(queue: QueueConfig, fail_stage: str | None = None) -> None:
    r = redis.Redis.from_url(REDIS_URL)

    def handler(stage: str) -> Any:
        def fn(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
            if stage == fail_stage:
                from favor.errors import FavorError

                raise FavorError("object-not-found", "no 'unicorn' in the scene", 422, "Object not found")
            return {"schema": "favor.motion/v1", "job_id": job_id, "stage": stage, "seed": request["options"]["seed"]}

        return fn

    ws = [StageWorker(s, handler(s), r, f"{s}-t", queue) for s in STAGES]
    for w in ws:
        w.ensure_group()
    for _ in range(10):
        if not any(w.step() for w in ws):
            break
    r.close()


def run(coro: Any) -> Any:
    return asyncio.run(coro)


def test_post_accepts_with_location_and_status_is_queued(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            resp = await c.post("/rearrange", json=BODY)
            assert resp.status_code == 202
            body = resp.json()
            assert set(body) == {"job_id", "status_url", "motion_url"}
            assert resp.headers["location"] == body["status_url"] == f"/jobs/{body['job_id']}"
            st = (await c.get(body["status_url"])).json()
            assert st["status"] == "queued" and st["stage"] == "grounding" and st["error"] is None
            assert set(st["stages"]) == set(STAGES)
            assert st["stages"]["grounding"] == {
                "status": "pending",
                "started_at": None,
                "finished_at": None,
                "attempts": 0,
            }
            assert st["created_at"].endswith("Z")
            motion = await c.get(body["motion_url"])
            assert motion.status_code == 409
            assert motion.headers["content-type"].startswith("application/problem+json")
            assert motion.json()["type"].endswith("/job-not-finished")

    run(go())


def test_idempotency_key_same_body_same_job_different_body_422(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            h = {"Idempotency-Key": '"order-42"'}
            a = await c.post("/rearrange", json=BODY, headers=h)
            b = await c.post(
                "/rearrange", content=json.dumps(BODY, indent=2), headers={**h, "content-type": "application/json"}
            )
            other = copy.deepcopy(BODY)
            other["instruction"] = "put the bottle next to the table"
            d = await c.post("/rearrange", json=other, headers=h)
            e = await c.post("/rearrange", json=BODY, headers={"Idempotency-Key": "other"})
            bad = await c.post("/rearrange", json=BODY, headers={"Idempotency-Key": "x" * 300})
            assert a.status_code == b.status_code == 202
            assert a.json() == b.json() and b.headers["idempotent-replayed"] == "true"
            assert d.status_code == 422 and d.json()["type"].endswith("/idempotency-key-reused")
            assert e.json()["job_id"] != a.json()["job_id"]
            assert bad.status_code == 400

    run(go())


def test_invalid_scene_is_a_field_precise_problem(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            bad = copy.deepcopy(BODY)
            bad["scene"]["objects"][1]["shape"]["radius"] = -1
            resp = await c.post("/rearrange", json=bad)
            assert resp.status_code == 422
            assert resp.headers["content-type"].startswith("application/problem+json")
            p = resp.json()
            assert p["type"].endswith("/invalid-request") and p["status"] == 422
            assert p["errors"][0]["loc"] == "scene.objects.1.shape.radius"
            not_json = await c.post("/rearrange", content=b"{nope", headers={"content-type": "application/json"})
            assert not_json.status_code == 422
            assert (await c.post("/rearrange", content=b"x", headers={"content-type": "text/plain"})).status_code == 415

    run(go())


def test_body_size_limit_is_413(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue, max_body_bytes=2000) as c:
            big = copy.deepcopy(BODY)
            big["instruction"] = "x" * 1900
            resp = await c.post("/rearrange", json=big)
            assert resp.status_code == 413 and resp.json()["type"].endswith("/payload-too-large")

    run(go())


def test_unknown_job_is_404_problem(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            for path in ("/jobs/" + "0" * 32, "/jobs/../etc", "/jobs/nope/motion", "/jobs/nope/events"):
                resp = await c.get(path)
                assert resp.status_code == 404, path
                assert resp.headers["content-type"].startswith("application/problem+json")

    run(go())


def test_succeeded_job_serves_the_motion_and_sse_replays_from_last_event_id(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            job = (await c.post("/rearrange", json=BODY)).json()
            run_workers(queue)
            st = (await c.get(job["status_url"])).json()
            assert st["status"] == "succeeded"
            assert all(s["status"] == "succeeded" and s["attempts"] == 1 for s in st["stages"].values())
            motion = await c.get(job["motion_url"])
            assert motion.status_code == 200
            assert motion.json() == {
                "schema": "favor.motion/v1",
                "job_id": job["job_id"],
                "stage": "inbetween",
                "seed": 3,
            }
            events = await sse(c, f"/jobs/{job['job_id']}/events")
            statuses = [e["data"]["status"] for e in events]
            assert statuses[0] == "queued" and statuses[-1] == "succeeded"
            assert len(events) == 1 + 2 * len(STAGES)  # created, then start and commit per stage
            tail = await sse(c, f"/jobs/{job['job_id']}/events", events[2]["id"])
            assert [e["id"] for e in tail] == [e["id"] for e in events[3:]]

    run(go())


async def sse(c: httpx.AsyncClient, path: str, last: str | None = None) -> list[dict[str, Any]]:
    headers = {"Last-Event-ID": last} if last else {}
    out: list[dict[str, Any]] = []
    async with c.stream("GET", path, headers=headers, timeout=10) as resp:
        assert resp.status_code == 200
        assert resp.headers["content-type"].startswith("text/event-stream")
        event: dict[str, Any] = {}
        async for line in resp.aiter_lines():
            if line.startswith("id: "):
                event["id"] = line[4:]
            elif line.startswith("data: "):
                event["data"] = json.loads(line[6:])
            elif line == "" and "data" in event:
                out.append(event)
                event = {}
    return out


def test_failed_job_answers_its_problem(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            job = (await c.post("/rearrange", json=BODY)).json()
            run_workers(queue, fail_stage="grounding")
            st = (await c.get(job["status_url"])).json()
            assert st["status"] == "failed" and st["error"]["type"].endswith("/object-not-found")
            motion = await c.get(job["motion_url"])
            assert motion.status_code == 422 and motion.json()["type"].endswith("/object-not-found")
            events = await sse(c, f"/jobs/{job['job_id']}/events")
            assert events[-1]["data"]["status"] == "failed"

    run(go())


def test_api_keys_and_rate_limit(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue, api_keys="k-one,k-two", rate_limit_per_minute=3) as c:
            assert (await c.post("/rearrange", json=BODY)).status_code == 401
            assert (await c.post("/rearrange", json=BODY, headers={"X-API-Key": "k-on"})).status_code == 401
            ok = await c.post("/rearrange", json=BODY, headers={"X-API-Key": "k-two"})
            assert ok.status_code == 202
            job = ok.json()["status_url"]
            assert (await c.get(job, headers={"Authorization": "Bearer k-two"})).status_code == 200
            assert (await c.get(job, headers={"X-API-Key": "k-two"})).status_code == 200
            limited = await c.get(job, headers={"X-API-Key": "k-two"})
            assert limited.status_code == 429 and int(limited.headers["retry-after"]) >= 1
            assert (await c.get(job, headers={"X-API-Key": "k-one"})).status_code == 200  # per key
            assert (await c.get("/healthz")).status_code == 200  # probes need no key

    run(go())


def test_cors_preflight(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue, cors_origins="https://ar.example") as c:
            resp = await c.options(
                "/rearrange",
                headers={
                    "Origin": "https://ar.example",
                    "Access-Control-Request-Method": "POST",
                    "Access-Control-Request-Headers": "idempotency-key",
                },
            )
            assert resp.status_code == 200
            assert resp.headers["access-control-allow-origin"] == "https://ar.example"
            other = await c.get("/healthz", headers={"Origin": "https://evil.example"})
            assert "access-control-allow-origin" not in other.headers

    run(go())


def test_health_ready_metrics_docs(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            await c.post("/rearrange", json=BODY)
            run_workers(queue)
            await c.post("/rearrange", json=BODY)  # one left waiting: lag 1 on grounding
            assert (await c.get("/healthz")).json() == {"status": "ok"}
            assert (await c.get("/readyz")).status_code == 200
            text = (await c.get("/metrics")).text
            assert 'favor_http_requests_total{method="POST",route="/rearrange",status="202"} 2.0' in text
            assert 'favor_stream_lag{stage="grounding"} 1.0' in text
            assert 'favor_stage_seconds_count{stage="keyframe"} 1.0' in text
            assert "favor_http_request_seconds_bucket" in text
            assert (await c.get("/docs")).status_code == 200
            spec = (await c.get("/openapi.json")).json()
            assert {"/rearrange", "/jobs/{job_id}", "/jobs/{job_id}/events", "/jobs/{job_id}/motion"} <= set(
                spec["paths"]
            )

    run(go())


def test_job_routes_keep_their_methods_metrics_and_documented_parameters(queue: QueueConfig) -> None:
    """The job routes are plain FastAPI routes: other methods, HEAD included, answer a 405 problem
    with ``Allow``, the metrics
    carry the route's template, and the document keeps their headers and path parameter."""

    async def go() -> None:
        async with make_client(queue) as c:
            missing = "0" * 32
            for method, url, allow in [
                ("HEAD", f"/jobs/{missing}", "GET"),
                ("POST", f"/jobs/{missing}/motion", "GET"),
                ("DELETE", f"/jobs/{missing}/events", "GET"),
                ("GET", "/rearrange", "POST"),
            ]:
                resp = await c.request(method, url)
                assert resp.status_code == 405 and resp.headers["allow"] == allow, (method, url)
                assert resp.headers["content-type"] == "application/problem+json"
            assert (await c.get(f"/jobs/{missing}/motion")).json()["type"].endswith("/job-not-found")
            text = (await c.get("/metrics")).text
            assert 'favor_http_requests_total{method="GET",route="/jobs/{job_id}/motion",status="404"} 1.0' in text
            assert 'route="/jobs/{job_id}",status="405"' in text
            spec = (await c.get("/openapi.json")).json()
            motion = spec["paths"]["/jobs/{job_id}/motion"]["get"]
            assert {(p["in"], p["name"]) for p in motion["parameters"]} == {("path", "job_id"), ("header", "Prefer")}
            assert motion["security"] == [{"APIKeyHeader": []}]
            assert set(spec["paths"]["/rearrange"]) == {"post"}

    run(go())


def test_readyz_is_503_without_redis(queue: QueueConfig) -> None:
    async def go() -> None:
        settings = GatewaySettings(redis_url="redis://127.0.0.1:1/0")
        app = create_app(settings, queue)
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://gw") as c:
            resp = await c.get("/readyz")
            assert resp.status_code == 503 and resp.json()["type"].endswith("/not-ready")
            assert (await c.get("/healthz")).status_code == 200

    run(go())


def test_settings_refuse_unknown_stages() -> None:
    with pytest.raises(ValueError, match="subset of grounding,keyframe,inbetween"):
        GatewaySettings(stages="grounding,teleport")
    with pytest.raises(ValueError, match="pipeline order"):
        GatewaySettings(stages="keyframe,grounding")


def run_library_shaped_workers(queue: QueueConfig, stages: tuple[str, ...]) -> None:
    """Workers answering as the library's stages do: ``{"grounding": ...}``, ``{"motion": ...}``."""
    r = redis.Redis.from_url(REDIS_URL)

    def handler(stage: str) -> Any:
        def fn(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
            if stage == "grounding":
                return {"grounding": {"program": "locate('bottle_1', 'on', 'table')", "steps": []}}
            return {"motion": {"schema": "favor.motion/v1", "job_id": job_id, "fps": 30, "num_frames": 3}}

        return fn

    ws = [StageWorker(s, handler(s), r, f"{s}-t", queue) for s in stages]
    for w in ws:
        w.ensure_group()
    for _ in range(10):
        if not any(w.step() for w in ws):
            break
    r.close()


def test_motion_is_the_motion_document_and_stage_outputs_have_their_own_route(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            job = (await c.post("/rearrange", json=BODY)).json()
            running = await c.get(f"/jobs/{job['job_id']}/outputs/grounding")
            assert running.status_code == 409 and running.json()["type"].endswith("/stage-not-finished")
            run_library_shaped_workers(queue, STAGES)
            motion = await c.get(job["motion_url"])
            assert motion.status_code == 200
            assert motion.json() == {"schema": "favor.motion/v1", "job_id": job["job_id"], "fps": 30, "num_frames": 3}
            grounding = await c.get(f"/jobs/{job['job_id']}/outputs/grounding")
            assert grounding.status_code == 200 and grounding.json()["grounding"]["steps"] == []
            keyframe = await c.get(f"/jobs/{job['job_id']}/outputs/keyframe")
            assert keyframe.json()["motion"]["num_frames"] == 3
            unknown = await c.get(f"/jobs/{job['job_id']}/outputs/teleport")
            assert unknown.status_code == 404 and unknown.json()["type"].endswith("/stage-not-found")

    run(go())


def test_a_pipeline_that_ends_before_the_motion_says_where_its_result_is(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue, stages="grounding") as c:
            job = (await c.post("/rearrange", json=BODY)).json()
            run_library_shaped_workers(queue, ("grounding",))
            assert (await c.get(job["status_url"])).json()["status"] == "succeeded"
            motion = await c.get(job["motion_url"])
            assert motion.status_code == 404 and motion.json()["type"].endswith("/motion-not-produced")
            assert f"/jobs/{job['job_id']}/outputs/grounding" in motion.json()["detail"]

    run(go())


def test_sse_sends_stored_events_in_one_chunk_and_a_finished_job_closes_at_once(queue: QueueConfig) -> None:
    import redis.asyncio as aioredis

    from gateway.routes.jobs import _sse
    from gateway.store import AsyncJobStore

    async def go() -> None:
        async with make_client(queue) as c:
            job = (await c.post("/rearrange", json=BODY)).json()["job_id"]
        run_workers(queue)
        client = aioredis.from_url(REDIS_URL)
        store, settings = AsyncJobStore(client, queue), GatewaySettings(redis_url=REDIS_URL)
        try:
            first = await store.read_events(job, "0-0", None)
            chunks = [chunk async for chunk in _sse(store, job, "0-0", first, settings)]
            assert len(chunks) == 1 and chunks[0].startswith("retry: 2000\n\n")  # one write, not one per event
            assert chunks[0].count("event: status\n") == 1 + 2 * len(STAGES)
            # resuming after the last event of a finished job: only `retry`, then the stream ends
            tail = [chunk async for chunk in _sse(store, job, first[-1][0], [], settings)]
            assert tail == ["retry: 2000\n\n"]
        finally:
            await client.aclose()

    run(go())


def test_motion_is_served_from_its_stored_span_without_decoding(queue: QueueConfig, monkeypatch: Any) -> None:
    import gateway.routes.jobs

    motion = {
        "schema": "favor.motion/v1",
        "fps": 30,
        "num_frames": 200,
        "frames": {"transl": [[0.25, -0.9, 1.0]] * 200},
    }

    def refuse(blob: bytes) -> None:
        raise AssertionError("the motion was decoded: the span was not used")

    async def go() -> None:
        async with make_client(queue) as c:
            job = (await c.post("/rearrange", json=BODY)).json()
            r = redis.Redis.from_url(REDIS_URL)
            ws = [
                StageWorker(s, lambda j, q, p: {"motion": motion, "metrics": {"ok": 1}}, r, f"{s}-t", queue)
                for s in STAGES
            ]
            for w in ws:
                w.ensure_group()
            while any(w.step() for w in ws):
                pass
            r.close()
            monkeypatch.setattr(gateway.routes.jobs, "_motion_document", refuse)
            got = await c.get(job["motion_url"])
            assert got.status_code == 200 and got.headers["content-type"] == "application/json"
            assert got.json() == motion

    run(go())


def test_every_request_counts_against_the_rate_limit_and_a_limited_caller_is_refused_first(
    queue: QueueConfig,
) -> None:
    async def go() -> None:
        async with make_client(queue, rate_limit_per_minute=4) as c:
            job = (await c.post("/rearrange", json=BODY)).json()  # counted by the job's own script
            assert (await c.post("/rearrange", json={"scene": {}})).status_code == 422  # refused, counted
            assert (await c.get("/jobs/not-a-job-id")).status_code == 404  # refused, counted
            assert (await c.get(job["status_url"])).status_code == 200  # the 4th request
            # over the limit: every route answers 429, before its own checks (a bad body included)
            for resp in (
                await c.post("/rearrange", json={"scene": {}}),
                await c.post("/rearrange", json=BODY),
                await c.get(job["status_url"]),
                await c.get(job["motion_url"]),
                await c.get(f"/jobs/{job['job_id']}/events"),
                await c.get("/jobs/not-a-job-id"),
            ):
                assert resp.status_code == 429, resp.text
                assert resp.json()["type"].endswith("/rate-limited") and int(resp.headers["retry-after"]) >= 1
            r = redis.Redis.from_url(REDIS_URL)
            try:
                # the limited POST created nothing: only the first job is in its stage's stream
                assert r.xlen(f"{queue.prefix}:stream:grounding") == 1
            finally:
                r.close()

    run(go())


def test_motion_with_prefer_wait_answers_when_the_job_ends(queue: QueueConfig) -> None:
    import threading

    async def go() -> None:
        async with make_client(queue, sse_keepalive_s=0.2) as c:
            job = (await c.post("/rearrange", json=BODY)).json()
            # still queued, a short wait: the usual 409 (after the wait), saying the wait was applied
            t0 = time.monotonic()
            early = await c.get(job["motion_url"], headers={"Prefer": "wait=1"})
            assert time.monotonic() - t0 >= 0.9
            assert early.status_code == 409 and early.headers["preference-applied"] == "wait=1"
            # the stages run while the request waits: it answers the motion as soon as the job ends
            later = threading.Timer(0.3, run_workers, args=(queue,))
            later.start()
            t0 = time.monotonic()
            got = await c.get(job["motion_url"], headers={"Prefer": "respond-async, wait=20"})
            later.join()
            assert got.status_code == 200 and got.json()["stage"] == "inbetween"
            assert time.monotonic() - t0 < 10 and got.headers["preference-applied"] == "wait=20"
            # a finished job answers at once, and a wait longer than the cap is cut to the cap
            done = await c.get(job["motion_url"], headers={"Prefer": "wait=99999"})
            assert done.status_code == 200 and done.headers["preference-applied"] == "wait=60"
            assert "preference-applied" not in (await c.get(job["motion_url"])).headers

    run(go())


def test_motion_with_prefer_wait_notices_an_end_that_was_not_signalled(queue: QueueConfig) -> None:
    """A job ended without its "ended" entry (by workers older than it, in a rolling upgrade) is
    noticed from the record after one blocking slice (``sse_keepalive_s``), not after the whole wait."""
    import threading

    problem = {"type": "https://favor.dev/problems/object-not-found", "title": "x", "status": 422, "detail": "d"}

    def fail_like_an_old_worker(job_id: str) -> None:
        r = redis.Redis.from_url(REDIS_URL)
        try:
            r.hset(f"{queue.prefix}:job:{job_id}", mapping={"status": "failed", "error": json.dumps(problem)})
        finally:
            r.close()

    async def go() -> None:
        async with make_client(queue, sse_keepalive_s=0.5) as c:
            job = (await c.post("/rearrange", json=BODY)).json()
            later = threading.Timer(0.2, fail_like_an_old_worker, args=(job["job_id"],))
            later.start()
            t0 = time.monotonic()
            got = await c.get(job["motion_url"], headers={"Prefer": "wait=30"})
            later.join()
            assert got.status_code == 422 and got.json()["detail"] == "d"
            assert 0.4 < time.monotonic() - t0 < 5

    run(go())


def test_motion_with_prefer_wait_answers_a_failed_job_with_its_problem(queue: QueueConfig) -> None:
    import threading

    async def go() -> None:
        async with make_client(queue, sse_keepalive_s=0.2) as c:
            job = (await c.post("/rearrange", json=BODY)).json()
            later = threading.Timer(0.2, run_workers, args=(queue, "keyframe"))
            later.start()
            got = await c.get(job["motion_url"], headers={"Prefer": "wait=20"})
            later.join()
            assert got.status_code == 422 and got.json()["type"].endswith("/object-not-found")
            assert got.headers["preference-applied"] == "wait=20"

    run(go())


def test_motion_with_prefer_wait_answers_an_unknown_job_and_a_limited_caller_at_once(queue: QueueConfig) -> None:
    """The request's own result read goes ahead of the blocking read in one write; when it already
    settles the request (no such job, the job ended, over the limit) nothing waits."""

    async def go() -> None:
        async with make_client(queue, rate_limit_per_minute=3) as c:
            job = (await c.post("/rearrange", json=BODY)).json()
            t0 = time.monotonic()
            missing = await c.get(f"/jobs/{uuid.uuid4().hex}/motion", headers={"Prefer": "wait=20"})
            assert missing.status_code == 404 and missing.json()["type"].endswith("/job-not-found")
            run_workers(queue)
            done = await c.get(job["motion_url"], headers={"Prefer": "wait=20"})  # the 3rd request
            assert done.status_code == 200 and done.json()["stage"] == "inbetween"
            limited = await c.get(job["motion_url"], headers={"Prefer": "wait=20"})
            assert limited.status_code == 429 and int(limited.headers["retry-after"]) >= 1
            assert time.monotonic() - t0 < 5

    run(go())
