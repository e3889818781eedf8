"""API keys (constant-time comparison) and a per-key fixed-window rate limit kept in Redis."""

from __future__ import annotations

import hashlib
import hmac
import time

from fastapi import Request

from favor.queue.store import RateArgs
from gateway.problems import HeaderedProblem, ProblemResponse, problem_response
from gateway.settings import GatewaySettings
from gateway.store import AsyncJobStore, OverRateLimit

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


class RateLimiter:
    """Per-caller fixed-window limit (``rate_limit_per_minute``), counted in Redis, so every gateway
    replica shares one count per caller.

    The job routes count a request in the script they run anyway (:meth:`args` for its arguments;
    the script answers "limited" instead of doing the work): one round trip for the count and the
    work.  Requests refused before their script runs (a malformed body, an unknown job id) and the
    routes without a script are counted with :meth:`check`, so every request counts, as before.
    A caller found over the limit is remembered for the rest of that window: its further requests
    are refused at once, before parsing or Redis (its count can only grow within the window, so
    the answer would be the same).
    """

    def __init__(self, store: AsyncJobStore, settings: GatewaySettings) -> None:
        self.store, self.limit = store, settings.rate_limit_per_minute
        self._over: dict[str, int] = {}  # caller -> the window in which it went over

    def refuse_known(self, who: str) -> None:
        """429 for a caller already over the limit in this window (no Redis)."""
        if self._over and self._over.get(who) == int(time.time() // 60):
            raise self._problem()

    def args(self, who: str) -> RateArgs | None:
        """Where the route's script counts this request; ``None`` when rate limiting is off."""
        if self.limit <= 0:
            return None
        window = int(time.time() // 60)
        return RateArgs(self.store.keys.rate(who, window), self.limit, window, who)

    def refused(self, rate: RateArgs) -> HeaderedProblem:
        """The 429 for a request its script found over the limit; the caller is remembered."""
        if len(self._over) >= 10_000:
            self._over = {k: w for k, w in self._over.items() if w >= rate.window}
            if len(self._over) >= 10_000:
                self._over.clear()
        self._over[rate.caller] = rate.window
        return self._problem()

    async def check(self, who: str) -> None:
        """Count a request in its own round trip (routes without a counting script); 429 when over."""
        rate = self.args(who)
        if rate is not None and await self.store.hit_rate(rate.key) > rate.limit:
            raise self.refused(rate)

    def _problem(self) -> HeaderedProblem:
        retry = max(1, int(60 - time.time() % 60))
        return HeaderedProblem(
            "rate-limited",
            f"more than {self.limit} requests in this minute; retry in {retry} s",
            429,
            headers={"Retry-After": str(retry)},
        )


async def over_rate_limit(request: Request, exc: OverRateLimit) -> ProblemResponse:
    """The exception handler of :class:`OverRateLimit` (a route's script found the caller over
    its limit): 429 with ``Retry-After``, and the caller remembered by the app's limiter."""
    err = request.app.state.limiter.refused(exc.rate)
    return problem_response(err, request, err.headers)
