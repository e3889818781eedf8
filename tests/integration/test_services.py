"""The stack as processes (through the ``make up`` runner): a job end to end, restarts, duplicates."""

from __future__ import annotations

import json

import pytest

from favor.schemas.validate import motion_from_obj
from tests.integration.fake_stages import reference
from tests.integration.payloads import body, without_job_id
from tests.integration.stack import Stack, wait_for

pytestmark = pytest.mark.integration


def test_a_job_runs_through_every_service_and_matches_the_in_process_run(stack: Stack) -> None:
    with stack.client() as c:
        job = stack.submit(c, body(seed=11))
        st = stack.wait_done(c, job["job_id"])
        assert st["status"] == "succeeded", st
        assert [s["attempts"] for s in st["stages"].values()] == [1, 1, 1]
        motion = c.get(job["motion_url"]).json()
    motion_from_obj(motion)  # a valid favor.motion/v1 document
    assert motion["job_id"] == job["job_id"]
    assert without_job_id(motion) == without_job_id(reference(body(seed=11))["inbetween"])


def test_a_jobs_exports_are_converted_by_the_export_worker_process(stack: Stack) -> None:
    """The gateway process hands each conversion to the export service (the real export stage)."""
    with stack.client() as c:
        job = stack.submit(c, body(seed=12))
        assert stack.wait_done(c, job["job_id"])["status"] == "succeeded"
        motion = c.get(job["motion_url"])
        bvh = c.get(f"{job['motion_url']}.bvh")
        assert bvh.status_code == 200 and bvh.content.startswith(b"HIERARCHY"), bvh.text[:500]
        glb = c.get(f"{job['motion_url']}.glb")
        assert glb.status_code == 200 and glb.content[:4] == b"glTF"
        dropped = c.post("/exports/glb", content=motion.content)
        assert dropped.status_code == 200 and dropped.content[:4] == b"glTF"
    assert '"stage": "export"' in stack.log("export-1") or '"stage":"export"' in stack.log("export-1")


def test_one_pid_file_per_replica_named_after_service_and_replica(stack: Stack) -> None:
    names = sorted(p.stem for p in stack.run_dir.glob("*-*.pid"))
    assert names == ["export-1", "gateway-1", "grounding-1", "inbetween-1", "ingest-1", "keyframe-1", "redis-1"]


def test_workers_log_json_with_the_job_id(stack: Stack) -> None:
    with stack.client() as c:
        job = stack.submit(c, body(seed=12))
        stack.wait_done(c, job["job_id"])
    lines = [json.loads(line) for line in stack.log("keyframe-1").splitlines() if line.startswith("{")]
    mine = [entry for entry in lines if entry.get("job_id") == job["job_id"]]
    assert mine and all(e["service"] == "keyframe-worker" and e["stage"] == "keyframe" for e in mine)


def test_a_user_error_fails_the_job_with_its_problem(stack: Stack) -> None:
    with stack.client() as c:
        job = stack.submit(c, body("put the missing thing away"))
        st = stack.wait_done(c, job["job_id"])
        assert st["status"] == "failed" and st["error"]["type"].endswith("/object-not-found")
        resp = c.get(job["motion_url"])
        assert resp.status_code == 422 and resp.headers["content-type"].startswith("application/problem+json")


def test_forced_double_delivery_gives_one_result(stack: Stack) -> None:
    with stack.client() as c:
        job = stack.submit(c, body(seed=13))
        stack.wait_done(c, job["job_id"])
        r = stack.redis()
        before = r.get(f"favor:job:{job['job_id']}:out:keyframe")
        r.xadd("favor:stream:keyframe", {"job_id": job["job_id"]})
        r.xadd("favor:stream:grounding", {"job_id": job["job_id"]})
        wait_for(
            lambda: (
                r.xpending("favor:stream:keyframe", "keyframe-svc")["pending"] == 0
                and (r.xinfo_groups("favor:stream:keyframe")[0]["lag"] or 0) == 0
            ),
            10,
            "duplicate to be acked",
        )
        assert r.get(f"favor:job:{job['job_id']}:out:keyframe") == before
        events = [json.loads(f[b"data"]) for _, f in r.xrange(f"favor:job:{job['job_id']}:events")]
        done = [e for e in events if e["stages"]["keyframe"]["status"] == "succeeded"]
        first = next(i for i, e in enumerate(events) if e["stages"]["keyframe"]["status"] == "succeeded")
        assert len(done) == len(events) - first  # it became succeeded once and never changed again
        st = stack.status(c, job["job_id"])
        assert st["status"] == "succeeded" and st["stages"]["keyframe"]["attempts"] == 1
        r.close()


def test_a_worker_that_dies_is_restarted_by_the_runner(stack: Stack) -> None:
    old = stack.kill("inbetween")
    new = stack.wait_restarted("inbetween", old)
    assert new != old
    with stack.client() as c:
        job = stack.submit(c, body(seed=14))
        assert stack.wait_done(c, job["job_id"])["status"] == "succeeded"


def test_gateway_metrics_show_stream_lag_and_stage_latency(stack: Stack) -> None:
    with stack.client() as c:
        text = c.get("/metrics").text
    for stage in ("grounding", "keyframe", "inbetween"):
        assert f'favor_stream_lag{{stage="{stage}"}}' in text
        assert f'favor_stage_seconds_count{{stage="{stage}"}}' in text
