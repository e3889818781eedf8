"""Capture ingest as processes (through the ``make up`` runner, with the fake ingest stage): the
gateway's capture routes, the ingest worker on its own stream, its health, logs and restarts."""

from __future__ import annotations

import io
import json
import re
import signal
from typing import Any

import httpx
import numpy as np
import pytest

from tests.integration.fake_stages import FAKE_CAPTURE
from tests.integration.stack import Stack, wait_for

pytestmark = pytest.mark.integration


def post_capture(c: httpx.Client, data: bytes, name: str = "walk.c3d", **options: Any) -> dict[str, Any]:
    files = {
        "file": (name, data, "application/octet-stream"),
        "options": (None, json.dumps(options), "application/json"),
    }
    resp = c.post("/captures", files=files)
    assert resp.status_code == 202, resp.text
    body: dict[str, Any] = resp.json()
    return body


def wait_capture(stack: Stack, c: httpx.Client, capture_id: str, timeout: float = 60) -> dict[str, Any]:
    def done() -> dict[str, Any] | None:
        resp = c.get(f"/captures/{capture_id}")
        st: dict[str, Any] = resp.json()
        return st if resp.status_code == 200 and st["status"] in ("succeeded", "failed") else None

    return wait_for(done, timeout, f"capture {capture_id} to end", poll=0.1)


def test_a_capture_runs_through_the_ingest_worker(stack: Stack) -> None:
    with stack.client() as c:
        acc = post_capture(c, FAKE_CAPTURE + b" frames=9", fps=50, name="trial_07")
        st = wait_capture(stack, c, acc["capture_id"])
        assert st["status"] == "succeeded", st
        assert st["report"]["sequence"] == "trial_07" and st["report"]["frames"] == 9
        assert st["job"]["stages"]["ingest"]["attempts"] == 1
        seq = c.get(acc["sequence_url"])
        assert seq.status_code == 200 and 'filename="trial_07.npz"' in seq.headers["content-disposition"]
        with np.load(io.BytesIO(seq.content), allow_pickle=False) as z:
            assert z["poses"].shape == (9, 165) and float(z["mocap_framerate"]) == 50.0
        assert c.get(acc["motion_url"]).json()["num_frames"] == 9
    r = stack.redis()
    try:
        assert r.hget(f"favor:job:{acc['capture_id']}", "pipeline") == b"ingest"
        assert not r.exists(f"favor:job:{acc['capture_id']}:payload")  # dropped when the job ended
        # the rearrange streams never saw it
        assert all(r.xlen(f"favor:stream:{s}") == 0 for s in ("grounding",) if r.exists(f"favor:stream:{s}"))
    finally:
        r.close()


def test_not_a_capture_fails_with_the_stages_invalid_capture_problem(stack: Stack) -> None:
    with stack.client() as c:
        acc = post_capture(c, b"<html>not a capture</html>", "page.c3d")
        st = wait_capture(stack, c, acc["capture_id"])
        assert st["status"] == "failed" and st["error"]["type"].endswith("/invalid-capture")
        assert st["job"]["stages"]["ingest"]["attempts"] == 1  # a user error: not retried
        resp = c.get(acc["sequence_url"])
        assert resp.status_code == 422 and resp.headers["content-type"].startswith("application/problem+json")


def test_the_ingest_worker_logs_json_with_the_job_id_and_serves_health(stack: Stack) -> None:
    with stack.client() as c:
        acc = post_capture(c, FAKE_CAPTURE + b" frames=3")
        wait_capture(stack, c, acc["capture_id"])
    lines = [json.loads(line) for line in stack.log("ingest-1").splitlines() if line.startswith("{")]
    mine = [e for e in lines if e.get("job_id") == acc["capture_id"]]
    assert mine and all(e["service"] == "ingest-worker" and e["stage"] == "ingest" for e in mine)
    port = next(
        int(m.group(1)) for e in lines if (m := re.search(r"health on port (\d+)", e.get("message", e.get("msg", ""))))
    )
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=5) as h:
        assert h.get("/healthz").status_code == 200 and h.get("/readyz").status_code == 200
        assert "favor_worker_entries" in h.get("/metrics").text


@pytest.mark.slow
def test_an_ingest_worker_killed_mid_stage_is_restarted_and_the_capture_still_succeeds(stack: Stack) -> None:
    with stack.client() as c:
        acc = post_capture(c, FAKE_CAPTURE + b" frames=4 slow=2")
        stack.wait_stage_running(c, acc["capture_id"], "ingest")
        old = stack.kill("ingest", sig=signal.SIGKILL)
        stack.wait_restarted("ingest", old)
        st = wait_capture(stack, c, acc["capture_id"], timeout=90)
        assert st["status"] == "succeeded" and st["job"]["stages"]["ingest"]["attempts"] == 2
        assert st["report"]["frames"] == 4


@pytest.mark.slow
def test_a_redis_restart_with_captures_queued_keeps_their_files(stack: Stack) -> None:
    with stack.client() as c:
        ids = [post_capture(c, FAKE_CAPTURE + f" frames={5 + i} slow=0.3".encode())["capture_id"] for i in range(4)]
        stack.wait_stage_running(c, ids[0], "ingest")
        old = stack.kill("redis", sig=signal.SIGTERM)  # a clean restart; the AOF is fsynced on shutdown
        stack.wait_restarted("redis", old)
        for i, cid in enumerate(ids):
            st = wait_capture(stack, c, cid, timeout=90)
            assert st["status"] == "succeeded" and st["report"]["frames"] == 5 + i, st
