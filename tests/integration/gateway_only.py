"""Run in a process of its own by ``test_gateway_exports``: the gateway app alone (no stage, no
export worker in this process) answers a finished job's exports over ASGI, then says whether
torch was imported.

    python -m tests.integration.gateway_only PREFIX JOB_ID [--control]

Prints one JSON line: each export's status and SHA-256, and ``torch`` (``"torch" in sys.modules``).
``--control`` also converts the motion in this process, as the gateway did before its exports
went to the export worker, so the test can show that the check notices torch when it is there.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import os
import sys

import httpx

from favor.queue import QueueConfig
from gateway.app import create_app
from gateway.settings import GatewaySettings

# export_jobs' URL, not imported from it: that module synthesizes motions (torch)
REDIS_URL = os.environ.get("FAVOR_TEST_GATEWAY_REDIS_URL", "redis://127.0.0.1:6379/12")

PATHS = ("motion.glb", "motion.glb?scene=true", "motion.npz", "motion.bvh")


async def answers(prefix: str, job_id: str, control: bool) -> dict[str, object]:
    queue = QueueConfig(prefix=prefix, block_ms=20, lease_s=5, retry_backoff_s=0)
    app = create_app(GatewaySettings(redis_url=REDIS_URL, rate_limit_per_minute=0, export_timeout_s=60), queue)
    out: dict[str, object] = {}
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://gw") as c:
        motion = await c.get(f"/jobs/{job_id}/motion")
        for path in PATHS:
            resp = await c.get(f"/jobs/{job_id}/{path}")
            out[path] = [resp.status_code, hashlib.sha256(resp.content).hexdigest()]
        dropped = await c.post("/exports/glb", content=motion.content)
        out["POST /exports/glb"] = [dropped.status_code, hashlib.sha256(dropped.content).hexdigest()]
    if control:
        from favor.export.formats import export_motion, motion_from_bytes

        export_motion(motion_from_bytes(motion.content), "glb")
    out["torch"] = "torch" in sys.modules
    return out


if __name__ == "__main__":
    print(json.dumps(asyncio.run(answers(sys.argv[1], sys.argv[2], "--control" in sys.argv[3:]))))
