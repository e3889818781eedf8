"""Contracts of the capture routes (``POST /captures``, ``GET /captures/{id}``) and their job.

A capture job's stored request is a :class:`CaptureRequest`: the file's name, size and SHA-256
digest and the :class:`IngestOptions`; the file's bytes travel beside it as the job's payload (a
Redis key of their own, not JSON).  The digest is part of the request, so an ``Idempotency-Key``
replay with another file is a different body (422 ``idempotency-key-reused``).

The ``ingest`` stage's output (:data:`SEQUENCE_MEDIA_TYPE` inside) is
``{"motion": <favor.motion/v1> (when made), "report": <favor.ingest-report/v1>,
"sequence": {"media_type", "encoding": "base64", "bytes", "data"}}``: the motion member first, so
the gateway serves it by its byte span without decoding the output.
"""

from __future__ import annotations

from typing import Any, Literal, TypeVar

from pydantic import BaseModel, Field, ValidationError

from favor.errors import FieldError, invalid_request
from favor.schemas.api import JobStatus
from favor.schemas.common import StrictModel
from favor.schemas.ingest import IngestOptions, IngestReport

FILENAME_PATTERN = r"^[^/\\\x00-\x1f]{1,255}$"
"""A file's base name as a client sends it: no folders, no control characters."""

CAPTURE_SUFFIXES = (".c3d", ".npz", ".json")
"""The file types ingest reads (C3D, AMASS-style npz, favor.motion/v1 JSON)."""

SEQUENCE_MEDIA_TYPE: Literal["application/octet-stream"] = "application/octet-stream"

M = TypeVar("M", bound=BaseModel)


class CaptureRequest(StrictModel):
    """What a capture job stores as its request (the file itself is the job's payload)."""

    filename: str = Field(pattern=FILENAME_PATTERN, description="the uploaded file's base name")
    size: int = Field(ge=1, description="bytes of the file")
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$", description="SHA-256 of the file (hex)")
    options: IngestOptions = Field(default_factory=IngestOptions)


class CaptureAccepted(StrictModel):
    """The 202 answer of ``POST /captures``."""

    capture_id: str = Field(description="the capture's id (the job's id)")
    job_id: str
    status_url: str
    sequence_url: str
    motion_url: str
    report_url: str = Field(description="the same as status_url: the report is in the status once done")


class EncodedSequence(StrictModel):
    """The dataset sequence ``.npz`` (docs/contracts.md#dataset-sequence) inside the ``ingest`` stage's JSON output."""

    media_type: Literal["application/octet-stream"] = SEQUENCE_MEDIA_TYPE
    encoding: Literal["base64"] = "base64"
    bytes: int = Field(ge=0, description="length of the decoded file")
    data: str


class CaptureStatus(StrictModel):
    """``GET /captures/{id}``: the job's status, and the report once the ingest succeeded."""

    capture_id: str
    status: Literal["queued", "running", "succeeded", "failed"]
    job: JobStatus
    report: IngestReport | None = Field(None, description="favor.ingest-report/v1, once succeeded")
    error: dict[str, Any] | None = Field(None, description="the job's problem (RFC 9457) when it failed")
    sequence_url: str | None = Field(None, description="the sequence .npz, once succeeded")
    motion_url: str | None = Field(None, description="the favor.motion/v1 document, once succeeded")


def _validated(model: type[M], obj: Any, what: str, prefix: str) -> M:
    from favor.schemas.validate import field_errors

    if not isinstance(obj, dict):
        got = type(obj).__name__
        raise invalid_request(
            f"the {what} must be a JSON object, got {got}", [FieldError(prefix, "expected an object")]
        )
    try:
        return model.model_validate(obj)
    except ValidationError as e:
        errors = field_errors(e, prefix)
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise invalid_request(f"{errors[0].loc}: {errors[0].msg}{more}", errors) from e


def capture_request_from_obj(obj: Any) -> CaptureRequest:
    """A stored capture request, validated again (Redis is a boundary too)."""
    return _validated(CaptureRequest, obj, "capture request", "")


def options_from_obj(obj: Any) -> IngestOptions:
    """The ``options`` part of ``POST /captures``; field errors are named ``options.<field>``.

    Raises:
        FavorError: ``invalid-request`` (422) naming each offending field.
    """
    return _validated(IngestOptions, obj, "options part", "options")
