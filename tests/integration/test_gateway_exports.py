"""The gateway's export routes and viewer page (issue 17) in-process over ASGI, on a real Redis,
with the real export stage served from a thread (:class:`ExportWorker`, as the export service runs it)."""

from __future__ import annotations

import asyncio
import gzip
import hashlib
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import redis

from favor.queue import QueueConfig
from gateway.app import create_app
from gateway.exports import STATIC
from gateway.settings import GatewaySettings
from tests.integration.export_jobs import (
    INSTRUCTION,
    REDIS_URL,
    ExportWorker,
    drop_queue,
    new_queue,
    request_body,
    run_stages,
)
from tests.unit.export_case import can_motion
from tests.unit.gltf_reading import Glb

pytestmark = pytest.mark.integration
GLB = "model/gltf-binary"


@pytest.fixture
def queue() -> Any:
    cfg = new_queue()
    with ExportWorker(cfg):
        yield cfg
    drop_queue(cfg)


def client(queue: QueueConfig) -> httpx.AsyncClient:
    app = create_app(GatewaySettings(redis_url=REDIS_URL, rate_limit_per_minute=0), queue)
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://gw")


def test_a_finished_job_is_served_as_glb_npz_and_bvh(queue: QueueConfig) -> None:
    _, motion = can_motion()

    async def go() -> None:
        async with client(queue) as c:
            job = (await c.post("/rearrange", json=request_body())).json()
            jid = job["job_id"]
            running = await c.get(f"/jobs/{jid}/motion.glb")
            assert running.status_code == 409 and running.json()["type"].endswith("/job-not-finished")
            await asyncio.to_thread(run_stages, queue)

            glb = await c.get(f"/jobs/{jid}/motion.glb")
            assert glb.status_code == 200 and glb.headers["content-type"] == GLB
            doc = Glb.load(glb.content)
            names = {n.name for n in doc.gltf.nodes}
            assert "can" in names and "table" not in names
            assert doc.gltf.nodes[doc.node_index("can")].mesh is not None  # the job's scene gives its mesh
            favor = doc.gltf.scenes[0].extras["favor"]
            assert favor["instruction"] == INSTRUCTION and favor["job_id"] == jid
            with_scene = Glb.load((await c.get(f"/jobs/{jid}/motion.glb?scene=true")).content)
            assert {n.name for n in with_scene.gltf.nodes} >= {"can", "table"}

            negotiated = await c.get(f"/jobs/{jid}/motion", headers={"Accept": f"{GLB}, application/json;q=0.5"})
            assert negotiated.headers["content-type"] == GLB and negotiated.headers["vary"] == "Accept"
            assert negotiated.content == glb.content
            plain = await c.get(f"/jobs/{jid}/motion", headers={"Accept": "*/*"})
            assert plain.headers["content-type"] == "application/json"
            assert json.loads(plain.content)["num_frames"] == motion.num_frames

            npz = await c.get(f"/jobs/{jid}/motion.npz")
            assert npz.status_code == 200
            with np.load(io.BytesIO(npz.content), allow_pickle=False) as z:
                assert z["poses"].shape == (motion.num_frames, 165)
                assert str(z["instruction"]) == INSTRUCTION
            usdz = await c.get(f"/jobs/{jid}/motion.usdz?scene=true")
            assert usdz.status_code in (200, 503), usdz.text  # 503 export-format-unavailable without usd-core
            if usdz.status_code == 200:
                assert usdz.headers["content-type"] == "model/vnd.usdz+zip" and usdz.content[:2] == b"PK"
            bvh = await c.get(f"/jobs/{jid}/motion.bvh")
            assert bvh.status_code == 200 and bvh.content.startswith(b"HIERARCHY")
            assert f"Frames: {motion.num_frames}".encode() in bvh.content

    asyncio.run(go())


def test_bad_requests_are_problems(queue: QueueConfig) -> None:
    async def go() -> None:
        async with client(queue) as c:
            for path in ("/jobs/" + "0" * 32 + "/motion.glb", "/jobs/nope/motion.bvh"):
                resp = await c.get(path)
                assert resp.status_code == 404 and resp.headers["content-type"].startswith("application/problem+json")
            job = (await c.post("/rearrange", json=request_body())).json()
            await asyncio.to_thread(run_stages, queue)
            bad = await c.get(f"/jobs/{job['job_id']}/motion.glb?scene=perhaps")
            assert bad.status_code == 400 and bad.json()["type"].endswith("/invalid-query")
            assert (await c.get(f"/jobs/{job['job_id']}/motion.npz?scene=true")).status_code == 400
            dropped = await c.post("/exports/glb", content=b"{not json", headers={"content-type": "application/json"})
            assert dropped.status_code == 422 and dropped.json()["type"].endswith("/invalid-motion")
            scene_not_motion = await c.post("/exports/glb", json=request_body()["scene"])
            assert scene_not_motion.status_code == 422

    asyncio.run(go())


def test_a_dropped_motion_and_the_viewer_page(queue: QueueConfig) -> None:
    _, motion = can_motion()

    async def go() -> None:
        async with client(queue) as c:
            resp = await c.post("/exports/glb", content=motion.model_dump_json(by_alias=True))
            assert resp.status_code == 200 and resp.headers["content-type"] == GLB
            assert len(Glb.load(resp.content).gltf.nodes) == 55 + 2 + len(motion.objects)
            page = await c.get("/viewer?job=" + "0" * 32)
            assert page.status_code == 200 and page.headers["content-type"].startswith("text/html"), page.text
            assert page.headers["cache-control"] == "no-cache" and "https://" not in page.text
            # one module, named with its content's version (the page's only script file)
            found = re.search(
                r'<script type="module" src="(/viewer/static/vendor/viewer\.bundle\.js\?v=(\w+))"', page.text
            )
            assert found, "the page does not load the versioned bundle"
            assert re.findall(r'src="([^"]+)"', page.text) == [found[1]]
            bundle = (STATIC / "vendor" / "viewer.bundle.js").read_bytes()
            assert found[2] == hashlib.sha256(bundle).hexdigest()[:12]
            assert (STATIC / "vendor" / "viewer.bundle.js").stat().st_mtime >= (STATIC / "viewer.js").stat().st_mtime, (
                "the bundle is older than viewer.js: run make setup-web (scripts/setup_web.sh)"
            )
            # gzip for a browser, the same bytes once decoded; a year of caching under ?v=
            gz = await c.get(found[1], headers={"Accept-Encoding": "gzip, deflate"})
            assert gz.status_code == 200 and gz.headers["content-encoding"] == "gzip"
            assert gz.headers["content-type"].startswith("text/javascript") and gz.headers["vary"] == "Accept-Encoding"
            assert "immutable" in gz.headers["cache-control"] and gz.content == bundle and b"favorViewer" in bundle
            assert int(gz.headers["content-length"]) < len(bundle) / 3
            plain = await c.get(found[1], headers={"Accept-Encoding": "identity"})
            assert "content-encoding" not in plain.headers and plain.content == bundle
            no_gzip = await c.get(found[1], headers={"Accept-Encoding": "gzip;q=0, br"})
            assert "content-encoding" not in no_gzip.headers
            again = await c.get(found[1], headers={"Accept-Encoding": "gzip", "If-None-Match": gz.headers["etag"]})
            assert again.status_code == 304 and again.content == b""
            raw = await c.get("/viewer/static/vendor/viewer.bundle.js.gz", headers={"Accept-Encoding": "gzip"})
            assert raw.headers["content-type"] == "application/gzip" and "content-encoding" not in raw.headers
            assert gzip.decompress(raw.content) == bundle
            # the source file (unversioned): revalidated, not cached for long
            js = await c.get("/viewer/static/viewer.js", headers={"Accept-Encoding": "gzip"})
            assert js.status_code == 200 and "favorViewer" in js.text and js.headers["cache-control"] == "no-cache"
            assert (await c.get("/viewer/static/../exports.py")).status_code == 404
            assert (
                await c.get("/viewer/static/vendor/nope.js", headers={"Accept-Encoding": "gzip"})
            ).status_code == 404

    asyncio.run(go())


def test_requests_that_arrive_together_share_one_conversion(queue: QueueConfig) -> None:
    app = create_app(GatewaySettings(redis_url=REDIS_URL, rate_limit_per_minute=0), queue)
    exports = app.state.exports
    calls: list[tuple[str, bool]] = []
    convert = exports.convert

    async def counted(motion_json: bytes, fmt: str, scene: Any, instruction: str, static: bool) -> bytes:
        calls.append((fmt, static))
        return await convert(motion_json, fmt, scene, instruction, static)

    exports.convert = counted

    async def go() -> None:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://gw") as c:
            jid = (await c.post("/rearrange", json=request_body())).json()["job_id"]
            await asyncio.to_thread(run_stages, queue)
            url = f"/jobs/{jid}/motion.glb?scene=true"
            answers = await asyncio.gather(*(c.get(url) for _ in range(4)))
            assert [a.status_code for a in answers] == [200] * 4
            assert len({a.content for a in answers}) == 1
            assert calls == [("glb", True)]
            assert (await c.get(url)).content == answers[0].content and len(calls) == 1  # the cache
            assert (await c.get(f"/jobs/{jid}/motion.glb")).status_code == 200 and len(calls) == 2

    asyncio.run(go())


def test_the_viewer_page_without_its_bundle_says_how_to_build_it(
    queue: QueueConfig, tmp_path: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name in ("viewer.html", "viewer.css"):
        (tmp_path / name).write_bytes((STATIC / name).read_bytes())
    monkeypatch.setattr("gateway.exports.STATIC", tmp_path)

    async def go() -> None:
        async with client(queue) as c:
            page = await c.get("/viewer")
            assert page.status_code == 503 and page.json()["type"].endswith("/viewer-not-built")
            assert "make setup-web" in page.json()["detail"]

    asyncio.run(go())


def _in_process(motion_json: bytes, fmt: str, static: bool = False, with_job: bool = True) -> bytes:
    """What the gateway answered before its exports went to the export worker: the library's
    conversion, called in-process with the job's scene and instruction."""
    from favor.export.formats import export_motion, motion_from_bytes
    from favor.schemas.scene import Scene

    scene = Scene.model_validate(request_body()["scene"]) if with_job else None
    motion = motion_from_bytes(motion_json)
    return export_motion(motion, fmt, scene, include_static=static, instruction=INSTRUCTION if with_job else "")


def test_a_gateway_process_serves_the_exports_without_importing_torch(queue: QueueConfig) -> None:
    """The gateway alone in a subprocess; the export worker (this process's thread) converts.  The
    files are byte for byte the in-process conversion's, and the same check, run with the
    conversion in the gateway's process (``--control``), does see torch."""
    app = create_app(GatewaySettings(redis_url=REDIS_URL, rate_limit_per_minute=0), queue)

    async def finished_job() -> tuple[str, bytes]:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://gw") as c:
            jid = (await c.post("/rearrange", json=request_body())).json()["job_id"]
            await asyncio.to_thread(run_stages, queue)
            return jid, (await c.get(f"/jobs/{jid}/motion")).content

    jid, motion_json = asyncio.run(finished_job())
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root / "shared"), str(root)])}

    def gateway_only(*extra: str) -> dict[str, Any]:
        cmd = [sys.executable, "-m", "tests.integration.gateway_only", queue.prefix, jid, *extra]
        proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        got: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
        return got

    got = gateway_only()
    assert got.pop("torch") is False, "the gateway imported torch"
    want = {
        "motion.glb": _in_process(motion_json, "glb"),
        "motion.glb?scene=true": _in_process(motion_json, "glb", static=True),
        "motion.npz": _in_process(motion_json, "npz"),
        "motion.bvh": _in_process(motion_json, "bvh"),
        "POST /exports/glb": _in_process(motion_json, "glb", with_job=False),
    }
    assert got == {k: [200, hashlib.sha256(v).hexdigest()] for k, v in want.items()}
    assert gateway_only("--control")["torch"] is True  # the check sees torch where it is imported


def test_export_jobs_are_deleted_once_served_and_a_missing_export_worker_is_a_503() -> None:
    cfg = new_queue()
    try:
        r = redis.Redis.from_url(REDIS_URL)
        app = create_app(GatewaySettings(redis_url=REDIS_URL, rate_limit_per_minute=0, export_timeout_s=0.5), cfg)
        _, motion = can_motion()

        async def go() -> None:
            async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://gw") as c:
                resp = await c.post("/exports/glb", content=motion.model_dump_json(by_alias=True))
                assert resp.status_code == 503 and resp.headers["retry-after"] == "5"
                assert resp.json()["type"].endswith("/export-unavailable") and "export service" in resp.json()["detail"]
                with ExportWorker(cfg):
                    bad = await c.post("/exports/glb", content=b"[1, 2]")
                    assert bad.status_code == 422 and bad.json()["type"].endswith("/invalid-motion")
                    assert bad.json()["instance"] == "/exports/glb" and "stage" not in bad.json()

        asyncio.run(go())
        # the job nobody collected waits for a worker under the short export TTL; the served ones are gone
        jobs = [k for k in r.scan_iter(f"{cfg.prefix}:job:*") if k.count(b":") == 2]
        assert len(jobs) == 1 and 0 < r.ttl(jobs[0]) <= 3600, jobs
        r.close()
    finally:
        drop_queue(cfg)
