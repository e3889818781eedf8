"""API keys (constant-time comparison) and a per-key fixed-window rate limit kept in Redis."""

from __future__ import annotations

import hashlib
import hmac
import time

from fastapi import Request

from gateway.problems import HeaderedProblem
from gateway.settings import GatewaySettings
from gateway.store import AsyncJobStore

API_KEY_HEADER = "X-API-Key"


def _presented_key(request: Request) -> str | None:
    key = request.headers.get(API_KEY_HEADER)
    if key is None:
        auth = request.headers.get("authorization", "")
        if auth[:7].lower() == "bearer ":
            key = auth[7:].strip()
    return key


def client_id(request: Request, settings: GatewaySettings) -> str:
    """Who is calling: a digest of the matching API key, or the client address when keys are off.

    Every configured key is compared (``hmac.compare_digest``), so timing does not reveal which
    key, or how much of one, matched.
    """
    if not settings.api_keys:
        return "addr-" + (request.client.host if request.client else "unknown")
    presented = (_presented_key(request) or "").encode()
    matched: str | None = None
    for secret in settings.api_keys:
        if hmac.compare_digest(presented, secret.get_secret_value().encode()) and matched is None:
            matched = hashlib.sha256(presented).hexdigest()[:16]
    if matched is None:
        raise HeaderedProblem(
            "unauthorized",
            f"a valid API key is required in the {API_KEY_HEADER} header (or Authorization: Bearer)",
            401,
            headers={"WWW-Authenticate": "Bearer"},
        )
    return "key-" + matched


async def check_rate(store: AsyncJobStore, client: str, settings: GatewaySettings) -> None:
    limit = settings.rate_limit_per_minute
    if limit <= 0:
        return
    now = time.time()
    window = int(now // 60)
    n = await store.hit_rate(client, window)
    if n > limit:
        retry = max(1, int(60 - now % 60))
        raise HeaderedProblem(
            "rate-limited",
            f"more than {limit} requests in this minute; retry in {retry} s",
            429,
            headers={"Retry-After": str(retry)},
        )
