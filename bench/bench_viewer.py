"""The viewer's first frame (issue 17: within 1 s of page load): the gateway beside a plain file server.

    .venv/bin/python bench/bench_viewer.py [--loads 7]

A gateway (uvicorn, its own process, on the Redis of the integration tests) with one finished job
(the example can motion, as in tests/integration/test_viewer_browser.py), and a plain threaded file
server (``http.server``, its own process) serving the same page files and the same GLB bytes as a
file: the baseline, what serving costs when it is nothing but file reads.  Headless Chromium
(Debian's; software WebGL and compositing, the browser test's flags) opens ``/viewer?job={id}``
``--loads`` times on each, alternating, every load in a new browser context (an empty HTTP cache),
after one untimed load that starts Chromium's processes, and reads the page's own clock
(``favorViewer.timings`` and the Resource Timing entries, ms since navigation start).  The
gateway's first load is reported apart (``"gateway-first"``): its GLB is converted then; the later
loads find it in the gateway's cache.  A last line loads the page again in a context that has it
cached (``"gateway-repeat"``: the bundle from the HTTP cache).

One JSON line per server: medians of the first frame and of its parts, the CPU time Chromium's
processes and the server spent on a load, the load average of the machine while it ran and the
target (``first_frame_ms <= 1000``); then the gateway/baseline ratio of the first frame.
Skips (exit 0, one line saying why) without chromium or Redis.
"""

from __future__ import annotations

import argparse
import http.server
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
STATIC = ROOT / "gateway" / "static"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
VIEWPORT: Any = {"width": 1400, "height": 800}
TARGET_MS = 1000.0
# the page's clock: ms since navigation start of the HTML, the bundle, viewer.js running (three.js
# evaluated), the WebGL context, the GLB
# (the answer's last byte, then as an ArrayBuffer), GLTFLoader done and the first frame
READ_TIMINGS = """() => {
  const t = favorViewer.timings, nav = performance.getEntriesByType("navigation")[0];
  const res = (part) => performance.getEntriesByType("resource").find((e) => e.name.includes(part));
  const bundle = res("viewer.bundle.js"), glb = res("motion.glb");
  return {html: nav.responseEnd, bundle: bundle ? bundle.responseEnd : null, module: t.module, renderer: t.renderer,
          glb: glb ? glb.responseEnd : null, received: t.received, parsed: t.parsed,
          first_frame: favorViewer.firstFrameMs};
}"""
PARTS = ("html", "bundle", "module", "renderer", "glb", "received", "parsed", "first_frame")
CPU = ("browser_cpu", "server_cpu")  # CPU ms spent by Chromium's processes and by the server on a load


def serve_gateway(prefix: str, port: int) -> None:
    """The gateway of ``bench/bench_viewer.py``: its own process, the integration tests' Redis."""
    import uvicorn

    from gateway.app import create_app
    from gateway.settings import GatewaySettings
    from tests.integration.export_jobs import REDIS_URL, new_queue

    queue = new_queue().model_copy(update={"prefix": prefix})
    app = create_app(GatewaySettings(redis_url=REDIS_URL, rate_limit_per_minute=0), queue)
    uvicorn.run(app, host="127.0.0.1", port=port, log_level="warning")


def serve_files(port: int, glb: str) -> None:
    """The baseline: the viewer's files and one GLB, read from disk by ``http.server`` threads."""

    class Files(http.server.SimpleHTTPRequestHandler):
        def translate_path(self, path: str) -> str:
            path = path.split("?", 1)[0]
            if path == "/viewer":
                return str(STATIC / "viewer.html")
            if path.startswith("/jobs/") and path.endswith("/motion.glb"):
                return glb
            return super().translate_path(path.removeprefix("/viewer/static"))

        def log_message(self, *args: Any) -> None:
            pass

    handler = lambda *a, **kw: Files(*a, directory=str(STATIC), **kw)  # noqa: E731
    http.server.ThreadingHTTPServer(("127.0.0.1", port), handler).serve_forever()


def _spawn(*args: str) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "shared"), str(ROOT)])}
    return subprocess.Popen([sys.executable, __file__, *args], cwd=ROOT, env=env)


def _wait_up(url: str, proc: subprocess.Popen[bytes]) -> None:
    import httpx

    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"the server for {url} exited with {proc.returncode}")
        try:
            httpx.get(url, timeout=2)
            return
        except httpx.TransportError:
            time.sleep(0.1)
    raise SystemExit(f"{url} did not answer in 60 s")


def _cpu_s(names: tuple[str, ...] = ("chromium", "chrome"), pid: int | None = None) -> float:
    """CPU seconds (user + system, reaped children included) of this process's descendants whose
    name starts with one of ``names`` (Chromium's browser, renderer and GPU processes), or of ``pid``."""
    stats: dict[int, list[str]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                raw = (entry / "stat").read_text()
            except OSError:
                continue
            comm = raw[raw.index("(") + 1 : raw.rindex(")")]
            stats[int(entry.name)] = [comm, *raw[raw.rindex(")") + 2 :].split()]
    # after the name: state ppid ... utime(14) stime(15) cutime(16) cstime(17), 1-based from the pid

    def mine(p: int) -> bool:
        seen = 0
        while p in stats and seen < 64:
            if p == os.getpid():
                return True
            p, seen = int(stats[p][2]), seen + 1
        return False

    chosen = [pid] if pid is not None else [p for p, st in stats.items() if st[0].startswith(names) and mine(p)]
    ticks = sum(sum(int(v) for v in stats[p][12:16]) for p in chosen if p in stats)
    return ticks / os.sysconf("SC_CLK_TCK")


def _load(browser: Any, url: str, context: Any = None, server: int | None = None) -> dict[str, Any]:
    """One page load in a new browser context (or ``context``): the page's timings, the CPU time
    Chromium (and the ``server`` process) spent on it, and the load average."""
    own = context is None
    context = context or browser.new_context(viewport=VIEWPORT)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    load_avg = os.getloadavg()[0]
    cpu = (_cpu_s(), _cpu_s(pid=server) if server else 0.0)
    page.goto(url)
    page.wait_for_function("window.favorViewer && window.favorViewer.firstFrameMs !== null", timeout=120_000)
    timings: dict[str, Any] = page.evaluate(READ_TIMINGS)
    timings["browser_cpu"] = 1000 * (_cpu_s() - cpu[0])
    timings["server_cpu"] = 1000 * (_cpu_s(pid=server) - cpu[1]) if server else None
    page.close()
    if own:
        context.close()
    if errors:
        raise SystemExit(f"the page failed: {errors}")
    return {**timings, "load_avg": load_avg}


def _warm_up(browser: Any, url: str) -> None:
    """The page without a job (no GLB): Chromium's processes and SwiftShader started, untimed."""
    context = browser.new_context(viewport=VIEWPORT)
    page = context.new_page()
    page.goto(url)
    page.wait_for_function("window.favorViewer !== undefined", timeout=120_000)
    context.close()


def _line(server: str, loads: list[dict[str, Any]]) -> dict[str, Any]:
    def median(part: str) -> float | None:
        values = [x[part] for x in loads if x[part] is not None]
        return round(statistics.median(values), 1) if values else None

    first = median("first_frame")
    return {
        "bench": "viewer",
        "server": server,
        "loads": len(loads),
        **{f"{p}_ms": median(p) for p in PARTS + CPU},
        "first_frame_ms_all": [round(x["first_frame"]) for x in loads],
        "load_avg": round(statistics.median(x["load_avg"] for x in loads), 2),
        "target_ms": TARGET_MS,
        "ok": first is not None and first <= TARGET_MS,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loads", type=int, default=7, help="page loads on each server (after the first)")
    args = parser.parse_args()
    if CHROMIUM is None:
        print(json.dumps({"bench": "viewer", "skipped": "chromium is not installed (scripts/setup_system.sh)"}))
        return
    if not (STATIC / "vendor" / "viewer.bundle.js").exists():
        raise SystemExit("the viewer bundle is missing: run make setup-web (scripts/setup_web.sh)")
    import httpx
    import redis
    from playwright.sync_api import sync_playwright

    from tests.integration.export_jobs import (
        REDIS_URL,
        ExportWorker,
        drop_queue,
        new_queue,
        request_body,
        run_stages,
    )
    from tests.integration.stack import free_port
    from tests.integration.test_viewer_browser import CHROMIUM_ARGS  # software WebGL and compositing

    try:
        redis.Redis.from_url(REDIS_URL).ping()
    except redis.RedisError as e:
        print(json.dumps({"bench": "viewer", "skipped": f"Redis at {REDIS_URL} does not answer: {e}"}))
        return
    queue = new_queue()
    gw_port, files_port = free_port(), free_port()
    gateway = _spawn("--serve-gateway", queue.prefix, str(gw_port))
    files: subprocess.Popen[bytes] | None = None
    tmp = tempfile.TemporaryDirectory()
    try:
        gw = f"http://127.0.0.1:{gw_port}"
        _wait_up(f"{gw}/healthz", gateway)
        job = httpx.post(f"{gw}/rearrange", json=request_body(), timeout=30).json()["job_id"]
        run_stages(queue)
        # the job's GLB is converted by the export stage, in this process's thread (not the gateway's CPU)
        with ExportWorker(queue), sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                _warm_up(browser, f"{gw}/viewer")  # the browser's own start-up, untimed
                first = _load(browser, f"{gw}/viewer?job={job}", server=gateway.pid)  # the job's GLB is converted now
                glb = Path(tmp.name) / "motion.glb"
                glb.write_bytes(httpx.get(f"{gw}/jobs/{job}/motion.glb?scene=true", timeout=60).content)
                files = _spawn("--serve-files", str(files_port), str(glb))
                _wait_up(f"http://127.0.0.1:{files_port}/viewer", files)
                runs: dict[str, list[dict[str, Any]]] = {"gateway": [], "files": []}
                for _ in range(args.loads):
                    runs["gateway"].append(_load(browser, f"{gw}/viewer?job={job}", server=gateway.pid))
                    runs["files"].append(
                        _load(browser, f"http://127.0.0.1:{files_port}/viewer?job={job}", server=files.pid)
                    )
                context = browser.new_context(viewport=VIEWPORT)
                _load(browser, f"{gw}/viewer?job={job}", context)
                repeat = [_load(browser, f"{gw}/viewer?job={job}", context, gateway.pid) for _ in range(args.loads)]
                context.close()
            finally:
                browser.close()
        lines = [
            _line("gateway-first", [first]),
            _line("gateway", runs["gateway"]),
            _line("files", runs["files"]),
            _line("gateway-repeat", repeat),
        ]
        for line in lines:
            print(json.dumps(line))
        gw_ms, files_ms = lines[1]["first_frame_ms"], lines[2]["first_frame_ms"]
        print(json.dumps({"bench": "viewer", "ratio_gateway_over_files": round(gw_ms / files_ms, 3)}))
    finally:
        for proc in (gateway, files):
            if proc is not None:
                proc.terminate()
                proc.wait(10)
        drop_queue(queue)
        tmp.cleanup()


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--serve-gateway":
        serve_gateway(sys.argv[2], int(sys.argv[3]))
    elif len(sys.argv) == 4 and sys.argv[1] == "--serve-files":
        serve_files(int(sys.argv[2]), sys.argv[3])
    else:
        main()
