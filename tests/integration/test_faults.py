"""Fault and load tests on real processes (slow): kill -9, Redis and gateway restarts, poison, 500 POSTs.

Each test keeps a ledger (:mod:`tests.integration.ledger`) — jobs the gateway accepted (enqueue),
stage commits seen in each job's event log (ack) and stored outputs — and checks that no accepted
job was lost or done twice.  These run the fake stages (cheap, every stage, any timing); the same
kill -9 on real keyframe and in-between workers computing a real job is in
tests/e2e/test_real_stages.py.
"""

from __future__ import annotations

import asyncio
import signal
from typing import cast

import httpx
import pytest

from tests.integration.fake_stages import reference
from tests.integration.ledger import STAGES, assert_exactly_once, ledger
from tests.integration.payloads import body, without_job_id
from tests.integration.stack import Stack, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.parametrize("stage", STAGES)
def test_kill_9_mid_stage_completes_once_with_the_undisturbed_result(stack: Stack, stage: str) -> None:
    b = body("slow=1.0 put the wine bottle on the table", seed=21)
    with stack.client() as c:
        job = stack.submit(c, b)
        stack.wait_stage_running(c, job["job_id"], stage)
        old = stack.kill(stage)
        stack.wait_restarted(stage, old)
        st = stack.wait_done(c, job["job_id"], timeout=60)
        assert st["status"] == "succeeded", st
        assert st["stages"][stage]["attempts"] == 2
        motion = c.get(job["motion_url"]).json()
    assert without_job_id(motion) == without_job_id(reference(b)["inbetween"])
    assert_exactly_once(ledger(stack, [job["job_id"]]))


def test_gateway_restart_loses_no_job(stack: Stack) -> None:
    with stack.client() as c:
        before = [stack.submit(c, body("slow=0.2 put it on the table", seed=i))["job_id"] for i in range(5)]
        old = stack.kill("gateway")
        stack.wait_restarted("gateway", old)
        after = [stack.submit(c, body(seed=100 + i))["job_id"] for i in range(5)]
        for job in before + after:
            assert stack.wait_done(c, job)["status"] == "succeeded"
    assert_exactly_once(ledger(stack, before + after))


def test_redis_restart_with_jobs_in_flight_loses_none(stack: Stack) -> None:
    with stack.client() as c:
        jobs = [stack.submit(c, body("slow=0.3 put it on the table", seed=200 + i))["job_id"] for i in range(8)]
        stack.wait_stage_running(c, jobs[0], "grounding")
        old = stack.kill("redis", sig=signal.SIGTERM)  # a clean restart; the AOF is fsynced on shutdown
        stack.wait_restarted("redis", old)
        for job in jobs:
            assert stack.wait_done(c, job, timeout=90)["status"] == "succeeded"
    assert_exactly_once(ledger(stack, jobs))


def test_500_concurrent_posts_all_complete_none_lost_or_duplicated(stack: Stack) -> None:
    async def post_all() -> list[str]:
        limits = httpx.Limits(max_connections=64)
        async with httpx.AsyncClient(base_url=stack.url, timeout=60, limits=limits) as c:

            async def one(i: int) -> str:
                resp = await c.post("/rearrange", json=body(seed=1000 + i))
                assert resp.status_code == 202, resp.text
                return str(resp.json()["job_id"])

            return await asyncio.gather(*(one(i) for i in range(500)))

    accepted = asyncio.run(post_all())
    assert len(set(accepted)) == 500
    with stack.client() as c:
        wait_for(lambda: all(_ended(stack, c, j) for j in accepted[-20:]), 240, "the last jobs", poll=0.5)
        for job in accepted:
            assert stack.wait_done(c, job, timeout=120)["status"] == "succeeded"
    assert_exactly_once(ledger(stack, accepted))
    r = stack.redis()
    created = sum(1 for k in r.scan_iter("favor:job:*", count=1000) if k.count(b":") == 2)
    r.close()
    assert created >= 500  # every accepted job has a record (none dropped); earlier tests add their own


def _ended(stack: Stack, c: httpx.Client, job: str) -> bool:
    st = stack.status(c, job)
    return bool(st and st["status"] in ("succeeded", "failed"))


def test_poison_payload_goes_to_dead_letter_and_fails_the_job(stack: Stack) -> None:
    with stack.client() as c:
        job = stack.submit(c, body("poison=keyframe put it on the table", seed=31))
        st = stack.wait_done(c, job["job_id"], timeout=120)
        assert st["status"] == "failed"
        assert st["stages"]["keyframe"]["status"] == "failed" and st["stages"]["keyframe"]["attempts"] == 3
        assert st["error"]["type"].endswith("/stage-failed") and "keyframe" in st["error"]["detail"]
        resp = c.get(job["motion_url"])
        assert resp.headers["content-type"].startswith("application/problem+json")
        # the stack still serves other jobs
        ok = stack.submit(c, body(seed=32))
        assert stack.wait_done(c, ok["job_id"], timeout=60)["status"] == "succeeded"
    r = stack.redis()
    entries = cast(list[tuple[bytes, dict[bytes, bytes]]], r.xrange("favor:dead-letter"))
    dead = [{k.decode(): v.decode() for k, v in f.items()} for _, f in entries]
    r.close()
    assert [d["job_id"] for d in dead] == [job["job_id"]] and dead[0]["stage"] == "keyframe"
