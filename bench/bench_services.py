"""Service benchmark: end-to-end latency, throughput per replica count, queue+gateway overhead.

    .venv/bin/python bench/bench_services.py [--jobs 200] [--out bench/services.json]

Runs the real stack through scripts/localrun.py (own Redis on a free port, loopback only) with the
fake stages of tests/integration/fake_stages.py, so it measures the services, not the science:

- latency p50/p95 (POST → the SSE event that says succeeded) at 1, 4 and 16 concurrent clients;
- throughput (jobs/s) with 1 and 2 replicas per stage, each stage sleeping ``--stage-ms``;
- overhead per job: end-to-end latency with instant stages minus the same stage functions
  called in-process (target ≤ 5 ms in total).

``--overhead-only --variant before=/path/to/other/checkout`` measures only the overhead, for this
checkout and each variant side by side: every stack is up at once and they take turns, a batch of
sequential jobs each per round (medians and ratios, because the machine is shared and noisy).  A
variant is ``NAME=ROOT[:EXTRA_PYTHONPATH...]`` (e.g. a folder with uvloop/httptools/hiredis).
Every loop is bounded by a job count and a deadline.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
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


def parse_variant(text: str) -> tuple[str, Path, tuple[str, ...]]:
    name, _, rest = text.partition("=")
    root, *extra = rest.split(":")
    if not name or not root or not (Path(root) / "scripts" / "localrun.py").exists():
        raise SystemExit(f"bad --variant {text!r}: use NAME=ROOT[:EXTRA_PYTHONPATH...] with ROOT a checkout")
    return name, Path(root).resolve(), tuple(str(Path(p).resolve()) for p in extra)


def overhead_side_by_side(variants: list[tuple[str, Path, tuple[str, ...]]], rounds: int, batch: int) -> dict[str, Any]:
    """Per variant: 1-client latency of instant-stage jobs, the POST alone and the overhead over the
    in-process stage time, with every stack up at once and the stacks taking turns per round."""
    body_ = "put it on the table"
    stacks: dict[str, Stack] = {}
    with tempfile.TemporaryDirectory() as d:
        try:
            for name, root, extra in variants:
                stacks[name] = Stack(Path(d) / name, root=root, pythonpath=extra, FAVOR_QUEUE_BLOCK_MS="1000").up()
            for s in stacks.values():
                asyncio.run(run_load(s.url, 1, 20, body_, 60))  # warm-up
            cpu: dict[str, dict[str, float]] = {n: {} for n in stacks}
            lat: dict[str, list[float]] = {n: [] for n in stacks}
            post: dict[str, list[float]] = {n: [] for n in stacks}
            base: list[float] = []
            per_round: dict[str, list[float]] = {n: [] for n in stacks}
            for _ in range(rounds):
                base.append(in_process_ms(batch))
                for n, s in stacks.items():
                    cpu0 = cpu_seconds(s)
                    got, posts = asyncio.run(sequential(s.url, batch, body_))
                    for proc, sec in cpu_seconds(s).items():
                        cpu[n][proc] = cpu[n].get(proc, 0.0) + sec - cpu0.get(proc, sec)
                    lat[n] += got
                    post[n] += posts
                    per_round[n].append(pct(got, 0.5) * 1000 - base[-1])
        finally:
            for s in stacks.values():
                s.down()
    base_ms = pct(base, 0.5)
    out: dict[str, Any] = {"in_process_stage_ms_per_job": round(base_ms, 3), "jobs_per_variant": rounds * batch}
    for n in stacks:
        out[n] = {
            "e2e_p50_ms": round(pct(lat[n], 0.5) * 1000, 2),
            "post_p50_ms": round(pct(post[n], 0.5) * 1000, 2),
            "overhead_p50_ms": round(pct(lat[n], 0.5) * 1000 - base_ms, 2),
            "overhead_median_of_rounds_ms": round(pct(per_round[n], 0.5), 2),
            # CPU time the stack's processes spent per job: what contention on a shared machine
            # blurs in the latencies (waiting for a core) does not show up here
            "cpu_ms_per_job": {k: round(v / len(lat[n]) * 1000, 3) for k, v in sorted(cpu[n].items())},
            "cpu_ms_per_job_total": round(sum(cpu[n].values()) / len(lat[n]) * 1000, 3),
        }
    first = next(iter(stacks))
    for n in list(stacks)[1:]:
        ratios = [b / a for a, b in zip(per_round[first], per_round[n], strict=True) if a > 0]
        out[n][f"overhead_ratio_to_{first}_median_of_rounds"] = round(pct(ratios, 0.5), 3)
        if out[first]["cpu_ms_per_job_total"] > 0:
            out[n][f"cpu_ratio_to_{first}"] = round(
                out[n]["cpu_ms_per_job_total"] / out[first]["cpu_ms_per_job_total"], 3
            )
    return out


def cpu_seconds(stack: Stack) -> dict[str, float]:
    """User + system CPU seconds of each of the stack's processes (from their pid files)."""
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for pidfile in stack.run_dir.glob("*-*.pid"):
        try:
            fields = Path(f"/proc/{int(pidfile.read_text())}/stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, ValueError):
            continue
        out[pidfile.stem] = (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    return out


async def sequential(url: str, n: int, instruction: str) -> tuple[list[float], list[float]]:
    """``n`` jobs one after another: (POST → succeeded event, POST alone), in seconds."""
    totals, posts = [], []
    async with httpx.AsyncClient(base_url=url, timeout=60) as c:
        for i in range(n):
            b = body(instruction, seed=i)
            t0 = time.perf_counter()
            resp = await c.post("/rearrange", json=b)
            posts.append(time.perf_counter() - t0)
            resp.raise_for_status()
            async with c.stream("GET", f"/jobs/{resp.json()['job_id']}/events") as events:
                async for line in events.aiter_lines():
                    if line.startswith("data: ") and json.loads(line[6:])["status"] in ("succeeded", "failed"):
                        break
            totals.append(time.perf_counter() - t0)
    return totals, posts


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--jobs", type=int, default=200, help="jobs per measurement")
    p.add_argument("--stage-ms", type=float, default=50.0, help="sleep per stage in the throughput runs")
    p.add_argument("--out", type=Path)
    p.add_argument("--overhead-only", action="store_true", help="only the overhead, side by side with --variant")
    p.add_argument("--variant", action="append", default=[], metavar="NAME=ROOT[:PATH...]")
    p.add_argument("--rounds", type=int, default=10, help="turns per stack in --overhead-only")
    p.add_argument("--batch", type=int, default=20, help="sequential jobs per turn in --overhead-only")
    args = p.parse_args()
    if args.overhead_only:
        variants = [parse_variant(v) for v in args.variant] or [("this", Path(__file__).resolve().parents[1], ())]
        report = overhead_side_by_side(variants, args.rounds, args.batch)
        text = json.dumps(report, indent=2)
        print(text)
        if args.out:
            args.out.write_text(text + "\n")
        return 0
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
