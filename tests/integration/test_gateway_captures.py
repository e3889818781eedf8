"""The capture routes (``POST /captures``, ``GET /captures/{id}[/sequence.npz|/motion]``) in-process
over ASGI, on a real Redis (DB 12), with an in-process ingest worker around the fake ingest stage
(the real worker adapter: the request validated by the ingest pipeline's model, the file read from
the job's payload key)."""

from __future__ import annotations

import asyncio
import io
import json
import os
import uuid
from typing import Any

import httpx
import numpy as np
import pytest
import redis

from favor.queue import Keys, QueueConfig, StageWorker
from gateway.app import create_app
from gateway.settings import GatewaySettings
from services.runtime import adapter
from tests.integration.fake_stages import fake_ingest

pytestmark = pytest.mark.integration

REDIS_URL = os.environ.get("FAVOR_TEST_GATEWAY_REDIS_URL", "redis://127.0.0.1:6379/12")
CAPTURE = b"FAKE-CAPTURE frames=7\n" + bytes(range(256)) * 8
BODY = {"scene": {"schema": "favor.scene/v1", "objects": []}, "instruction": "x"}


@pytest.fixture
def queue() -> Any:
    cfg = QueueConfig(prefix=f"c{uuid.uuid4().hex[:10]}", block_ms=20, lease_s=5, retry_backoff_s=0)
    yield cfg
    r = redis.Redis.from_url(REDIS_URL)
    for key in r.scan_iter(f"{cfg.prefix}:*", count=1000):
        r.delete(key)
    r.close()


def make_client(queue: QueueConfig, **overrides: Any) -> httpx.AsyncClient:
    settings = GatewaySettings(redis_url=REDIS_URL, **{"rate_limit_per_minute": 0, **overrides})
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=create_app(settings, queue)), base_url="http://gw")


def run_ingest(queue: QueueConfig, max_frames: int | None = None) -> None:
    """Drain the ingest stream with one in-process replica (the service's own adapter)."""
    r = redis.Redis.from_url(REDIS_URL)
    keys = Keys(queue.prefix)

    def configure(inp: Any) -> None:
        inp.max_frames = max_frames

    handler = adapter(fake_ingest, "ingest", lambda job_id: r.get(keys.payload(job_id)), configure)
    w = StageWorker("ingest", handler, r, "ingest-t", queue, pipeline="ingest")
    w.ensure_group()
    for _ in range(10):
        if not w.step():
            break
    r.close()


def upload(data: bytes = CAPTURE, name: str = "walk.c3d", options: Any = None) -> dict[str, Any]:
    files: dict[str, Any] = {"file": (name, data, "application/octet-stream")}
    if options is not None:
        files["options"] = (None, options if isinstance(options, str) else json.dumps(options), "application/json")
    return {"files": files}


def problem(resp: httpx.Response, status: int, slug: str) -> dict[str, Any]:
    assert resp.status_code == status, resp.text
    assert resp.headers["content-type"].startswith("application/problem+json")
    body: dict[str, Any] = resp.json()
    assert body["type"].endswith("/" + slug), body
    return body


def test_upload_ingest_and_fetch_report_sequence_and_motion(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            resp = await c.post("/captures", **upload(options={"fps": 60, "instruction": "lift the box"}))
            assert resp.status_code == 202, resp.text
            acc = resp.json()
            cid = acc["capture_id"]
            assert acc["job_id"] == cid and resp.headers["location"] == acc["status_url"] == f"/captures/{cid}"
            assert (
                acc["sequence_url"] == f"/captures/{cid}/sequence.npz"
                and acc["motion_url"] == f"/captures/{cid}/motion"
            )
            st = (await c.get(f"/captures/{cid}")).json()
            assert st["status"] == "queued" and st["report"] is None and list(st["job"]["stages"]) == ["ingest"]
            problem(await c.get(acc["sequence_url"]), 409, "job-not-finished")
            problem(await c.get(acc["motion_url"]), 409, "job-not-finished")
            job = (await c.get(f"/jobs/{cid}")).json()  # a capture is a job like any other
            assert job["stage"] == "ingest"
            r = redis.Redis.from_url(REDIS_URL)
            payload = Keys(queue.prefix).payload(cid)
            assert r.get(payload) == CAPTURE and 0 < r.ttl(payload) <= queue.job_ttl_s

            await asyncio.to_thread(run_ingest, queue)
            assert not r.exists(payload), "the file is dropped once its job has ended"
            r.close()
            st = (await c.get(f"/captures/{cid}")).json()
            assert st["status"] == "succeeded" and st["error"] is None
            report = st["report"]
            assert report["schema"] == "favor.ingest-report/v1" and report["frames"] == 7 and report["fps"] == 60
            assert st["sequence_url"] == acc["sequence_url"]
            seq = await c.get(acc["sequence_url"])
            assert seq.status_code == 200 and seq.headers["content-type"] == "application/octet-stream"
            assert 'filename="walk.npz"' in seq.headers["content-disposition"]
            with np.load(io.BytesIO(seq.content), allow_pickle=False) as z:
                assert z["poses"].shape == (7, 165) and float(z["mocap_framerate"]) == 60.0
                assert str(z["instruction"]) == "lift the box" and str(z["source"]) == "capture"
            motion = await c.get(acc["motion_url"])
            assert motion.status_code == 200 and motion.json()["schema"] == "favor.motion/v1"
            text = (await c.get("/metrics")).text
            assert 'favor_stream_lag{stage="ingest"} 0.0' in text
            assert 'favor_stage_seconds_count{stage="ingest"} 1.0' in text
            assert motion.json()["num_frames"] == 7 and motion.json()["job_id"] == cid

    asyncio.run(go())


def test_the_worker_gets_the_exact_file_bytes(queue: QueueConfig) -> None:
    import hashlib

    async def go() -> None:
        async with make_client(queue) as c:
            cid = (await c.post("/captures", **upload())).json()["capture_id"]
            await asyncio.to_thread(run_ingest, queue)
            warnings = (await c.get(f"/captures/{cid}")).json()["report"]["warnings"]
            assert warnings == [f"sha256 {hashlib.sha256(CAPTURE).hexdigest()[:12]}"]

    asyncio.run(go())


def test_not_a_capture_fails_the_job_with_the_stages_problem(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            cid = (await c.post("/captures", **upload(b"hello, I am a text file", "notes.txt"))).json()["capture_id"]
            await asyncio.to_thread(run_ingest, queue)
            st = (await c.get(f"/captures/{cid}")).json()
            assert st["status"] == "failed" and st["error"]["type"].endswith("/invalid-capture")
            r = redis.Redis.from_url(REDIS_URL)
            assert not r.exists(Keys(queue.prefix).payload(cid))
            r.close()
            assert st["error"]["stage"] == "ingest" and st["report"] is None
            problem(await c.get(f"/captures/{cid}/sequence.npz"), 422, "invalid-capture")
            problem(await c.get(f"/captures/{cid}/motion"), 422, "invalid-capture")

    asyncio.run(go())


def test_a_capture_over_the_workers_frame_limit_fails_before_fitting(queue: QueueConfig) -> None:
    import struct

    head = bytearray(512)
    head[0], head[1] = 2, 0x50
    struct.pack_into("<HH", head, 6, 1, 9000)

    async def go() -> None:
        async with make_client(queue) as c:
            cid = (await c.post("/captures", **upload(bytes(head), "long.c3d"))).json()["capture_id"]
            await asyncio.to_thread(run_ingest, queue, 8000)
            err = (await c.get(f"/captures/{cid}")).json()["error"]
            assert err["type"].endswith("/capture-too-long") and err["frames"] == 9000 and err["max_frames"] == 8000

    asyncio.run(go())


def test_bad_uploads_are_problems_naming_what_is_wrong(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue, max_capture_bytes=4096) as c:
            problem(await c.post("/captures", json={"file": "x"}), 415, "unsupported-media-type")
            missing = problem(
                await c.post("/captures", files={"options": (None, "{}", "application/json")}), 422, "invalid-request"
            )
            assert missing["errors"] == [{"loc": "file", "msg": "required"}]
            not_file = problem(
                await c.post("/captures", data={"file": "abc"}, files={"x": ("a", b"")}), 422, "invalid-request"
            )
            assert not_file["errors"][0]["loc"] in {"x", "file"}
            plain = problem(
                await c.post("/captures", files={"file": (None, "abc", "text/plain")}), 422, "invalid-request"
            )
            assert plain["errors"] == [{"loc": "file", "msg": "not a file"}]
            bad_json = problem(await c.post("/captures", **upload(options="{fps: 3")), 422, "invalid-request")
            assert bad_json["errors"][0]["loc"] == "options"
            bad_field = problem(
                await c.post("/captures", **upload(CAPTURE[:100], options={"fps": 0})), 422, "invalid-request"
            )
            assert [e["loc"] for e in bad_field["errors"]] == ["options.fps"]
            unknown = problem(
                await c.post("/captures", **upload(CAPTURE[:100], options={"speed": 2})), 422, "invalid-request"
            )
            assert unknown["errors"][0]["loc"] == "options.speed"
            for path in ("/etc/passwd", "maps/lab.json", "C:\\maps\\lab", "LAB.JSON"):
                refused = problem(
                    await c.post("/captures", **upload(CAPTURE[:100], options={"markers": path})),
                    422,
                    "invalid-request",
                )
                assert refused["errors"][0]["loc"] == "options.markers"
            assert (
                await c.post("/captures", **upload(CAPTURE[:100], options={"markers": "cmu-41"}))
            ).status_code == 202
            extra = upload(CAPTURE[:100])
            extra["files"]["notes"] = (None, "hi", "text/plain")
            assert problem(await c.post("/captures", **extra), 422, "invalid-request")["errors"][0]["loc"] == "notes"
            problem(await c.post("/captures", **upload(b"")), 422, "invalid-capture")
            big = problem(await c.post("/captures", **upload(b"x" * 5000)), 413, "payload-too-large")
            assert big["limit_bytes"] == 4096
            broken = await c.post(
                "/captures", content=b"--zz\r\nnonsense", headers={"content-type": "multipart/form-data; boundary=zz"}
            )
            assert broken.status_code in (400, 422), broken.text
            nob = await c.post("/captures", content=b"abc", headers={"content-type": "multipart/form-data"})
            problem(nob, 400, "invalid-multipart")
            # nothing was queued by any of these (but the one with a preset name)
            r = redis.Redis.from_url(REDIS_URL)
            assert r.xlen(Keys(queue.prefix).stream("ingest")) == 1
            r.close()

    asyncio.run(go())


def test_a_body_over_the_limit_is_refused_while_streaming_without_a_content_length(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue, max_capture_bytes=4096) as c:
            boundary = "b0undary"
            head = (
                f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="a.c3d"\r\n'
                "Content-Type: application/octet-stream\r\n\r\n"
            ).encode()

            async def chunks() -> Any:
                yield head
                for _ in range(10):
                    yield b"x" * 1000
                yield f"\r\n--{boundary}--\r\n".encode()

            resp = await c.post(
                "/captures", content=chunks(), headers={"content-type": f"multipart/form-data; boundary={boundary}"}
            )
            problem(resp, 413, "payload-too-large")

    asyncio.run(go())


def test_idempotency_key_replays_the_same_upload_and_refuses_another_file(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            h = {"Idempotency-Key": "cap-1"}
            a = await c.post("/captures", **upload(options={"fps": 30}), headers=h)
            b = await c.post("/captures", **upload(options={"fps": 30}), headers=h)
            assert a.status_code == b.status_code == 202
            assert a.json()["capture_id"] == b.json()["capture_id"] and b.headers["idempotent-replayed"] == "true"
            other = problem(
                await c.post("/captures", **upload(CAPTURE + b"!"), headers=h), 422, "idempotency-key-reused"
            )
            assert other["capture_id"] == a.json()["capture_id"]
            # the same key on /rearrange is another key (scoped per route)
            r = await c.post("/rearrange", json={**BODY, "scene": SCENE_MIN}, headers=h)
            assert r.status_code == 202, r.text
            problem(
                await c.post("/captures", **upload(), headers={"Idempotency-Key": "x" * 300}),
                400,
                "invalid-idempotency-key",
            )
            rd = redis.Redis.from_url(REDIS_URL)
            payloads = list(rd.scan_iter(f"{queue.prefix}:job:*:payload"))
            rd.close()
            assert len(payloads) == 1, "a replay or a refused body stores no second file"

    asyncio.run(go())


SCENE_MIN = {
    "schema": "favor.scene/v1",
    "objects": [
        {
            "id": "t",
            "category": "table",
            "static": True,
            "shape": {"type": "box", "size": [1, 1, 1]},
            "position": [0, 0, 0],
        },
        {"id": "c", "category": "cup", "shape": {"type": "sphere", "radius": 0.05}, "position": [0, 0, 1.05]},
    ],
}


def test_unknown_ids_and_rearrange_jobs_are_not_captures(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            for path in ("/captures/nope", f"/captures/{uuid.uuid4().hex}", f"/captures/{uuid.uuid4().hex}/motion"):
                problem(await c.get(path), 404, "capture-not-found")
            job = (await c.post("/rearrange", json={**BODY, "scene": SCENE_MIN})).json()["job_id"]
            problem(await c.get(f"/captures/{job}"), 404, "capture-not-found")
            problem(await c.get(f"/captures/{job}/sequence.npz"), 404, "capture-not-found")

    asyncio.run(go())


def test_openapi_documents_the_capture_routes(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            spec = (await c.get("/openapi.json")).json()
            paths = spec["paths"]
            post = paths["/captures"]["post"]
            form = post["requestBody"]["content"]["multipart/form-data"]
            assert form["schema"]["required"] == ["file"] and form["schema"]["properties"]["file"]["format"] == "binary"
            assert form["schema"]["properties"]["options"] == {"$ref": "#/components/schemas/IngestOptions"}
            assert {"202", "413", "415", "422"} <= set(post["responses"])
            assert "get" in paths["/captures/{capture_id}"] and "get" in paths["/captures/{capture_id}/motion"]
            seq = paths["/captures/{capture_id}/sequence.npz"]["get"]["responses"]["200"]["content"]
            assert "application/octet-stream" in seq
            comps = spec["components"]["schemas"]
            assert {"IngestOptions", "CaptureAccepted", "CaptureStatus", "IngestReport", "RearrangeRequest"} <= set(
                comps
            )

    asyncio.run(go())


def test_prefer_wait_holds_the_sequence_until_the_capture_is_done(queue: QueueConfig) -> None:
    async def go() -> None:
        async with make_client(queue) as c:
            cid = (await c.post("/captures", **upload())).json()["capture_id"]
            quick = await c.get(f"/captures/{cid}/motion", headers={"Prefer": "wait=1"})
            problem(quick, 409, "job-not-finished")
            assert quick.headers["preference-applied"] == "wait=1"
            worker = asyncio.create_task(asyncio.to_thread(run_ingest, queue))
            seq = await c.get(f"/captures/{cid}/sequence.npz", headers={"Prefer": "wait=20"})
            await worker
            assert seq.status_code == 200 and seq.headers["preference-applied"] == "wait=20"
            assert seq.content[:2] == b"PK"  # an npz is a zip
            bad = (await c.post("/captures", **upload(b"junk", "junk.c3d"))).json()["capture_id"]
            worker = asyncio.create_task(asyncio.to_thread(run_ingest, queue))
            failed = await c.get(f"/captures/{bad}/motion", headers={"Prefer": "wait=20"})
            await worker
            problem(failed, 422, "invalid-capture")
            assert failed.headers["preference-applied"] == "wait=20"

    asyncio.run(go())
