"""Worker processes on their own: refusing a missing stage, SIGTERM, settings, health."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
import uuid

import httpx
import pytest
import redis

from favor import pipeline
from favor.queue import QueueConfig
from services.runtime import EX_CONFIG, load_stage
from tests.integration.job_store import JobStore
from tests.integration.payloads import body
from tests.integration.stack import ROOT, free_port, wait_for

pytestmark = pytest.mark.integration

REDIS_URL = "redis://127.0.0.1:6379/14"


def test_a_worker_for_a_stage_this_build_lacks_refuses_to_start(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(pipeline, "STAGES", {})
    monkeypatch.setattr(pipeline, "_loaded", True)
    with caplog.at_level(logging.ERROR), pytest.raises(SystemExit) as exit_info:
        load_stage("keyframe", [])
    assert exit_info.value.code == EX_CONFIG
    assert "the keyframe stage is not part of this build" in caplog.text
    assert "stages this build runs: none" in caplog.text


@pytest.mark.skipif("inbetween" in pipeline.stage_names(), reason="this build has the inbetween stage")
def test_the_worker_process_exits_78_with_a_clear_message() -> None:
    env = {**os.environ, "FAVOR_INBETWEEN_HEALTH_PORT": "0", "FAVOR_REDIS_URL": REDIS_URL}
    env.pop("FAVOR_INBETWEEN_STAGE_MODULES", None)
    proc = subprocess.run(
        [sys.executable, "-m", "services.inbetween.app"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == EX_CONFIG
    assert "the inbetween stage is not part of this build" in proc.stderr


def test_invalid_settings_fail_at_start_with_the_valid_choices() -> None:
    env = {**os.environ, "FAVOR_GROUNDING_LOG_LEVEL": "LOUD", "FAVOR_GROUNDING_STAGE_MODULES": ""}
    proc = subprocess.run(
        [sys.executable, "-m", "services.grounding.app"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode != 0
    assert "log_level" in proc.stderr and "DEBUG|INFO|WARNING|ERROR" in proc.stderr


def test_a_required_capability_that_is_missing_stops_the_worker_with_78_and_says_why() -> None:
    env = {**os.environ, "FAVOR_GROUNDING_HEALTH_PORT": "0", "FAVOR_REDIS_URL": REDIS_URL}
    env["FAVOR_GROUNDING_REQUIRE"] = "renderer,detector"
    env.pop("FAVOR_DETECT_OWLVIT_MODEL", None)  # no OWL-ViT model: the detector is missing
    env.pop("FAVOR_GROUNDING_STAGE_MODULES", None)
    proc = subprocess.run(
        [sys.executable, "-m", "services.grounding.app"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == EX_CONFIG, proc.stderr[-2000:]
    assert '"msg": "capabilities: renderer ' in proc.stderr  # logged at start, each with its detail
    assert "required capabilities missing" in proc.stderr and "detector: OWL-ViT" in proc.stderr
    env["FAVOR_GROUNDING_REQUIRE"] = "telepathy"
    proc = subprocess.run(
        [sys.executable, "-m", "services.grounding.app"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode != 0 and "unknown capabilities telepathy" in proc.stderr


def test_sigterm_lets_the_running_stage_finish_then_exits_0() -> None:
    prefix = f"w{uuid.uuid4().hex[:8]}"
    r = redis.Redis.from_url(REDIS_URL)
    store = JobStore(r, QueueConfig(prefix=prefix))
    health = free_port()
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "shared")]),  # this checkout's library first
        "FAVOR_REDIS_URL": REDIS_URL,
        "FAVOR_QUEUE_PREFIX": prefix,
        "FAVOR_QUEUE_BLOCK_MS": "100",
        "FAVOR_GROUNDING_HEALTH_PORT": str(health),
        "FAVOR_GROUNDING_STAGE_MODULES": "tests.integration.fake_stage_plugin",
        "FAVOR_REPLICA_NAME": "g-1",
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.grounding.app"], cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True
    )
    try:
        url = f"http://127.0.0.1:{health}"
        wait_for(lambda: _ok(f"{url}/readyz"), 90, "worker health")  # a cold start imports torch
        assert "favor_worker_entries" in httpx.get(f"{url}/metrics").text
        # the grounding's optional pieces, as probed at start
        caps = httpx.get(f"{url}/readyz").json()["capabilities"]
        assert set(caps) == {"renderer", "embeddings", "detector"}
        assert all(isinstance(c["available"], bool) and c["detail"] for c in caps.values())
        job = store.create(body("slow=1.5 put the bottle on the table"), ["grounding"]).job_id
        wait_for(lambda: store.status(job).stages["grounding"].status == "running", 20, "stage to start")
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        assert time.monotonic() - t0 > 0.8  # it waited for the stage instead of dying mid-way
        st = store.status(job)
        assert st.status == "succeeded" and st.stages["grounding"].attempts == 1
    finally:
        if proc.poll() is None:
            proc.kill()
        for key in r.scan_iter(f"{prefix}:*"):
            r.delete(key)
        r.close()


def _ok(url: str) -> bool:
    try:
        return httpx.get(url, timeout=1).status_code == 200
    except httpx.TransportError:
        return False
