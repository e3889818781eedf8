"""Run docker-compose.yml's services as local processes: ``make up`` / ``make down``.

    python scripts/localrun.py up [--scale keyframe=2,inbetween=2] [--foreground]
    python scripts/localrun.py down
    python scripts/localrun.py status

Commands, environment and restart policies come from docker-compose.yml (``${VAR:-default}``
interpolated from the environment), with local defaults FAVOR_BIND_HOST=127.0.0.1 and
FAVOR_REDIS_URL=redis://127.0.0.1:6379/0.  Each replica gets FAVOR_REPLICA_NAME=<service>-<n> (its
stable Redis consumer name) and, for n > 1, every non-zero ``*_HEALTH_PORT`` raised by 100·(n-1).  A
supervisor process restarts replicas as compose's policy would (``on-failure``: non-zero exit;
``unless-stopped``/``always``: any exit), except exit 78, a worker refusing to start for a stage
this build lacks.  Redis is started from its compose command only when nothing answers at
FAVOR_REDIS_URL.  Pid files: ``$FAVOR_RUN_DIR/<service>-<n>.pid`` (default ``.run/``), logs beside them.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parent.parent
EX_CONFIG = 78
LOCAL_DEFAULTS = {"FAVOR_BIND_HOST": "127.0.0.1", "FAVOR_REDIS_URL": "redis://127.0.0.1:6379/0"}
_VAR = re.compile(r"\$(?:(\$)|\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?-)([^}]*))?\}|([A-Za-z_][A-Za-z0-9_]*))")


def interpolate(value: str, env: dict[str, str]) -> str:
    """Compose's variable syntax: $VAR, ${VAR}, ${VAR:-default}, ${VAR-default}, $$."""

    def sub(m: re.Match[str]) -> str:
        if m.group(1):
            return "$"
        name = m.group(2) or m.group(5)
        op, default = m.group(3), m.group(4) or ""
        if op == ":-":
            return env.get(name) or default
        if op == "-":
            return env.get(name, default)
        return env.get(name, "")

    return _VAR.sub(sub, value)


@dataclass
class Replica:
    service: str
    index: int
    argv: list[str]
    env: dict[str, str]
    restart: str
    grace_s: float
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    started: float = 0.0
    backoff: float = 0.5
    next_start: float = 0.0
    given_up: bool = False
    log: Any = field(default=None, repr=False)

    @property
    def name(self) -> str:
        return f"{self.service}-{self.index}"


def run_dir() -> Path:
    return Path(os.environ.get("FAVOR_RUN_DIR", ROOT / ".run")).resolve()


def load_compose(path: Path) -> dict[str, Any]:
    with path.open() as f:
        return yaml.safe_load(f)


def _duration(text: str | None, default: float) -> float:
    if not text:
        return default
    total, units = 0.0, {"h": 3600, "m": 60, "s": 1, "ms": 0.001}
    for num, unit in re.findall(r"([\d.]+)(ms|h|m|s)", str(text)):
        total += float(num) * units[unit]
    return total or default


def _redis_addr(url: str) -> tuple[str, int]:
    m = re.match(r"rediss?://(?:[^@/]*@)?([^:/]+)(?::(\d+))?", url)
    return (m.group(1), int(m.group(2) or 6379)) if m else ("127.0.0.1", 6379)


def _reachable(host: str, port: int) -> bool:
    with contextlib.suppress(OSError), socket.create_connection((host, port), timeout=0.5):
        return True
    return False


def plan(compose: dict[str, Any], scale: dict[str, int], env: dict[str, str]) -> list[Replica]:
    replicas: list[Replica] = []
    for service, spec in compose["services"].items():
        argv = [interpolate(str(a), env) for a in spec.get("command") or []]
        if not argv:
            raise SystemExit(f"service {service} has no command in docker-compose.yml")
        service_env = {k: interpolate(str(v), env) for k, v in (spec.get("environment") or {}).items()}
        count = scale.get(service, 1)
        if service == "redis":
            host, port = _redis_addr(env["FAVOR_REDIS_URL"])
            if _reachable(host, port):
                continue
            data = run_dir() / "redis"
            data.mkdir(parents=True, exist_ok=True)
            argv += ["--port", str(port), "--bind", "127.0.0.1", "--dir", str(data)]
            count = 1
        elif argv[0] == "python":
            argv[0] = sys.executable
        if service == "gateway" and count > 1:
            raise SystemExit("the gateway listens on one port locally; scale it with docker compose instead")
        for n in range(1, count + 1):
            e = {**os.environ, **service_env, "FAVOR_REPLICA_NAME": f"{service}-{n}"}
            for k, v in service_env.items():
                if k.endswith("_HEALTH_PORT") and v.isdigit() and v != "0":
                    e[k] = str(int(v) + 100 * (n - 1))
            replicas.append(
                Replica(
                    service,
                    n,
                    argv,
                    e,
                    spec.get("restart", "no"),
                    min(_duration(spec.get("stop_grace_period"), 10.0), 60.0),
                )
            )
    return replicas


class Supervisor:
    def __init__(self, replicas: list[Replica]) -> None:
        self.replicas = replicas
        self.dir = run_dir()
        self.stopping = False

    def start(self, r: Replica) -> None:
        logs = self.dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        r.log = (logs / f"{r.name}.log").open("ab")
        r.proc = subprocess.Popen(
            r.argv, cwd=ROOT, env=r.env, stdout=r.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )
        r.started = time.monotonic()
        (self.dir / f"{r.name}.pid").write_text(f"{r.proc.pid}\n")

    def should_restart(self, r: Replica, rc: int) -> bool:
        if rc == EX_CONFIG or self.stopping:
            return False
        if r.restart in ("always", "unless-stopped"):
            return True
        return r.restart.startswith("on-failure") and rc != 0

    def loop(self) -> None:
        signal.signal(signal.SIGTERM, lambda *_: setattr(self, "stopping", True))
        signal.signal(signal.SIGINT, lambda *_: setattr(self, "stopping", True))
        order = sorted(self.replicas, key=lambda r: r.service != "redis")
        for r in order:
            self.start(r)
            if r.service == "redis":
                port = int(r.argv[r.argv.index("--port") + 1])
                _wait_for(lambda port=port: _reachable("127.0.0.1", port), 20)
        while not self.stopping:
            now = time.monotonic()
            for r in self.replicas:
                if r.proc is None:
                    if not r.given_up and now >= r.next_start:
                        self.start(r)
                    continue
                rc = r.proc.poll()
                if rc is None:
                    if now - r.started > 10:
                        r.backoff = 0.5
                    continue
                r.log.close()
                (self.dir / f"{r.name}.pid").unlink(missing_ok=True)
                r.proc = None
                if self.should_restart(r, rc):
                    r.restarts += 1
                    r.next_start = now + r.backoff
                    r.backoff = min(r.backoff * 2, 10.0)
                    _say(f"{r.name} exited with {rc}; restarting in {r.next_start - now:.1f} s")
                else:
                    r.given_up = True
                    _say(f"{r.name} exited with {rc}; not restarting (policy {r.restart})")
            time.sleep(0.1)
        self.stop_all()

    def stop_all(self) -> None:
        live = [r for r in self.replicas if r.proc is not None and r.proc.poll() is None]
        # workers and gateway first, redis last (so in-flight stages can still commit)
        for group in ([r for r in live if r.service != "redis"], [r for r in live if r.service == "redis"]):
            for r in group:
                r.proc.send_signal(signal.SIGTERM)  # type: ignore[union-attr]
            for r in group:
                try:
                    r.proc.wait(timeout=r.grace_s)  # type: ignore[union-attr]
                except subprocess.TimeoutExpired:
                    r.proc.kill()  # type: ignore[union-attr]
                    r.proc.wait()  # type: ignore[union-attr]
        for r in self.replicas:
            (self.dir / f"{r.name}.pid").unlink(missing_ok=True)


def _say(msg: str) -> None:
    sys.stderr.write(f"localrun: {msg}\n")
    sys.stderr.flush()


def _wait_for(check: Any, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if check():
            return True
        time.sleep(0.1)
    return False


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def parse_scale(values: list[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for item in ",".join(values).replace(" ", ",").split(","):
        if not item:
            continue
        name, _, n = item.partition("=")
        if not n.isdigit() or int(n) < 1:
            raise SystemExit(f"bad --scale {item!r}: use service=N with N >= 1")
        out[name] = int(n)
    return out


def cmd_up(args: argparse.Namespace) -> int:
    compose = load_compose(Path(args.file))
    scale = parse_scale(args.scale + ([os.environ["SCALE"]] if os.environ.get("SCALE") else []))
    unknown = set(scale) - set(compose["services"])
    if unknown:
        have = ", ".join(compose["services"])
        raise SystemExit(f"unknown service(s) {', '.join(sorted(unknown))}; compose has {have}")
    d = run_dir()
    d.mkdir(parents=True, exist_ok=True)
    sup_pid = d / "localrun.pid"
    if sup_pid.exists() and _alive(int(sup_pid.read_text())):
        raise SystemExit(f"already up (supervisor pid {sup_pid.read_text().strip()}); run `make down` first")
    env = {**LOCAL_DEFAULTS, **{k: v for k, v in os.environ.items() if v}}
    replicas = plan(compose, scale, env)
    if args.foreground or args.supervise:
        sup_pid.write_text(f"{os.getpid()}\n")
        try:
            Supervisor(replicas).loop()
        finally:
            sup_pid.unlink(missing_ok=True)
        return 0
    log = (d / "localrun.log").open("ab")
    argv = [sys.executable, __file__, "up", "--supervise", "-f", args.file]
    argv += [f"--scale={s}" for s in args.scale]
    proc = subprocess.Popen(
        argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
    )
    port = env.get("FAVOR_GATEWAY_PORT", "8000")
    url = f"http://127.0.0.1:{port}/readyz"

    def ready() -> bool:
        with contextlib.suppress(OSError), urllib.request.urlopen(url, timeout=1) as resp:
            return resp.status == 200
        return False

    if not _wait_for(lambda: ready() or proc.poll() is not None, args.timeout) or proc.poll() is not None:
        _say(f"the gateway did not become ready at {url}; see {d}/logs/ (stopping)")
        cmd_down(args)
        return 1
    names = ", ".join(f"{r.name}" for r in replicas)
    _say(f"up: {names}; gateway http://127.0.0.1:{port}  (logs in {d}/logs, `make down` stops)")
    return 0


def cmd_down(args: argparse.Namespace) -> int:
    d = run_dir()
    sup_pid = d / "localrun.pid"
    if sup_pid.exists():
        pid = int(sup_pid.read_text())
        if _alive(pid):
            os.kill(pid, signal.SIGTERM)
            if not _wait_for(lambda: not _alive(pid), 90):
                os.kill(pid, signal.SIGKILL)
        sup_pid.unlink(missing_ok=True)
    # replicas left by a supervisor that was itself killed: stop exactly the recorded pids
    for pidfile in d.glob("*-*.pid"):
        with contextlib.suppress(ValueError, ProcessLookupError):
            pid = int(pidfile.read_text())
            if _alive(pid) and str(ROOT) in Path(f"/proc/{pid}/cwd").resolve().as_posix():
                os.kill(pid, signal.SIGTERM)
                if not _wait_for(lambda pid=pid: not _alive(pid), 15):
                    os.kill(pid, signal.SIGKILL)
        pidfile.unlink(missing_ok=True)
    _say("down")
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    for pidfile in sorted(run_dir().glob("*.pid")):
        pid = int(pidfile.read_text())
        sys.stdout.write(f"{pidfile.stem:20s} pid {pid:7d} {'running' if _alive(pid) else 'dead'}\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("command", choices=["up", "down", "status"])
    p.add_argument("-f", "--file", default=str(ROOT / "docker-compose.yml"))
    p.add_argument("--scale", action="append", default=[], metavar="SVC=N[,SVC=N]")
    p.add_argument("--foreground", action="store_true", help="supervise in this process (Ctrl-C stops)")
    p.add_argument("--supervise", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the gateway to be ready")
    args = p.parse_args(argv)
    return {"up": cmd_up, "down": cmd_down, "status": cmd_status}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
