"""A client's view: submit, follow the events (resuming with Last-Event-ID), fetch the motion."""

from __future__ import annotations

import json
from typing import Any

import httpx
import pytest

from favor.schemas.validate import motion_from_obj
from tests.integration.payloads import body
from tests.integration.stack import Stack

pytestmark = pytest.mark.e2e


def read_events(
    c: httpx.Client, path: str, last: str | None = None, stop_after: int | None = None
) -> list[dict[str, Any]]:
    headers = {"Last-Event-ID": last} if last else {}
    events: list[dict[str, Any]] = []
    with c.stream("GET", path, headers=headers, timeout=30) as resp:
        assert resp.status_code == 200 and resp.headers["content-type"].startswith("text/event-stream")
        current: dict[str, Any] = {}
        for line in resp.iter_lines():
            if line.startswith("id: "):
                current["id"] = line[4:]
            elif line.startswith("event: "):
                current["event"] = line[7:]
            elif line.startswith("data: "):
                current["data"] = json.loads(line[6:])
            elif not line and "data" in current:
                events.append(current)
                current = {}
                if stop_after is not None and len(events) >= stop_after:
                    break  # the client drops the connection mid-job
    return events


def test_submit_follow_resume_and_fetch(stack: Stack) -> None:
    with stack.client() as c:
        job = stack.submit(c, body("slow=0.3 please put the wine bottle on the table", seed=5))
        events_url = f"/jobs/{job['job_id']}/events"
        first = read_events(c, events_url, stop_after=2)
        assert [e["event"] for e in first] == ["status", "status"]
        assert first[0]["data"]["status"] == "queued"
        rest = read_events(c, events_url, last=first[-1]["id"])
        assert rest[-1]["data"]["status"] == "succeeded"
        ids = [e["id"] for e in first + rest]
        assert len(ids) == len(set(ids)) == 7  # queued, then running and done per stage, no repeats
        everything = read_events(c, events_url)
        assert [e["id"] for e in everything] == ids
        st = c.get(job["status_url"]).json()
        assert st == rest[-1]["data"]
        motion = c.get(job["motion_url"])
        assert motion.status_code == 200 and motion.headers["content-type"].startswith("application/json")
        m = motion_from_obj(motion.json())
        assert m.job_id == job["job_id"] and m.fps == 30
        assert [e.type for e in m.events] == ["grasp", "release"]


def test_motion_is_409_while_running_and_a_retried_post_is_the_same_job(stack: Stack) -> None:
    with stack.client() as c:
        b = body("slow=0.5 put the bottle on the table", seed=6)
        first = c.post("/rearrange", json=b, headers={"Idempotency-Key": "client-retry-1"})
        again = c.post("/rearrange", json=b, headers={"Idempotency-Key": "client-retry-1"})
        assert first.status_code == again.status_code == 202
        assert first.json() == again.json() and first.headers["location"] == again.headers["location"]
        busy = c.get(first.json()["motion_url"])
        assert busy.status_code == 409 and busy.json()["type"].endswith("/job-not-finished")
        assert stack.wait_done(c, first.json()["job_id"])["status"] == "succeeded"
        assert c.get(first.json()["motion_url"]).status_code == 200


def test_problem_bodies_for_bad_input(stack: Stack) -> None:
    with stack.client() as c:
        b = body()
        b["scene"]["objects"][0]["rotation"] = [2, 0, 0, 0]
        resp = c.post("/rearrange", json=b)
        assert resp.status_code == 422 and resp.headers["content-type"].startswith("application/problem+json")
        assert resp.json()["errors"][0]["loc"] == "scene.objects.0.rotation"
        assert c.get("/jobs/ffffffffffffffffffffffffffffffff").status_code == 404
        assert c.get("/readyz").json() == {"status": "ready"}
