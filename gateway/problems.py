"""Every error the gateway answers is ``application/problem+json`` (RFC 9457), mapped here only."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from redis.exceptions import RedisError
from starlette.exceptions import HTTPException as StarletteHTTPException

from favor.errors import FavorError, FieldError

PROBLEM_JSON = "application/problem+json"

_HTTP_TYPES = {
    400: "bad-request",
    401: "unauthorized",
    403: "forbidden",
    404: "not-found",
    405: "method-not-allowed",
    406: "not-acceptable",
    409: "conflict",
    413: "payload-too-large",
    415: "unsupported-media-type",
    429: "rate-limited",
    501: "not-implemented",
}


@dataclass
class HeaderedProblem(FavorError):
    """A problem that needs response headers (``Retry-After``, ``WWW-Authenticate``)."""

    headers: dict[str, str] = field(default_factory=dict)


def job_not_finished(what: str, status: str, stage: str | None, headers: dict[str, str]) -> HeaderedProblem:
    """409 ``job-not-finished`` for ``what`` (e.g. ``"job 1234"``), queued or running at ``stage``."""
    return HeaderedProblem(
        "job-not-finished",
        f"{what} is {status} (stage {stage}); retry when it has succeeded",
        409,
        "Job not finished",
        extra={"job_status": status, "stage": stage},
        headers=headers,
    )


class StoredProblem(Exception):
    """A problem stored earlier (a failed job's ``error``): the answer is that problem, as it is
    (``relocate``: with the request's path as its ``instance``, for a problem of work the route
    handed to a worker, such as an export's)."""

    def __init__(self, problem: dict[str, Any], headers: dict[str, str] | None = None, relocate: bool = False) -> None:
        super().__init__(problem.get("detail", "failed"))
        self.problem, self.headers, self.relocate = problem, headers or {}, relocate


class ProblemResponse(JSONResponse):
    media_type = PROBLEM_JSON


def problem_response(err: FavorError, request: Request, headers: dict[str, str] | None = None) -> ProblemResponse:
    return ProblemResponse(err.problem(instance=request.url.path), status_code=err.status, headers=headers)


def raw_problem_response(
    problem: dict[str, Any], status: int | None = None, headers: dict[str, str] | None = None
) -> ProblemResponse:
    return ProblemResponse(problem, status_code=status or int(problem.get("status", 500)), headers=headers)


async def _favor(request: Request, exc: FavorError) -> ProblemResponse:
    return problem_response(exc, request, exc.headers if isinstance(exc, HeaderedProblem) else None)


async def _stored(request: Request, exc: StoredProblem) -> ProblemResponse:
    problem = {**exc.problem, "instance": request.url.path} if exc.relocate else exc.problem
    return raw_problem_response(problem, headers=exc.headers or None)


async def _validation(request: Request, exc: RequestValidationError) -> ProblemResponse:
    errors = [FieldError(".".join(str(p) for p in e["loc"]), e["msg"]) for e in exc.errors()]
    first = errors[0] if errors else FieldError("(root)", "invalid request")
    err = FavorError("invalid-request", f"{first.loc}: {first.msg}", 422, "Invalid request", errors)
    return problem_response(err, request)


async def _redis(request: Request, exc: RedisError) -> ProblemResponse:
    err = FavorError("unavailable", f"the job store is unavailable ({type(exc).__name__}); retry shortly", 503)
    return problem_response(err, request, {"Retry-After": "1"})


async def _http(request: Request, exc: StarletteHTTPException) -> ProblemResponse:
    slug = _HTTP_TYPES.get(exc.status_code, "http-error")
    err = FavorError(slug, str(exc.detail), exc.status_code)
    return problem_response(err, request, dict(exc.headers) if exc.headers else None)


def install(app: FastAPI) -> None:
    """Answer every error as a problem: the library's, a stored one, FastAPI's validation,
    Redis being away (503, ``Retry-After``) and Starlette's HTTP errors (404, 405...)."""
    app.exception_handler(FavorError)(_favor)
    app.exception_handler(StoredProblem)(_stored)
    app.exception_handler(RequestValidationError)(_validation)
    app.exception_handler(RedisError)(_redis)
    app.exception_handler(StarletteHTTPException)(_http)
