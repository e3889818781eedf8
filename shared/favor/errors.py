"""One error base for the whole library, carrying an RFC 9457 problem.

Every failure a user can cause is a :class:`FavorError` with a stable
``type`` slug.  The CLI prints ``problem()`` and exits 2; the gateway maps
``status`` to the HTTP status code.  Nothing else decides how errors look.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

PROBLEM_BASE = "https://favorite.dev/problems/"


@dataclass(frozen=True)
class FieldError:
    """One offending field: a JSON pointer-ish dotted location and a message."""

    loc: str
    msg: str

    def as_dict(self) -> dict[str, str]:
        return {"loc": self.loc, "msg": self.msg}


@dataclass
class FavorError(Exception):
    """A failure with a stable problem type (``invalid-scene``, ``object-not-found`` ...)."""

    type: str
    detail: str
    status: int = 422
    title: str | None = None
    errors: list[FieldError] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        super().__init__(self.detail)

    def __str__(self) -> str:
        return f"{self.type}: {self.detail}"

    def problem(self, instance: str | None = None) -> dict[str, Any]:
        """The RFC 9457 problem body (``application/problem+json``)."""
        body: dict[str, Any] = {
            "type": PROBLEM_BASE + self.type,
            "title": self.title or self.type.replace("-", " ").capitalize(),
            "status": self.status,
            "detail": self.detail,
        }
        if instance:
            body["instance"] = instance
        if self.errors:
            body["errors"] = [e.as_dict() for e in self.errors]
        body.update(self.extra)
        return body


def invalid_scene(detail: str, errors: list[FieldError] | None = None) -> FavorError:
    return FavorError("invalid-scene", detail, 422, "Invalid scene", errors or [])


def invalid_request(detail: str, errors: list[FieldError] | None = None) -> FavorError:
    return FavorError("invalid-request", detail, 422, "Invalid request", errors or [])
