"""``python -m gateway``: serve the API with uvicorn on FAVOR_GATEWAY_HOST:FAVOR_GATEWAY_PORT."""

from __future__ import annotations

import uvicorn

from gateway.settings import GatewaySettings


def main() -> None:
    s = GatewaySettings()
    uvicorn.run(
        "gateway.app:create_app",
        factory=True,
        host=s.host,
        port=s.port,
        workers=s.workers,
        proxy_headers=False,
        access_log=False,
        timeout_graceful_shutdown=10,
    )


if __name__ == "__main__":
    main()
