"""A worker's HTTP side door: ``/healthz``, ``/readyz`` (Redis reachable, and the worker's optional
capabilities, :mod:`services.capabilities`) and ``/metrics``."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from prometheus_client import CollectorRegistry, generate_latest


def serve_health(
    host: str,
    port: int,
    alive: Callable[[], bool],
    ready: Callable[[], bool],
    registry: CollectorRegistry,
    capabilities: dict[str, dict[str, object]] | None = None,
) -> ThreadingHTTPServer:
    """Start the server in a daemon thread; ``port=0`` picks a free one (see ``server_port``).
    ``capabilities`` (name -> {available, detail}) is part of every ``/readyz`` answer."""

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            if self.path == "/healthz":
                self._json(200 if alive() else 503, {"status": "ok" if alive() else "stopping"})
            elif self.path == "/readyz":
                ok = ready()
                body: dict[str, object] = {"status": "ready" if ok else "redis unreachable"}
                if capabilities is not None:
                    body["capabilities"] = capabilities
                self._json(200 if ok else 503, body)
            elif self.path == "/metrics":
                self._send(200, generate_latest(registry), "text/plain; version=0.0.4; charset=utf-8")
            else:
                self._json(404, {"status": "not found"})

        def _json(self, code: int, body: dict[str, object]) -> None:
            self._send(code, json.dumps(body).encode(), "application/json")

        def _send(self, code: int, data: bytes, ctype: str) -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, format: str, *args: object) -> None:  # probes are not news
            return

    server = ThreadingHTTPServer((host, port), Handler)
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, name="health", daemon=True).start()
    return server
