"""Service benchmark: queue+gateway overhead per job, end-to-end latency, throughput per replica count.

    PYTHONPATH=. .venv/bin/python bench/bench_services.py [--jobs 200] [--out bench/services.json]

Runs the real stack through scripts/localrun.py (own Redis on a free port, loopback only, the queue
settings of a deployment) with the fake stages of tests/integration/fake_stages.py, so it measures
the services, not the science.  A client job is what a client does, in one of two flows:

- ``sse``: POST, follow the SSE events until the stream ends (the gateway ends it with the job;
  reading it to its end keeps the connection for the next request), GET the motion and decode it;
- ``wait``: POST, then GET the motion with ``Prefer: wait=60`` (held until the job ends) and
  decode it; a 409 (a gateway that does not wait) falls back to the ``sse`` flow.

The client (``--client``) keeps one connection per concurrent client and decodes with
pydantic-core: ``lean`` (the default) is a minimal HTTP/1.1 client on asyncio and httptools, so the
client's own CPU (it shares the machine with the stack) stays small, as a native AR client's would;
``httpx`` is the usual Python client (several times the client CPU per job).  The client's CPU per
job is reported either way, next to the stack's.

- overhead per job (target ≤ 10 ms, issue 15): job by job, the same stage functions with the same
  request called in-process, then through the stack; medians of both side by side, the median of
  the per-job differences, and the CPU time per job of every process (the client's included), for
  a small result and a realistic one (``--profile``);
- the share of a real job's compute that overhead is (``--real-jobs``, default 3): the real stages
  (no fake) on the example request of tests/integration/payloads.py (examples/office_desk.json),
  job by job in-process (torch on one thread, as a worker) and through a real-stage stack of this
  checkout; each stack motion must equal the in-process one (wall-clock provenance aside);
- latency p50/p95 at 1, 4 and 16 concurrent clients (instant stages);
- throughput (jobs/s) with 1 and 2 replicas per stage, each stage sleeping ``--stage-ms``.

Side by side: ``--variant NAME=ROOT[:EXTRA_PYTHONPATH...][@FLOW]`` (repeatable; flow ``sse``, the
default, or ``wait``) names the checkouts to compare, e.g. ``--variant before=/path/to/baseline
--variant after=.``; without one, this checkout alone.  Every variant's stack is up at once and
each measurement takes turns (``--turns`` rounds of variant after variant; the overhead job by
job), so each pair shares the machine's load of that moment.  A variant runs its own checkout's
fake stages.  ``--root DIR`` is ``--variant this=DIR``.  ``--overhead-only`` skips latency,
throughput and the real jobs.  Every loop is bounded by a job count and a deadline; the load
average is recorded with each measurement.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httptools
import httpx
from pydantic_core import from_json, to_json

from tests.integration.fake_stages import reference
from tests.integration.payloads import (
    EXAMPLE,
    as_json,
    body,
    comparable,
    example_body,
    torch_threads,
    without_job_id,
)
from tests.integration.stack import Stack


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))]


class LeanClient:
    """One keep-alive HTTP/1.1 connection (asyncio streams, httptools' parser): what the benchmark's
    client needs and nothing else (no redirects, cookies, proxies or TLS)."""

    def __init__(self, url: str) -> None:
        host, _, port = url.removeprefix("http://").partition(":")
        self.host, self.port = host, int(port or 80)
        self._rw: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None

    async def request(
        self, method: str, path: str, body: bytes = b"", headers: dict[str, str] | None = None
    ) -> tuple[int, bytes]:
        """(status, body) of one request; the body is read to its end (chunked or not)."""
        if self._rw is None:
            self._rw = await asyncio.open_connection(self.host, self.port)
        reader, writer = self._rw
        head = [f"{method} {path} HTTP/1.1", f"Host: {self.host}:{self.port}", f"Content-Length: {len(body)}"]
        if body:
            head.append("Content-Type: application/json")
        head += [f"{k}: {v}" for k, v in (headers or {}).items()]
        writer.write(("\r\n".join(head) + "\r\n\r\n").encode() + body)
        sink = _Response()
        parser = sink.parser = httptools.HttpResponseParser(sink)
        while not sink.complete:
            data = await reader.read(65536)
            if not data:
                raise ConnectionError(f"{method} {path}: the gateway closed the connection")
            parser.feed_data(data)
        if not sink.keep_alive:
            writer.close()
            self._rw = None
        return parser.get_status_code(), b"".join(sink.body)

    async def aclose(self) -> None:
        if self._rw is not None:
            self._rw[1].close()
            self._rw = None


class _Response:
    def __init__(self) -> None:
        self.body: list[bytes] = []
        self.complete = False
        self.keep_alive = False
        self.parser: httptools.HttpResponseParser | None = None

    def on_body(self, data: bytes) -> None:
        self.body.append(data)

    def on_message_complete(self) -> None:
        self.complete = True
        # asked here: once feed_data returns, the parser has reset and always answers False
        self.keep_alive = self.parser is not None and self.parser.should_keep_alive()


class HttpxClient:
    """The same interface as :class:`LeanClient` over ``httpx.AsyncClient``."""

    def __init__(self, url: str, connections: int = 1) -> None:
        self.c = httpx.AsyncClient(base_url=url, timeout=60, limits=httpx.Limits(max_connections=connections))

    async def request(
        self, method: str, path: str, body: bytes = b"", headers: dict[str, str] | None = None
    ) -> tuple[int, bytes]:
        h = {**({"Content-Type": "application/json"} if body else {}), **(headers or {})}
        async with self.c.stream(method, path, content=body or None, headers=h) as resp:
            return resp.status_code, await resp.aread()  # to the end: the connection stays reusable

    async def aclose(self) -> None:
        await self.c.aclose()


Client = LeanClient | HttpxClient
CLIENTS = {"lean": LeanClient, "httpx": HttpxClient}


async def run_load(
    url: str, clients: int, jobs: int, instruction: str, deadline_s: float, flow: str = "sse", kind: str = "lean"
) -> tuple[list[float], float]:
    """``jobs`` client flows (:func:`client_job`) over ``clients`` concurrent clients."""
    latencies: list[float] = []
    queue: asyncio.Queue[int] = asyncio.Queue()
    for i in range(jobs):
        queue.put_nowait(i)
    stop = time.monotonic() + deadline_s

    async def client() -> None:
        c = CLIENTS[kind](url)
        try:
            while time.monotonic() < stop:
                try:
                    i = queue.get_nowait()
                except asyncio.QueueEmpty:
                    return
                latencies.append((await client_job(c, body(instruction, seed=i), flow))[0])
        finally:
            await c.aclose()

    t0 = time.perf_counter()
    await asyncio.gather(*(client() for _ in range(clients)))
    return latencies, time.perf_counter() - t0


FLOWS = ("sse", "wait")
Variant = tuple[str, Path, tuple[str, ...], str]


def parse_variant(text: str) -> Variant:
    name, _, rest = text.partition("=")
    rest, _, flow = rest.partition("@")
    root, *extra = rest.split(":")
    flow = flow or "sse"
    if not name or not root or not (Path(root) / "scripts" / "localrun.py").exists() or flow not in FLOWS:
        raise SystemExit(
            f"bad --variant {text!r}: use NAME=ROOT[:EXTRA_PYTHONPATH...][@{'|'.join(FLOWS)}] with ROOT a checkout"
        )
    return name, Path(root).resolve(), tuple(str(Path(p).resolve()) for p in extra), flow


PROFILES = {
    # the fakes' default: a 12-frame bare motion document (13 kB), as the service tests use
    "small": "put it on the table",
    # a realistic result: 300 frames (10 s at 30 fps, ~0.8 MB of JSON), answered as the library's
    # stage does ({"motion": ...})
    "library": "put it on the table frames=300 wrap",
}

PRODUCTION_ENV = {
    # the queue settings a deployment runs with (QueueConfig's defaults), not the test stack's short
    # leases and fast rescans, which add background round trips a deployment does not make
    "FAVOR_QUEUE_BLOCK_MS": "1000",
    "FAVOR_QUEUE_LEASE_S": "30",
    "FAVOR_QUEUE_RECLAIM_INTERVAL_S": "1",
    "FAVOR_QUEUE_RETRY_BACKOFF_S": "0.2",
    # rate limiting is on by default (one Redis round trip per request): on here too, at a limit
    # the benchmark never reaches (the test stack turns it off)
    "FAVOR_GATEWAY_RATE_LIMIT_PER_MINUTE": "1000000000",
}


def loadavg() -> list[float]:
    return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]


async def client_job(c: Client, b: dict[str, Any], flow: str = "sse") -> tuple[float, float, Any]:
    """What a client does for one motion (``flow``: see the module docstring).  Returns (seconds in
    all, seconds of the POST, the motion)."""
    t0 = time.perf_counter()
    status, content = await c.request("POST", "/rearrange", to_json(b))
    t_post = time.perf_counter() - t0
    if status != 202:
        raise SystemExit(f"POST /rearrange answered {status}: {content[:300]!r}")
    job = from_json(content)
    status, content = (
        await c.request("GET", job["motion_url"], headers={"Prefer": "wait=60"}) if flow == "wait" else (409, b"")
    )
    if status == 409:
        # the event stream ends with the job (read to its end, so the connection is reused)
        status, content = await c.request("GET", f"/jobs/{job['job_id']}/events")
        ended = any(
            line.startswith(b"data: ") and from_json(line[6:])["status"] in ("succeeded", "failed")
            for line in content.split(b"\n")
        )
        if status != 200 or not ended:
            raise SystemExit(f"the event stream of job {job['job_id']} closed before the job ended")
        status, content = await c.request("GET", job["motion_url"])
    if status != 200:
        raise SystemExit(f"GET {job['motion_url']} answered {status}: {content[:300]!r}")
    return time.perf_counter() - t0, t_post, from_json(content)


def overhead_side_by_side(
    variants: list[Variant], stacks: dict[str, Stack], rounds: int, batch: int, profile: str, kind: str = "lean"
) -> dict[str, Any]:
    """Per variant: what a job costs through gateway + Redis + workers over the same stage functions
    called in-process, job by job.

    Every stack is up at once (``stacks``, by variant); job ``i`` runs in-process, then through each
    stack in turn (same body, same fakes), so each pair shares the machine's load of that moment.
    Both sides end with the motion in hand as Python objects: in-process the stage outputs, through
    the stack the decoded ``GET /motion`` (so fetching and decoding the result counts, as it does
    for a client).  The in-process side validates the request once and runs the three stage functions (what
    ``favor rearrange`` does); building the request body is outside both timings.
    """
    instruction = PROFILES[profile]
    flows = {name: flow for name, _, _, flow in variants}
    load = {"start": loadavg()}
    base: list[float] = []
    base_cpu = 0.0
    lat: dict[str, list[float]] = {n: [] for n in stacks}
    post: dict[str, list[float]] = {n: [] for n in stacks}
    paired: dict[str, list[float]] = {n: [] for n in stacks}
    cpu: dict[str, dict[str, float]] = {n: {} for n in stacks}
    client_cpu = dict.fromkeys(stacks, 0.0)

    async def go(warm: bool) -> None:
        nonlocal base_cpu
        clients = {n: CLIENTS[kind](s.url) for n, s in stacks.items()}
        try:
            for i in range(batch if warm else rounds * batch):
                b = body(instruction, seed=i)
                c0, t0 = time.process_time(), time.perf_counter()
                want = reference(b)["inbetween"]
                t_in = time.perf_counter() - t0
                if not warm:
                    base.append(t_in)
                    base_cpu += time.process_time() - c0
                for n, s in stacks.items():
                    before = cpu_seconds(s)
                    c0 = time.process_time()
                    t_all, t_post, got = await client_job(clients[n], b, flows[n])
                    if warm:
                        continue
                    client_cpu[n] += time.process_time() - c0
                    for proc, sec in cpu_seconds(s).items():
                        cpu[n][proc] = cpu[n].get(proc, 0.0) + sec - before.get(proc, sec)
                    if without_job_id(got) != without_job_id(want.get("motion", want)):
                        raise SystemExit(f"{n}: the stack's motion differs from the in-process one")
                    lat[n].append(t_all)
                    post[n].append(t_post)
                    paired[n].append(t_all - t_in)
        finally:
            for c in clients.values():
                await c.aclose()

    asyncio.run(go(warm=True))
    asyncio.run(go(warm=False))
    load["end"] = loadavg()
    jobs = len(base)
    base_ms = pct(base, 0.5) * 1000
    out: dict[str, Any] = {
        "profile": profile,
        "client": kind,
        "instruction": instruction,
        "jobs": jobs,
        "loadavg": load,
        "in_process_p50_ms": round(base_ms, 3),
        "in_process_cpu_ms_per_job": round(base_cpu / jobs * 1000, 3),
    }
    for n in stacks:
        stack_cpu = sum(cpu[n].values()) + client_cpu[n]
        e2e = pct(lat[n], 0.5) * 1000
        out[n] = {
            "flow": flows[n],
            "e2e_p50_ms": round(e2e, 2),
            "e2e_p95_ms": round(pct(lat[n], 0.95) * 1000, 2),
            "post_p50_ms": round(pct(post[n], 0.5) * 1000, 2),
            "overhead_p50_ms": round(e2e - base_ms, 2),
            "overhead_paired_p50_ms": round(pct(paired[n], 0.5) * 1000, 2),
            "ratio_e2e_to_in_process": round(e2e / base_ms, 2) if base_ms > 0 else None,
            # CPU time per job of every process involved (the client's too): contention on a shared
            # machine stretches the latencies (waiting for a core), not these
            "cpu_ms_per_job": {
                **{k: round(v / jobs * 1000, 3) for k, v in sorted(cpu[n].items())},
                "client": round(client_cpu[n] / jobs * 1000, 3),
            },
            "cpu_overhead_ms_per_job": round((stack_cpu - base_cpu) / jobs * 1000, 3),
            # the same without the client's CPU: what the gateway, Redis and the workers add
            "server_cpu_overhead_ms_per_job": round((stack_cpu - client_cpu[n] - base_cpu) / jobs * 1000, 3),
        }
    first = next(iter(stacks))
    for n in list(stacks)[1:]:
        ratios = [b / a for a, b in zip(paired[first], paired[n], strict=True) if a > 0]
        out[n][f"overhead_ratio_to_{first}_p50"] = round(pct(ratios, 0.5), 3)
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


@contextlib.contextmanager
def stacks_up(variants: list[Variant], scale: dict[str, int] | None = None) -> Iterator[dict[str, Stack]]:
    """Every variant's stack up at once (with ``scale``), in a temporary run folder; all stopped after."""
    with tempfile.TemporaryDirectory() as d:
        stacks: dict[str, Stack] = {}
        try:
            for name, root, extra, _ in variants:
                stack = Stack(Path(d) / name, scale=scale, root=root, pythonpath=extra, environ=PRODUCTION_ENV)
                stacks[name] = stack
                stack.up()
            yield stacks
        finally:
            for s in stacks.values():
                s.down()


def side_by_side(
    variants: list[Variant],
    stacks: dict[str, Stack],
    clients: int,
    jobs: int,
    instruction: str,
    turns: int,
    kind: str,
) -> dict[str, Any]:
    """``jobs`` client flows at ``clients`` concurrent clients on each variant's stack, in ``turns``
    rounds of variant after variant; per variant p50 / p95, jobs/s (its jobs over the wall time of
    its own turns) and the 1-minute load average before and after each turn."""
    lat: dict[str, list[float]] = {v[0]: [] for v in variants}
    wall = dict.fromkeys(lat, 0.0)
    loads: dict[str, list[list[float]]] = {n: [] for n in lat}
    per_turn = max(1, jobs // turns)
    for _ in range(turns):
        for name, _, _, flow in variants:
            before = loadavg()
            url = stacks[name].url
            got, seconds = asyncio.run(run_load(url, clients, per_turn, instruction, 300, flow, kind))
            lat[name] += got
            wall[name] += seconds
            loads[name].append([before[0], loadavg()[0]])
    out: dict[str, Any] = {}
    for name, xs in lat.items():
        out[name] = {
            "p50_ms": round(pct(xs, 0.5) * 1000, 2),
            "p95_ms": round(pct(xs, 0.95) * 1000, 2),
            "jobs_per_s": round(len(xs) / wall[name], 2),
            "n": len(xs),
            "loadavg_1min_per_turn": loads[name],
        }
    first = variants[0][0]
    for name in list(lat)[1:]:
        out[name][f"jobs_per_s_ratio_to_{first}"] = round(out[name]["jobs_per_s"] / out[first]["jobs_per_s"], 3)
    return out


def real_jobs(jobs: int, kind: str, flow: str) -> dict[str, Any]:
    """The real stages on the example request, job by job in-process and through a real-stage
    stack of this checkout: the job's compute, what the stack adds to it, and the stack's CPU."""
    from favor import pipeline
    from favor.schemas.validate import request_from_obj

    b = example_body()

    def in_process() -> tuple[float, float, dict[str, float], Any]:
        c0, t0 = time.process_time(), time.perf_counter()
        inp = pipeline.StageInput.from_request(request_from_obj(b))
        stages: dict[str, float] = {}
        for name in pipeline.stage_names():
            s0 = time.perf_counter()
            inp.previous[name] = pipeline.get_stage(name)(inp)
            stages[name] = time.perf_counter() - s0
        out = inp.previous["inbetween"]
        return time.perf_counter() - t0, time.process_time() - c0, stages, as_json(out.get("motion", out))

    root = Path(__file__).resolve().parents[1]
    load = {"start": loadavg()}
    base: list[float] = []
    base_cpu: list[float] = []
    stage_s: dict[str, list[float]] = {}
    e2e: list[float] = []
    paired: list[float] = []
    cpu: dict[str, float] = {}
    client_cpu = 0.0
    with torch_threads(1), tempfile.TemporaryDirectory() as d:
        in_process()  # warm: imports, models, caches
        stack = Stack(Path(d), root=root, environ={**PRODUCTION_ENV, "FAVOR_STAGE_MODULES": ""}).up()
        try:

            async def one() -> tuple[float, Any]:
                # a connection per job: the in-process run between two jobs outlasts the gateway's
                # keep-alive (uvicorn's 5 s), so a kept connection would be closed under the client
                c = CLIENTS[kind](stack.url)
                try:
                    t_all, _, got = await client_job(c, b, flow)
                    return t_all, got
                finally:
                    await c.aclose()

            async def go() -> None:
                nonlocal client_cpu
                await one()  # warm: each worker's first call
                for _ in range(jobs):
                    t_in, c_in, stages, want = in_process()
                    before = cpu_seconds(stack)
                    c0 = time.process_time()
                    t_all, got = await one()
                    client_cpu += time.process_time() - c0
                    for proc, sec in cpu_seconds(stack).items():
                        cpu[proc] = cpu.get(proc, 0.0) + sec - before.get(proc, sec)
                    if comparable(got) != comparable(want):
                        raise SystemExit("the real stack's motion differs from the in-process one")
                    base.append(t_in)
                    base_cpu.append(c_in)
                    for k, v in stages.items():
                        stage_s.setdefault(k, []).append(v)
                    e2e.append(t_all)
                    paired.append(t_all - t_in)

            asyncio.run(go())
        finally:
            stack.down()
    load["end"] = loadavg()
    stack_cpu = sum(cpu.values())
    return {
        "request": {"scene": f"examples/{EXAMPLE[0]}.json", "instruction": b["instruction"], **b["options"]},
        "flow": flow,
        "jobs": jobs,
        "loadavg": load,
        "in_process_p50_ms": round(pct(base, 0.5) * 1000, 1),
        "in_process_cpu_p50_ms": round(pct(base_cpu, 0.5) * 1000, 1),
        "in_process_stage_p50_ms": {k: round(pct(v, 0.5) * 1000, 1) for k, v in stage_s.items()},
        "e2e_p50_ms": round(pct(e2e, 0.5) * 1000, 1),
        "paired_difference_p50_ms": round(pct(paired, 0.5) * 1000, 1),
        "paired_difference_min_max_ms": [round(min(paired) * 1000, 1), round(max(paired) * 1000, 1)],
        "stack_cpu_ms_per_job": {k: round(v / jobs * 1000, 1) for k, v in sorted(cpu.items())},
        "stack_cpu_over_in_process_ms_per_job": round((stack_cpu - sum(base_cpu)) / jobs * 1000, 1),
        "client_cpu_ms_per_job": round(client_cpu / jobs * 1000, 2),
    }


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--jobs", type=int, default=200, help="jobs per latency and throughput measurement")
    p.add_argument("--stage-ms", type=float, default=50.0, help="sleep per stage in the throughput runs")
    p.add_argument("--out", type=Path)
    p.add_argument("--overhead-only", action="store_true", help="only the overhead (side by side with --variant)")
    p.add_argument("--variant", action="append", default=[], metavar="NAME=ROOT[:PATH...][@FLOW]")
    p.add_argument("--profile", action="append", choices=sorted(PROFILES), help="result size (default: both)")
    p.add_argument("--rounds", type=int, default=10, help="overhead: rounds of --batch jobs")
    p.add_argument("--batch", type=int, default=20, help="overhead: jobs per round")
    p.add_argument("--turns", type=int, default=2, help="latency, throughput: rounds of variant after variant")
    p.add_argument("--real-jobs", type=int, default=3, help="real-stage jobs (0: none)")
    p.add_argument("--flow", choices=FLOWS, default="sse", help="client flow of this checkout (no --variant)")
    p.add_argument("--client", choices=sorted(CLIENTS), default="lean", help="HTTP client of every run")
    p.add_argument("--root", type=Path, help="another checkout instead of this one (--variant this=ROOT)")
    args = p.parse_args()
    # a SIGTERM (a timeout, Ctrl-C's cousin) unwinds through the stacks' finally: none is left running
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    this: Variant = ("this", (args.root or Path(__file__).resolve().parents[1]).resolve(), (), args.flow)
    profiles = args.profile or sorted(PROFILES, reverse=True)
    variants = [parse_variant(v) for v in args.variant] or [this]
    report: dict[str, Any] = {
        "variants": {name: {"root": str(root), "flow": flow} for name, root, _, flow in variants},
        "client": args.client,
        "loadavg_start": loadavg(),
    }

    def save() -> None:
        """What is measured so far, into --out (a run cut short keeps its finished sections)."""
        if args.out:
            args.out.write_text(json.dumps(report, indent=2) + "\n")

    slow = f"slow={args.stage_ms / 1000:.3f} put it on the table"
    throughput_key = "throughput_{}_replica_per_stage_" + f"{int(args.stage_ms)}ms_stages_16_clients"
    # one replica per stage: overhead, latency and the first throughput on the same stacks
    with stacks_up(variants) as stacks:
        report["overhead"] = {
            pr: overhead_side_by_side(variants, stacks, args.rounds, args.batch, pr, args.client) for pr in profiles
        }
        save()
        if not args.overhead_only:
            report["latency_instant_stages"] = {
                f"clients_{n}": side_by_side(variants, stacks, n, args.jobs, PROFILES["small"], args.turns, args.client)
                for n in (1, 4, 16)
            }
            save()
            report[throughput_key.format(1)] = side_by_side(
                variants, stacks, 16, args.jobs, slow, args.turns, args.client
            )
            save()
    if not args.overhead_only:
        with stacks_up(variants, {s: 2 for s in ("grounding", "keyframe", "inbetween")}) as stacks:
            report[throughput_key.format(2)] = side_by_side(
                variants, stacks, 16, args.jobs, slow, args.turns, args.client
            )
        save()
        if args.real_jobs > 0:
            real = real_jobs(args.real_jobs, args.client, variants[-1][3])
            compute = real["in_process_p50_ms"]
            compute_cpu = real["in_process_cpu_p50_ms"]
            small = report["overhead"].get("small")
            if small:
                # the services' overhead per job (instant stages) as a share of a real job's compute
                real["overhead_share_of_compute"] = {
                    name: {
                        "overhead_paired_p50_ms": small[name]["overhead_paired_p50_ms"],
                        "share_of_wall_pct": round(100 * small[name]["overhead_paired_p50_ms"] / compute, 3),
                        "server_cpu_overhead_ms": small[name]["server_cpu_overhead_ms_per_job"],
                        "share_of_cpu_pct": round(100 * small[name]["server_cpu_overhead_ms_per_job"] / compute_cpu, 3),
                    }
                    for name, *_ in variants
                }
            report["real_stages"] = real
    report["loadavg_end"] = loadavg()
    save()
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
