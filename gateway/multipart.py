"""The body of ``POST /captures``: one ``multipart/form-data`` upload, read within its limits.

Parts: ``file`` (required: the capture, a file part with a file name) and ``options`` (optional:
the :class:`favor.schemas.ingest.IngestOptions` as JSON, a plain field or a file part).  Nothing
else.  The body is counted as it arrives and refused (413) as soon as it passes the limit, before
it is all read; python-multipart's parser splits it as it comes, each part gathered in memory
(the limit bounds it; no temporary files and no thread hop per chunk, which made Starlette's own
form parser take ~0.9-1.4 s of a 63 MiB upload here, against ~0.1 s for this).

Failures, each an RFC 9457 problem: not multipart (415 ``unsupported-media-type``), a broken body
(400 ``invalid-multipart``), a missing, empty or repeated part, an unknown part, options that are
not JSON or do not validate (422 ``invalid-request`` naming the field, ``options.fps``), too
large (413 ``payload-too-large``).
"""

from __future__ import annotations

import asyncio
import hashlib
import re
from dataclasses import dataclass, field

from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.requests import Request

from favor.errors import FavorError, FieldError, invalid_request
from favor.schemas.captures import FILENAME_PATTERN, CaptureRequest, options_from_obj
from favor.schemas.ingest import IngestOptions
from favor.schemas.validate import parse_json

OPTIONS_MAX_BYTES = 8 * 1024 * 1024
"""Largest ``options`` part (it may carry a scene)."""

PARTS = ("file", "options")
MAX_PARTS = 8
"""Parts read at most (two are used; a body of many tiny parts is refused early)."""


@dataclass
class CaptureUpload:
    """A parsed upload: the stored request and the file's bytes."""

    request: CaptureRequest
    data: bytes


@dataclass
class _Part:
    name: str | None = None
    filename: str | None = None
    data: bytearray = field(default_factory=bytearray)


def _too_large(limit: int, declared: str | None = None) -> FavorError:
    said = f"the body is {declared} bytes" if declared else "the body is over the limit"
    return FavorError(
        "payload-too-large",
        f"{said}; captures up to {limit} bytes are accepted (FAVOR_GATEWAY_MAX_CAPTURE_BYTES)",
        413,
        extra={"limit_bytes": limit},
    )


def _broken(detail: str) -> FavorError:
    return FavorError("invalid-multipart", f"the multipart body cannot be read: {detail}", 400)


class _Collector:
    """python-multipart callbacks gathering each part's headers and bytes in memory (the body is
    bounded by the limit already: no temporary files, no thread hops per chunk)."""

    def __init__(self) -> None:
        self.parts: list[_Part] = []
        self._field = bytearray()
        self._value = bytearray()
        self._headers: dict[bytes, bytes] = {}

    def callbacks(self) -> dict[str, object]:
        return {
            "on_part_begin": self._begin,
            "on_part_data": self._data,
            "on_header_field": lambda d, a, b: self._field.extend(d[a:b]),
            "on_header_value": lambda d, a, b: self._value.extend(d[a:b]),
            "on_header_end": self._header_end,
            "on_headers_finished": self._headers_finished,
        }

    def _begin(self) -> None:
        if len(self.parts) >= MAX_PARTS:
            raise _broken(f"more than {MAX_PARTS} parts")
        self.parts.append(_Part())
        self._headers = {}

    def _data(self, data: bytes, start: int, end: int) -> None:
        part = self.parts[-1]
        if part.filename is None and len(part.data) + end - start > OPTIONS_MAX_BYTES:
            raise FavorError("payload-too-large", f"a non-file part is over {OPTIONS_MAX_BYTES} bytes", 413)
        part.data.extend(data[start:end])

    def _header_end(self) -> None:
        self._headers[bytes(self._field).lower()] = bytes(self._value)
        self._field.clear()
        self._value.clear()

    def _headers_finished(self) -> None:
        disposition, params = parse_options_header(self._headers.get(b"content-disposition", b""))
        if disposition != b"form-data" or b"name" not in params:
            raise _broken("each part needs 'Content-Disposition: form-data; name=...'")
        part = self.parts[-1]
        part.name = params[b"name"].decode("utf-8", "replace")
        if b"filename" in params:
            part.filename = params[b"filename"].decode("utf-8", "replace")


async def read_capture_upload(request: Request, limit: int) -> CaptureUpload:
    """Parse and check ``POST /captures``'s body; ``limit`` bounds the whole body in bytes."""
    ctype = request.headers.get("content-type", "")
    media, params = parse_options_header(ctype)
    if media != b"multipart/form-data":
        raise FavorError(
            "unsupported-media-type",
            f"the body must be multipart/form-data (a 'file' part and an optional 'options' part), "
            f"not {ctype.split(';')[0].strip()!r}",
            415,
        )
    boundary = params.get(b"boundary")
    if not boundary:
        raise _broken("the Content-Type has no boundary")
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise _too_large(limit, declared)
    collector = _Collector()
    try:
        parser = MultipartParser(boundary, collector.callbacks())  # type: ignore[arg-type]
        size = 0
        async for chunk in request.stream():
            size += len(chunk)
            if size > limit:
                raise _too_large(limit)
            parser.write(chunk)
        parser.finalize()
    except (MultipartParseError, ValueError) as e:
        raise _broken(str(e) or type(e).__name__) from e
    return await _from_parts(collector.parts)


async def _from_parts(parts: list[_Part]) -> CaptureUpload:
    names = [p.name or "" for p in parts]
    unknown = [n for n in names if n not in PARTS]
    if unknown:
        raise invalid_request(
            f"unknown part {unknown[0][:64]!r}; the parts are 'file' and 'options'",
            [FieldError(n[:64], "unknown part") for n in unknown],
        )
    for n in PARTS:
        if names.count(n) > 1:
            raise invalid_request(f"the {n!r} part is given {names.count(n)} times", [FieldError(n, "repeated")])
    by_name = {p.name: p for p in parts}
    upload = by_name.get("file")
    if upload is None:
        raise invalid_request("the 'file' part (the capture) is missing", [FieldError("file", "required")])
    if upload.filename is None:
        raise invalid_request(
            "the 'file' part must be a file (Content-Disposition with a filename)", [FieldError("file", "not a file")]
        )
    if not upload.data:
        raise FavorError("invalid-capture", "the uploaded file is empty", 422, "Invalid capture")
    data = bytes(upload.data)
    upload.data.clear()
    options = await _options(by_name.get("options"))
    # hashing 64 MiB takes ~0.1 s: off the event loop (hashlib releases the GIL)
    digest = await asyncio.to_thread(lambda: hashlib.sha256(data).hexdigest())
    request = CaptureRequest(filename=_base_name(upload.filename), size=len(data), sha256=digest, options=options)
    return CaptureUpload(request, data)


def _base_name(name: str) -> str:
    base = name.replace("\\", "/").rsplit("/", 1)[-1].strip()
    if not re.match(FILENAME_PATTERN, base):
        raise invalid_request(
            "the file part's file name must be 1 to 255 characters without control characters",
            [FieldError("file", "invalid file name")],
        )
    return base


async def _options(part: _Part | None) -> IngestOptions:
    if part is None:
        return IngestOptions()
    raw = bytes(part.data)
    if len(raw) > OPTIONS_MAX_BYTES:
        raise FavorError("payload-too-large", f"the options part is over {OPTIONS_MAX_BYTES} bytes", 413)
    if not raw.strip():
        return IngestOptions()
    try:
        obj = parse_json(raw, what="options part")
    except FavorError as e:
        raise invalid_request(e.detail, [FieldError("options", e.detail)]) from e
    options = options_from_obj(obj)
    markers = options.markers
    if isinstance(markers, str) and ("/" in markers or "\\" in markers or markers.lower().endswith(".json")):
        # the service never reads a marker map from its own disk (the stage checks presets too)
        raise invalid_request(
            "options.markers: a marker map path is not accepted over HTTP; send the map inline",
            [FieldError("options.markers", "a path; use 'auto', a preset name or an inline favor.marker-map/v1")],
        )
    return options
