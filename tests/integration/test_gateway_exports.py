"""The gateway's export routes and viewer page (issue 17) in-process over ASGI, on a real Redis."""

from __future__ import annotations

import asyncio
import io
import json
from typing import Any

import httpx
import numpy as np
import pytest

from favor.queue import QueueConfig
from gateway.app import create_app
from gateway.settings import GatewaySettings
from tests.integration.export_jobs import INSTRUCTION, REDIS_URL, drop_queue, new_queue, request_body, run_stages
from tests.unit.export_case import can_motion
from tests.unit.gltf_reading import Glb

pytestmark = pytest.mark.integration
GLB = "model/gltf-binary"


@pytest.fixture
def queue() -> Any:
    cfg = new_queue()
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
            assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
            assert "/viewer/static/viewer.js" in page.text and "https://" not in page.text
            js = await c.get("/viewer/static/viewer.js")
            assert js.status_code == 200 and "favorViewer" in js.text
            three = await c.get("/viewer/static/vendor/three/three.module.js")
            assert three.status_code == 200, "three.js is not vendored: run make setup (scripts/setup_web.sh)"
            assert (await c.get("/viewer/static/../exports.py")).status_code == 404

    asyncio.run(go())
