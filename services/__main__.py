"""``python -m services``: run the service named by ``FAVOR_SERVICE`` (the image's ``SERVICE`` build
argument, see the Dockerfile): the gateway or one stage's worker."""

from __future__ import annotations

import os
import runpy
import sys
from collections.abc import Mapping

SERVICES = {
    "gateway": "gateway",
    "grounding": "services.grounding.app",
    "keyframe": "services.keyframe.app",
    "inbetween": "services.inbetween.app",
    "ingest": "services.ingest.app",
    "export": "services.export.app",
}
"""Service name -> the module ``python -m`` runs (deploy/install.toml's ``module`` of each target)."""

WORKER_HEALTH_PORT = 8080
"""A worker's health port when ``FAVOR_<STAGE>_HEALTH_PORT`` is unset (WorkerSettings' default)."""


def service_name(env: Mapping[str, str]) -> str:
    name = env.get("FAVOR_SERVICE", "")
    if name not in SERVICES:
        raise SystemExit(f"FAVOR_SERVICE must be one of {', '.join(SERVICES)}; got {name!r}")
    return name


def health_url(name: str, env: Mapping[str, str]) -> str:
    """The URL the container's healthcheck asks: the gateway's ``/readyz``, a worker's ``/healthz``."""
    if name == "gateway":
        return f"http://127.0.0.1:{env.get('FAVOR_GATEWAY_PORT', '8000')}/readyz"
    port = env.get(f"FAVOR_{name.upper()}_HEALTH_PORT", str(WORKER_HEALTH_PORT))
    return f"http://127.0.0.1:{port}/healthz"


def main() -> None:
    name = service_name(os.environ)
    sys.argv = [SERVICES[name]]
    runpy.run_module(SERVICES[name], run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
