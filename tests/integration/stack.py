"""The service stack for integration and end-to-end tests: real processes, loopback only.

Started through ``scripts/localrun.py`` (the ``make up`` runner, which reads docker-compose.yml),
with its own Redis (AOF, on a free port, started by the runner from the compose command), its own
run folder, free ports and the fake stages of :mod:`tests.integration.fake_stages`.  Set
``FAVOR_TEST_STACK=compose`` to run the same tests against ``docker compose`` instead when a Docker
engine is present (faults are then injected with ``docker compose kill``).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import httpx
import redis

ROOT = Path(__file__).resolve().parents[2]
LOCALRUN = ROOT / "scripts" / "localrun.py"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(check: Callable[[], Any], timeout: float, what: str, poll: float = 0.05) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(poll)
    raise TimeoutError(f"timed out after {timeout} s waiting for {what}")


class Stack:
    """``root`` runs another checkout's stack (benchmarks compare one side by side with this one);
    ``pythonpath`` is prepended to its processes' import path; ``environ`` and ``env`` (the later
    winning) are set for every process, over the test stack's settings."""

    def __init__(
        self,
        run_dir: Path,
        scale: dict[str, int] | None = None,
        root: Path = ROOT,
        pythonpath: tuple[str, ...] = (),
        environ: Mapping[str, str] | None = None,
        **env: str,
    ) -> None:
        self.run_dir = run_dir
        self.root = root
        self.port = free_port()
        self.redis_port = free_port()
        self.mode = os.environ.get("FAVOR_TEST_STACK", "local")
        self.env = {
            **os.environ,
            # the checkout's own library first, ahead of the editable install of this one
            "PYTHONPATH": os.pathsep.join([*pythonpath, str(root), str(root / "shared")]),
            "FAVOR_RUN_DIR": str(run_dir),
            "FAVOR_GATEWAY_PORT": str(self.port),
            "FAVOR_REDIS_URL": f"redis://127.0.0.1:{self.redis_port}/0",
            "FAVOR_STAGE_MODULES": "tests.integration.fake_stage_plugin",
            "FAVOR_GATEWAY_RATE_LIMIT_PER_MINUTE": "0",
            "FAVOR_QUEUE_LEASE_S": "3",
            "FAVOR_QUEUE_BLOCK_MS": "200",
            "FAVOR_QUEUE_RECLAIM_INTERVAL_S": "0.2",
            "FAVOR_QUEUE_RETRY_BACKOFF_S": "0.05",
            "FAVOR_GROUNDING_HEALTH_PORT": "0",
            "FAVOR_KEYFRAME_HEALTH_PORT": "0",
            "FAVOR_INBETWEEN_HEALTH_PORT": "0",
            "FAVOR_INGEST_HEALTH_PORT": "0",
            "FAVOR_EXPORT_HEALTH_PORT": "0",
            **(environ or {}),
            **env,
        }
        self.env.pop("SCALE", None)
        self.scale = scale or {}
        self.url = f"http://127.0.0.1:{self.port}"

    # -- lifecycle ------------------------------------------------------------------------------

    def up(self) -> Stack:
        scale = ",".join(f"{k}={v}" for k, v in self.scale.items())
        if self.mode == "compose":
            args = [f"--scale={k}={v}" for k, v in self.scale.items()]
            self._compose("up", "-d", "--build", "--wait", *args)
        else:
            localrun = self.root / "scripts" / "localrun.py"
            cmd = [sys.executable, str(localrun), "up", "--timeout", "60"] + ([f"--scale={scale}"] if scale else [])
            subprocess.run(cmd, env=self.env, check=True, cwd=self.root, timeout=90)
            self.wait_workers()
        return self

    def wait_workers(self, timeout: float = 90) -> None:
        """``up`` returns when the gateway is ready; workers may still be loading. Wait until every
        replica has joined its stage's consumer group (it does so with its first read)."""
        r = self.redis()
        # a checkout older than the ingest service (a benchmark's baseline) runs three workers
        stages: tuple[str, ...] = ("grounding", "keyframe", "inbetween")
        if (self.root / "services" / "ingest" / "app.py").is_file():
            stages = (*stages, "ingest")
        if (self.root / "services" / "export" / "app.py").is_file():
            stages = (*stages, "export")

        def missing() -> list[str]:
            out: list[str] = []
            for stage in stages:
                want = [f"{stage}-{n}" for n in range(1, self.scale.get(stage, 1) + 1)]
                try:
                    names = {c["name"].decode() for c in r.xinfo_consumers(f"favor:stream:{stage}", f"{stage}-svc")}
                except redis.ResponseError:
                    names = set()
                out += [w for w in want if w not in names]
            return out

        try:
            wait_for(lambda: not missing(), timeout, "every worker replica to join its group", poll=0.2)
        except TimeoutError as e:
            # a worker that refused to start (exit 78: a stage or a required capability missing)
            # says why in its log; show it rather than only the timeout
            tails = "\n".join(f"--- {n}.log:\n{self.log(n)[-1500:]}" for n in missing())
            raise TimeoutError(f"{e}; not joined:\n{tails}") from None
        finally:
            r.close()

    def down(self) -> None:
        if self.mode == "compose":
            self._compose("down", "-v")
        else:
            localrun = self.root / "scripts" / "localrun.py"
            subprocess.run(
                [sys.executable, str(localrun), "down"], env=self.env, cwd=self.root, timeout=120, check=False
            )

    def _compose(self, *args: str) -> None:
        subprocess.run(
            ["docker", "compose", "-p", f"favortest{self.port}", *args], env=self.env, cwd=ROOT, check=True, timeout=900
        )

    # -- clients --------------------------------------------------------------------------------

    def client(self, **kw: Any) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=kw.pop("timeout", 10), **kw)

    def redis(self) -> redis.Redis:
        return redis.Redis(host="127.0.0.1", port=self.redis_port, db=0)

    # -- faults ---------------------------------------------------------------------------------

    def pid(self, service: str, index: int = 1) -> int:
        path = self.run_dir / f"{service}-{index}.pid"
        return int(wait_for(lambda: path.exists() and path.read_text().strip(), 20, f"{path}"))

    def kill(self, service: str, index: int = 1, sig: int = signal.SIGKILL) -> int:
        """Send ``sig`` to one replica; returns the pid it had (the runner restarts it)."""
        if self.mode == "compose":
            self._compose("kill", "-s", signal.Signals(sig).name, service)
            return 0
        pid = self.pid(service, index)
        os.kill(pid, sig)
        return pid

    def wait_restarted(self, service: str, old_pid: int, index: int = 1, timeout: float = 90) -> int:
        if self.mode == "compose":
            return 0
        path = self.run_dir / f"{service}-{index}.pid"

        def new_pid() -> int | None:
            with contextlib.suppress(OSError, ValueError):
                pid = int(path.read_text())
                if pid != old_pid:
                    return pid
            return None

        return int(wait_for(new_pid, timeout, f"{service}-{index} to restart"))

    def log(self, name: str) -> str:
        path = self.run_dir / "logs" / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    # -- jobs -----------------------------------------------------------------------------------

    def submit(self, c: httpx.Client, body: dict[str, Any], retry_s: float = 30, **headers: str) -> dict[str, Any]:
        """POST until accepted (a restarting gateway refuses connections for a moment)."""
        deadline = time.monotonic() + retry_s
        while True:
            try:
                resp = c.post("/rearrange", json=body, headers=headers)
                if resp.status_code == 202:
                    return resp.json()
                if resp.status_code < 500:
                    raise AssertionError(f"POST refused: {resp.status_code} {resp.text}")
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise TimeoutError("the gateway did not accept the job")
            time.sleep(0.1)

    def status(self, c: httpx.Client, job_id: str) -> dict[str, Any] | None:
        try:
            resp = c.get(f"/jobs/{job_id}")
        except httpx.TransportError:
            return None
        return resp.json() if resp.status_code == 200 else None

    def wait_done(self, c: httpx.Client, job_id: str, timeout: float = 60) -> dict[str, Any]:
        def done() -> dict[str, Any] | None:
            st = self.status(c, job_id)
            return st if st and st["status"] in ("succeeded", "failed") else None

        return wait_for(done, timeout, f"job {job_id} to end", poll=0.1)

    def wait_stage_running(self, c: httpx.Client, job_id: str, stage: str, timeout: float = 30) -> dict[str, Any]:
        def running() -> dict[str, Any] | None:
            st = self.status(c, job_id)
            return st if st and st["stages"][stage]["status"] == "running" else None

        return wait_for(running, timeout, f"{stage} of {job_id} to run", poll=0.02)
