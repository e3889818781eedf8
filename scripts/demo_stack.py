"""`make demo`: the example rearrangement through the service stack, the way a client sees it.

    python scripts/demo_stack.py [--out out/demo] [--instruction TEXT] [--timeout 900]

Starts the stack with scripts/localrun.py (what `make up` runs: Redis, the gateway and one worker
per stage, from docker-compose.yml), waits for /readyz, POSTs examples/kitchen_counter.json with
"please put the wine bottle on top of the rack", follows GET /jobs/{id}/events (SSE) printing each
stage change, saves the results under out/demo/ and prints a summary.  It stops everything it
started when it ends, also on Ctrl-C, SIGTERM or an error.

The stack runs the stages this build has (``favor.pipeline.stage_names()``, or ``FAVOR_STAGES``
when set): a worker for a missing stage refuses to start and the gateway does not route to it.
The motion (GET /jobs/{id}/motion) is saved when the last stage is the motion stage
(``inbetween``), with its GLB (GET /jobs/{id}/motion.glb?scene=true) and the viewer link
(``/viewer?job={id}``); every other stage's output comes from GET /jobs/{id}/outputs/{stage}.

Isolated from anything else running here: its own run folder (``<out>/run``, logs included), its
own Redis on a free port unless ``FAVOR_REDIS_URL`` is set, the gateway on ``FAVOR_GATEWAY_PORT``
or a free port, worker health ports picked free.  Loopback only.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import FrameType
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
LOCALRUN = ROOT / "scripts" / "localrun.py"
SCENE = ROOT / "examples" / "kitchen_counter.json"
INSTRUCTION = "please put the wine bottle on top of the rack"
OUT = ROOT / "out" / "demo"
MOTION_STAGE = "inbetween"
HEALTH_PORTS = (
    "FAVOR_GROUNDING_HEALTH_PORT",
    "FAVOR_KEYFRAME_HEALTH_PORT",
    "FAVOR_INBETWEEN_HEALTH_PORT",
    "FAVOR_INGEST_HEALTH_PORT",
)


class Stopped(Exception):
    """SIGTERM (Ctrl-C is KeyboardInterrupt): stop the stack and leave."""


def say(msg: str = "") -> None:
    print(msg, flush=True)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def build_stages() -> list[str]:
    """What the stack will run: ``FAVOR_STAGES`` when set, else every stage this build has
    (with the modules ``FAVOR_STAGE_MODULES`` names registered first, as the workers do)."""
    if os.environ.get("FAVOR_STAGES"):
        return [s.strip() for s in os.environ["FAVOR_STAGES"].split(",") if s.strip()]
    from favor import pipeline

    for module in filter(None, (m.strip() for m in os.environ.get("FAVOR_STAGE_MODULES", "").split(","))):
        importlib.import_module(module)
    return list(pipeline.stage_names())


def stack_env(run_dir: Path, stages: list[str]) -> dict[str, str]:
    env = {**os.environ}
    env.pop("SCALE", None)
    env["FAVOR_RUN_DIR"] = str(run_dir)
    env["FAVOR_STAGES"] = ",".join(stages)
    env.setdefault("FAVOR_GATEWAY_PORT", str(free_port()))
    env.setdefault("FAVOR_REDIS_URL", f"redis://127.0.0.1:{free_port()}/0")  # nothing there: its own Redis
    for name in HEALTH_PORTS:
        env.setdefault(name, "0")
    # the workers import the project's packages from the checkout, wherever this is run from
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH", "")]))
    return env


def localrun(command: str, env: dict[str, str], timeout: float) -> int:
    argv = [sys.executable, str(LOCALRUN), command]
    if command == "up":
        argv += ["--timeout", str(int(timeout))]
    return subprocess.run(argv, cwd=ROOT, env=env, timeout=timeout + 60, check=False).returncode


def wait_ready(c: httpx.Client, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if c.get("/readyz", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise TimeoutError(f"the gateway was not ready within {timeout:.0f} s")


def follow(c: httpx.Client, job_id: str, deadline: float, log: list[dict[str, Any]]) -> dict[str, Any]:
    """Read the job's SSE stream to its end, printing each stage change; resumes with
    Last-Event-ID if the stream breaks.  Returns the last status event's data."""
    seen: dict[str, str] = {}
    last_id: str | None = None
    final: dict[str, Any] | None = None
    t0 = time.monotonic()
    while final is None:
        if time.monotonic() > deadline:
            raise TimeoutError(f"job {job_id} did not end in time")
        headers = {"Last-Event-ID": last_id} if last_id else {}
        remaining = max(1.0, deadline - time.monotonic())
        try:
            with c.stream("GET", f"/jobs/{job_id}/events", headers=headers, timeout=remaining) as resp:
                resp.raise_for_status()
                event: dict[str, Any] = {}
                for line in resp.iter_lines():
                    if line.startswith("id: "):
                        event["id"] = line[4:]
                    elif line.startswith("data: "):
                        event["data"] = json.loads(line[6:])
                    elif not line and "data" in event:
                        last_id = event.get("id", last_id)
                        st = event["data"]
                        log.append({"id": last_id, "t_s": round(time.monotonic() - t0, 3), **st})
                        if not seen:
                            say(f"  {time.monotonic() - t0:7.1f} s  job        {st['status']}")
                        for name, stage in st["stages"].items():
                            if seen.get(name, "pending") != stage["status"]:
                                attempt = f" (attempt {stage['attempts']})" if stage["attempts"] > 1 else ""
                                say(f"  {time.monotonic() - t0:7.1f} s  {name:<10} {stage['status']}{attempt}")
                            seen[name] = stage["status"]
                        if st["status"] in ("succeeded", "failed"):
                            final = st
                        event = {}
        except (httpx.TransportError, httpx.HTTPStatusError) as e:
            if isinstance(e, httpx.HTTPStatusError) and e.response.status_code < 500:
                raise
            time.sleep(0.5)  # the gateway restarting: resume from the last event seen
    return final


def save(out: Path, name: str, payload: Any) -> Path:
    path = out / name
    path.write_text(json.dumps(payload, indent=2) + "\n")
    return path


def seconds(stage: dict[str, Any]) -> float | None:
    from datetime import datetime

    if not stage.get("started_at") or not stage.get("finished_at"):
        return None
    start = datetime.fromisoformat(stage["started_at"].replace("Z", "+00:00"))
    end = datetime.fromisoformat(stage["finished_at"].replace("Z", "+00:00"))
    return round((end - start).total_seconds(), 3)


def run_job(c: httpx.Client, args: argparse.Namespace, stages: list[str], t_start: float) -> int:
    out: Path = args.out
    scene = json.loads(SCENE.read_text())
    body = {"scene": scene, "instruction": args.instruction, "options": {"fps": 30, "hand": "right", "seed": 0}}
    resp = c.post("/rearrange", json=body)
    if resp.status_code != 202:
        say(f"the gateway refused the job: {resp.status_code}")
        say(resp.text)
        return 2
    job = resp.json()
    say(f"job {job['job_id']} accepted ({job['status_url']}); following its events:")
    events: list[dict[str, Any]] = []
    final = follow(c, job["job_id"], time.monotonic() + args.timeout, events)
    (out / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    status = c.get(job["status_url"]).json()
    written = [save(out, "status.json", status), out / "events.jsonl"]
    summary: dict[str, Any] = {
        "job_id": job["job_id"],
        "status": final["status"],
        "scene": str(SCENE.relative_to(ROOT)),
        "instruction": args.instruction,
        "stages_run": [s for s, v in status["stages"].items() if v["status"] == "succeeded"],
        "stages_missing_in_this_build": [s for s in ("grounding", "keyframe", "inbetween") if s not in stages],
        "stage_seconds": {s: seconds(v) for s, v in status["stages"].items()},
        "attempts": {s: v["attempts"] for s, v in status["stages"].items()},
    }
    if final["status"] == "succeeded":
        for stage in stages:
            if stage == MOTION_STAGE and stage == stages[-1]:
                motion = c.get(job["motion_url"])
                motion.raise_for_status()
                doc = motion.json()
                written.append(save(out, "motion.json", doc))
                summary["motion"] = {
                    "fps": doc["fps"],
                    "num_frames": doc["num_frames"],
                    "seconds": round(doc["num_frames"] / doc["fps"], 2),
                    "objects_moved": sorted(doc.get("objects", {})),
                    "events": [f"{e['type']} {e['object']} at frame {e['frame']}" for e in doc.get("events", [])],
                    "metrics": doc.get("metrics", {}),
                }
                # the same motion as glTF, from the gateway's export route (docs/export.md)
                glb = c.get(f"/jobs/{job['job_id']}/motion.glb", params={"scene": "true"})
                glb.raise_for_status()
                (out / "motion.glb").write_bytes(glb.content)
                written.append(out / "motion.glb")
                summary["viewer"] = f"{str(c.base_url).rstrip('/')}/viewer?job={job['job_id']}"
            else:
                got = c.get(f"/jobs/{job['job_id']}/outputs/{stage}")
                got.raise_for_status()
                written.append(save(out, f"{stage}.json", got.json()))
        if stages[-1] != MOTION_STAGE:
            summary["motion"] = None
            summary["note"] = f"this build ends at {stages[-1]}: no {MOTION_STAGE} stage, so no full motion yet"
    else:
        summary["error"] = status.get("error")
    summary["wall_seconds"] = round(time.monotonic() - t_start, 1)
    summary["files"] = [str(p.relative_to(out)) for p in written] + ["summary.json"]
    save(out, "summary.json", summary)
    print_summary(summary, out)
    return 0 if final["status"] == "succeeded" else 2


def print_summary(summary: dict[str, Any], out: Path) -> None:
    say("")
    say(f"job {summary['job_id']}: {summary['status']} in {summary['wall_seconds']} s (start-up included)")
    ran = ", ".join(summary["stages_run"]) or "none"
    say(f"stages run: {ran}")
    if summary["stages_missing_in_this_build"]:
        say(f"not in this build: {', '.join(summary['stages_missing_in_this_build'])}")
    for stage, sec in summary["stage_seconds"].items():
        if sec is not None:
            say(f"  {stage:<10} {sec:8.2f} s   attempts {summary['attempts'][stage]}")
    motion = summary.get("motion")
    if motion:
        say(f"motion: {motion['num_frames']} frames at {motion['fps']} fps ({motion['seconds']} s)")
        say(f"  moved: {', '.join(motion['objects_moved']) or 'nothing'}; events: {'; '.join(motion['events'])}")
        if summary.get("viewer"):
            say(f"viewer: {summary['viewer']} (while this stack runs; `make up` keeps one up) —")
            say("  or drop motion.glb on any gateway's /viewer page, or open it in a glTF viewer")
    elif summary.get("note"):
        say(summary["note"])
    if summary.get("error"):
        err = summary["error"]
        say(f"problem: {err.get('type')}: {err.get('detail')}")
    say(f"files in {out}/: {', '.join(summary['files'])}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=OUT, help="where results (and the run folder) go")
    p.add_argument("--instruction", default=INSTRUCTION)
    p.add_argument("--timeout", type=float, default=900.0, help="seconds the job may take")
    p.add_argument("--startup-timeout", type=float, default=120.0, help="seconds for the stack to be ready")
    args = p.parse_args(argv)
    args.out = args.out.resolve()
    args.out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    stages = build_stages()
    if not stages:
        say("this build has no pipeline stage yet: nothing to run")
        return 1
    run_dir = args.out / "run"
    env = stack_env(run_dir, stages)
    url = f"http://127.0.0.1:{env['FAVOR_GATEWAY_PORT']}"
    say(f"scene:       {SCENE.relative_to(ROOT)}")
    say(f"instruction: {args.instruction!r}")
    origin = "FAVOR_STAGES" if os.environ.get("FAVOR_STAGES") else "the stages this build has"
    say(f"stages:      {', '.join(stages)} ({origin})")
    say(f"starting the stack (gateway {url}, logs in {run_dir}/logs) ...")

    def on_term(signum: int, _frame: FrameType | None) -> None:
        raise Stopped(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        if localrun("up", env, args.startup_timeout) != 0:
            say(f"the stack did not start; see {run_dir}/logs/")
            return 1
        with httpx.Client(base_url=url, timeout=30) as c:
            wait_ready(c, args.startup_timeout)
            say("ready")
            return run_job(c, args, stages, t_start)
    except (KeyboardInterrupt, Stopped):
        say("\ninterrupted: stopping the stack")
        return 130
    except (httpx.HTTPError, TimeoutError, OSError) as e:
        say(f"demo failed: {type(e).__name__}: {e} (logs in {run_dir}/logs)")
        return 1
    finally:
        # whatever happened (a partial `up` included), stop what was started; a second Ctrl-C
        # must not cut that short
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        localrun("down", env, 120)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
