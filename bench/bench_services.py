"""Service benchmark: end-to-end latency, throughput per replica count, queue+gateway overhead.

    .venv/bin/python bench/bench_services.py [--jobs 200] [--out bench/services.json]

Runs the real stack through scripts/localrun.py (own Redis on a free port, loopback only) with the
fake stages of tests/integration/fake_stages.py, so it measures the services, not the science:

- latency p50/p95 (POST → the SSE event that says succeeded) at 1, 4 and 16 concurrent clients;
- throughput (jobs/s) with 1 and 2 replicas per stage, each stage sleeping ``--stage-ms``;
- overhead per job: end-to-end latency with instant stages minus the same stage functions
  called in-process (target ≤ 5 ms in total).
Every loop is bounded by a job count and a deadline.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from tests.integration.fake_stages import reference
from tests.integration.payloads import body
from tests.integration.stack import Stack


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))]


async def one_job(c: httpx.AsyncClient, b: dict[str, Any]) -> float:
    t0 = time.perf_counter()
    resp = await c.post("/rearrange", json=b)
    resp.raise_for_status()
    job = resp.json()
    async with c.stream("GET", f"/jobs/{job['job_id']}/events") as events:
        async for line in events.aiter_lines():
            if line.startswith("data: ") and json.loads(line[6:])["status"] in ("succeeded", "failed"):
                break
    return time.perf_counter() - t0


async def run_load(url: str, clients: int, jobs: int, instruction: str, deadline_s: float) -> tuple[list[float], float]:
    latencies: list[float] = []
    queue: asyncio.Queue[int] = asyncio.Queue()
    for i in range(jobs):
        queue.put_nowait(i)
    stop = time.monotonic() + deadline_s

    async with httpx.AsyncClient(base_url=url, timeout=60, limits=httpx.Limits(max_connections=clients * 2)) as c:

        async def client() -> None:
            while time.monotonic() < stop:
                try:
                    i = queue.get_nowait()
                except asyncio.QueueEmpty:
                    return
                latencies.append(await one_job(c, body(instruction, seed=i)))

        t0 = time.perf_counter()
        await asyncio.gather(*(client() for _ in range(clients)))
        wall = time.perf_counter() - t0
    return latencies, wall


def in_process_ms(n: int = 200) -> float:
    reference(body(seed=0))  # warm imports
    t0 = time.perf_counter()
    for i in range(n):
        reference(body(seed=i))
    return (time.perf_counter() - t0) / n * 1000


def with_stack(scale: dict[str, int], fn: Any) -> Any:
    with tempfile.TemporaryDirectory() as d:
        stack = Stack(Path(d), scale=scale, FAVOR_QUEUE_BLOCK_MS="1000")
        stack.up()
        try:
            return fn(stack)
        finally:
            stack.down()


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--jobs", type=int, default=200, help="jobs per measurement")
    p.add_argument("--stage-ms", type=float, default=50.0, help="sleep per stage in the throughput runs")
    p.add_argument("--out", type=Path)
    args = p.parse_args()
    report: dict[str, Any] = {"jobs_per_run": args.jobs}
    base_ms = in_process_ms()
    report["in_process_stage_ms_per_job"] = round(base_ms, 3)

    def latency_runs(stack: Stack) -> dict[str, Any]:
        out: dict[str, Any] = {}
        asyncio.run(run_load(stack.url, 1, 20, "put it on the table", 60))  # warm-up
        for clients in (1, 4, 16):
            lat, wall = asyncio.run(run_load(stack.url, clients, args.jobs, "put it on the table", 300))
            out[f"clients_{clients}"] = {
                "p50_ms": round(pct(lat, 0.5) * 1000, 2),
                "p95_ms": round(pct(lat, 0.95) * 1000, 2),
                "jobs_per_s": round(len(lat) / wall, 1),
                "n": len(lat),
            }
        return out

    report["latency_instant_stages"] = with_stack({}, latency_runs)
    one = report["latency_instant_stages"]["clients_1"]
    report["overhead_ms_per_job"] = {"p50": round(one["p50_ms"] - base_ms, 2), "target": 5.0}

    slow = f"slow={args.stage_ms / 1000:.3f} put it on the table"
    for replicas in (1, 2):
        scale = {s: replicas for s in ("grounding", "keyframe", "inbetween")}

        def throughput(stack: Stack) -> dict[str, Any]:
            lat, wall = asyncio.run(run_load(stack.url, 16, args.jobs, slow, 300))
            return {
                "jobs_per_s": round(len(lat) / wall, 2),
                "p50_ms": round(pct(lat, 0.5) * 1000, 1),
                "p95_ms": round(pct(lat, 0.95) * 1000, 1),
                "n": len(lat),
            }

        report[f"throughput_{replicas}_replica_per_stage_{int(args.stage_ms)}ms_stages"] = with_stack(scale, throughput)
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
