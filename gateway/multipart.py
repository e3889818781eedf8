"""The body of ``POST /captures``: one ``multipart/form-data`` upload, read within its limits.

Parts: ``file`` (required: the capture, a file part with a file name) and ``options`` (optional:
the :class:`favor.schemas.ingest.IngestOptions` as JSON, a plain field or a file part).  Nothing
else.  The body is counted as it arrives and refused (413) as soon as it passes the limit, before
it is all read; python-multipart (through Starlette's parser) splits it, spooling the file part
to a temporary file past 1 MiB.

Failures, each an RFC 9457 problem: not multipart (415 ``unsupported-media-type``), a broken body
(400 ``invalid-multipart``), a missing, empty or repeated part, an unknown part, options that are
not JSON or do not validate (422 ``invalid-request`` naming the field, ``options.fps``), too
large (413 ``payload-too-large``).
"""

from __future__ import annotations

import hashlib
from collections.abc import AsyncGenerator
from dataclasses import dataclass

from starlette.datastructures import UploadFile
from starlette.formparsers import MultiPartException, MultiPartParser
from starlette.requests import Request

from favor.errors import FavorError, FieldError, invalid_request
from favor.schemas.captures import FILENAME_PATTERN, CaptureRequest, options_from_obj
from favor.schemas.ingest import IngestOptions
from favor.schemas.validate import parse_json

OPTIONS_MAX_BYTES = 8 * 1024 * 1024
"""Largest ``options`` part (it may carry a scene)."""

PARTS = ("file", "options")


@dataclass
class CaptureUpload:
    """A parsed upload: the stored request and the file's bytes."""

    request: CaptureRequest
    data: bytes


def _too_large(limit: int, declared: str | None = None) -> FavorError:
    said = f"the body is {declared} bytes" if declared else "the body is over the limit"
    return FavorError(
        "payload-too-large",
        f"{said}; captures up to {limit} bytes are accepted (FAVOR_GATEWAY_MAX_CAPTURE_BYTES)",
        413,
        extra={"limit_bytes": limit},
    )


async def _limited(request: Request, limit: int) -> AsyncGenerator[bytes, None]:
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise _too_large(limit)
        yield chunk


def _base_name(name: str) -> str:
    import re

    base = name.replace("\\", "/").rsplit("/", 1)[-1].strip()
    if not re.match(FILENAME_PATTERN, base):
        raise invalid_request(
            "the file part's file name must be 1 to 255 characters without control characters",
            [FieldError("file", "invalid file name")],
        )
    return base


async def read_capture_upload(request: Request, limit: int) -> CaptureUpload:
    """Parse and check ``POST /captures``'s body; ``limit`` bounds the whole body in bytes."""
    ctype = request.headers.get("content-type", "")
    if ctype.split(";")[0].strip().lower() != "multipart/form-data":
        raise FavorError(
            "unsupported-media-type",
            f"the body must be multipart/form-data (a 'file' part and an optional 'options' part), "
            f"not {ctype.split(';')[0].strip()!r}",
            415,
        )
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise _too_large(limit, declared)
    parser = MultiPartParser(
        request.headers, _limited(request, limit), max_files=2, max_fields=2, max_part_size=OPTIONS_MAX_BYTES
    )
    try:
        form = await parser.parse()
    except MultiPartException as e:
        raise FavorError("invalid-multipart", f"the multipart body cannot be read: {e}", 400) from e
    try:
        return await _from_form(list(form.multi_items()))
    finally:
        await form.close()


async def _from_form(items: list[tuple[str, str | UploadFile]]) -> CaptureUpload:
    names = [name for name, _ in items]
    unknown = [n for n in names if n not in PARTS]
    if unknown:
        raise invalid_request(
            f"unknown part {unknown[0][:64]!r}; the parts are 'file' and 'options'",
            [FieldError(n[:64], "unknown part") for n in unknown],
        )
    for n in PARTS:
        if names.count(n) > 1:
            raise invalid_request(f"the {n!r} part is given {names.count(n)} times", [FieldError(n, "repeated")])
    parts = dict(items)
    upload = parts.get("file")
    if upload is None:
        raise invalid_request("the 'file' part (the capture) is missing", [FieldError("file", "required")])
    if not isinstance(upload, UploadFile) or upload.filename is None:
        raise invalid_request(
            "the 'file' part must be a file (Content-Disposition with a filename)", [FieldError("file", "not a file")]
        )
    data = await upload.read()
    if not data:
        raise FavorError("invalid-capture", "the uploaded file is empty", 422, "Invalid capture")
    options = await _options(parts.get("options"))
    request = CaptureRequest(
        filename=_base_name(upload.filename),
        size=len(data),
        sha256=hashlib.sha256(data).hexdigest(),
        options=options,
    )
    return CaptureUpload(request, data)


async def _options(part: str | UploadFile | None) -> IngestOptions:
    if part is None:
        return IngestOptions()
    raw = await part.read() if isinstance(part, UploadFile) else part.encode()
    if len(raw) > OPTIONS_MAX_BYTES:
        raise FavorError("payload-too-large", f"the options part is over {OPTIONS_MAX_BYTES} bytes", 413)
    if not raw.strip():
        return IngestOptions()
    try:
        obj = parse_json(raw, what="options part")
    except FavorError as e:
        raise invalid_request(e.detail, [FieldError("options", e.detail)]) from e
    return options_from_obj(obj)
