"""The motion in the formats AR apps and animation tools play, and the browser viewer (issue 17):
the conversion, its cache, and the viewer's page and files.  The routes are in
:mod:`gateway.routes.exports`:

- ``GET /jobs/{id}/motion.glb`` (``model/gltf-binary``), ``/motion.npz``, ``/motion.bvh`` and
  ``/motion.usdz`` (``model/vnd.usdz+zip``, when usd-core is installed): the job's motion (the same
  answers as ``/jobs/{id}/motion`` while it runs or when it failed) exported with
  :mod:`favor.export`; ``?scene=true`` adds the static scene to the GLB and the USDZ.
- ``GET /jobs/{id}/motion`` with ``Accept: model/gltf-binary`` preferred over JSON: the GLB
  (:func:`wants_glb`, called by that route).
- ``POST /exports/glb``: a ``favor.motion/v1`` body (a file dropped on the viewer) as GLB.
- ``GET /viewer``: the three.js page of ``gateway/static/`` (``/viewer?job={id}``), its files under
  ``/viewer/static/``.  The page loads one file, ``vendor/viewer.bundle.js`` (viewer.js, three and
  its add-ons minified by esbuild at ``make setup``; nothing comes from a CDN): a 0.17 MB gzip
  download instead of a 2.2 MB module graph of ~6 requests, each competing on this process's event
  loop with the job's GLB conversion.  The page names its files with a content version
  (``?v=``), so they are cached for a year (``immutable``); other static files are revalidated
  (ETag).

Exports are converted by the export worker (:class:`Exports`: one job of the ``export`` pipeline
each; the gateway imports no torch); the last few are kept (a finished job's motion never changes),
and one conversion per job and format serves every request that arrives while it runs.
"""

from __future__ import annotations

import asyncio
import base64
import hashlib
import mimetypes
import stat
from collections import OrderedDict
from pathlib import Path
from typing import Any

import anyio
from fastapi import Request, Response
from fastapi.responses import FileResponse
from pydantic_core import from_json
from starlette.datastructures import Headers, QueryParams
from starlette.staticfiles import NotModifiedResponse, StaticFiles
from starlette.types import Scope

from favor.errors import FavorError
from favor.export import MEDIA_TYPES
from favor.pipeline import PIPELINES
from gateway.problems import HeaderedProblem, StoredProblem
from gateway.settings import GatewaySettings
from gateway.store import AsyncJobStore

STATIC = Path(__file__).resolve().parent / "static"
BUNDLE = "vendor/viewer.bundle.js"  # scripts/setup_web.sh builds it (and BUNDLE + ".gz")
VERSIONED = (BUNDLE, "viewer.css")  # the files viewer.html names with ?v=
CACHE_SIZE = 8
YEAR_S = 365 * 24 * 3600
MAX_DROPPED_BYTES = 64 * 1024 * 1024
EXPORT_PIPELINE = "export"
EXPORT_STAGES = PIPELINES[EXPORT_PIPELINE].stages
_TRUE = {"1", "true", "yes"}
_FALSE = {"0", "false", "no", ""}


def _q_values(accept: str) -> dict[str, float]:
    """Media range -> quality of an ``Accept`` header (RFC 9110 §12.5.1); a bad q counts as 0."""
    out: dict[str, float] = {}
    for part in accept.split(","):
        fields = [f.strip() for f in part.split(";")]
        media = fields[0].lower()
        if not media:
            continue
        q = 1.0
        for param in fields[1:]:
            name, _, value = param.partition("=")
            if name.strip().lower() == "q":
                try:
                    q = min(max(float(value), 0.0), 1.0)
                except ValueError:
                    q = 0.0
        out[media] = max(q, out.get(media, 0.0))
    return out


def wants_glb(request: Request) -> bool:
    """Whether a ``/jobs/{id}/motion`` request's ``Accept`` prefers ``model/gltf-binary`` to JSON (a tie,
    ``*/*`` included, stays JSON).  The ``/motion.{fmt}`` routes call that route: never for them."""
    accept = request.headers.get("accept")
    if not accept or "gltf" not in accept.lower():
        return False
    if not request.scope["path"].endswith("/motion"):  # the scope's path: request.url parses a URL
        return False
    q = _q_values(accept)
    glb = q.get("model/gltf-binary", q.get("model/*", 0.0))
    json_q = max(q.get("application/json", 0.0), q.get("application/*", 0.0), q.get("*/*", 0.0))
    return glb > 0 and glb > json_q


def flag(request: Request, name: str) -> bool:
    """A ``true``/``false`` query parameter (absent: false); anything else is 400 ``invalid-query``."""
    raw = request.query_params.get(name)
    if raw is None or raw.lower() in _FALSE:
        return False
    if raw.lower() in _TRUE:
        return True
    raise FavorError("invalid-query", f"{name} must be true or false, got {raw[:32]!r}", 400)


class Exports:
    """The export work of one app: the job's stored request, the conversion, a small cache.

    A conversion is a job of the ``export`` pipeline (:mod:`favor.schemas.exports`): the gateway
    creates it with the motion's JSON as its payload, waits for its end as ``Prefer: wait`` does
    (a blocking read of its ``ended`` stream), takes the file from its output and deletes the job.
    The export worker (``services/export/app.py``) runs :func:`favor.export.formats.export_motion`,
    so the gateway imports no torch and the files are the ones it made itself before.
    """

    def __init__(self, store: AsyncJobStore, settings: GatewaySettings | None = None) -> None:
        settings = settings or GatewaySettings()
        self.store = store
        self.timeout_s = settings.export_timeout_s
        self.block_s = settings.sse_keepalive_s
        self.ttl_s = settings.export_ttl_s
        self._cache: OrderedDict[tuple[str, str, bool], bytes] = OrderedDict()
        self._running: dict[tuple[str, str, bool], asyncio.Future[bytes]] = {}

    async def job_request(self, job_id: str) -> tuple[Any, str]:
        """The job's scene (the stored JSON object) and instruction from its stored request (None, "" when gone)."""
        raw = await self.store.request_bytes(job_id)
        if raw is None:
            return None, ""
        obj = from_json(raw)
        return obj["scene"], str(obj.get("instruction", ""))

    async def convert(
        self, motion_json: bytes, fmt: str, scene: Any = None, instruction: str = "", include_static: bool = False
    ) -> bytes:
        """``motion_json`` as ``fmt``, converted by an export worker: one ``export`` job.

        Raises:
            StoredProblem: the conversion's own problem (``invalid-motion``, ...), answered as it is.
            FavorError: 503 ``export-unavailable`` when no export worker ended the job in time.
        """
        request = {"format": fmt, "include_static": include_static, "instruction": instruction, "scene": scene}
        created = await self.store.create(
            request, EXPORT_STAGES, None, pipeline=EXPORT_PIPELINE, payload=motion_json, ttl_s=self.ttl_s
        )
        st, blob, _ = await self.store.wait_result(created.job_id, self.timeout_s, self.block_s)
        if st is not None and st.status == "failed" and st.error:
            await self.store.drop(created.job_id)
            problem = {k: v for k, v in st.error.items() if k != "stage"}  # the worker's mark, not the route's
            raise StoredProblem(problem, relocate=True)
        if st is None or st.status != "succeeded" or blob is None:
            raise HeaderedProblem(
                "export-unavailable",
                f"no export worker converted the motion to {fmt} within {self.timeout_s:g} s "
                "(is the export service running?); retry shortly",
                503,
                "Export unavailable",
                headers={"Retry-After": "5"},
            )
        await self.store.drop(created.job_id)
        return base64.b64decode(from_json(blob)["data"])

    def cached(self, key: tuple[str, str, bool]) -> bytes | None:
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        return None

    async def _make(self, key: tuple[str, str, bool], motion_json: bytes) -> bytes:
        job_id, fmt, static = key
        scene, instruction = await self.job_request(job_id)
        if static and scene is None:
            raise FavorError("job-expired", f"the scene of job {job_id} is no longer stored", 410)
        data = await self.convert(motion_json, fmt, scene, instruction, static)
        self._cache[key] = data
        while len(self._cache) > CACHE_SIZE:
            self._cache.popitem(last=False)
        return data

    async def export(self, job_id: str, fmt: str, motion_json: bytes, static: bool) -> bytes:
        """The job's motion as ``fmt``: from the cache, from a conversion already running, or made."""
        key = (job_id, fmt, static)
        if (cached := self.cached(key)) is not None:
            return cached
        running = self._running.get(key)
        if running is None:
            running = asyncio.ensure_future(self._make(key, motion_json))
            self._running[key] = running
            running.add_done_callback(lambda done: self._finished(key, done))
        # shielded: a client that goes away does not cancel the conversion the others wait for
        return await asyncio.shield(running)

    def _finished(self, key: tuple[str, str, bool], done: asyncio.Future[bytes]) -> None:
        self._running.pop(key, None)
        if not done.cancelled():
            done.exception()  # retrieved: every waiter may have gone (the next request tries again)

    async def respond(
        self, job_id: str, fmt: str, motion_json: bytes, static: bool, headers: dict[str, str]
    ) -> Response:
        data = await self.export(job_id, fmt, motion_json, static)
        disposition = {"Content-Disposition": f'inline; filename="{job_id}.{fmt}"'}
        return Response(data, media_type=MEDIA_TYPES[fmt], headers={**headers, **disposition})


def _takes_gzip(accept_encoding: str) -> bool:
    q = _q_values(accept_encoding)
    return q.get("gzip", q.get("*", 0.0)) > 0


class ViewerStatic(StaticFiles):
    """The viewer's files: a ``.gz`` copy beside a file is sent to clients that accept gzip
    (``Content-Encoding: gzip``; the bundle's is made at set-up); ``?v=`` (the page's versioned
    names) is cached for a year, anything else revalidated with its ETag."""

    async def get_response(self, path: str, scope: Scope) -> Response:
        headers = Headers(scope=scope)
        response: Response | None = None
        if scope["method"] in ("GET", "HEAD") and _takes_gzip(headers.get("accept-encoding", "")):
            try:
                full, found = await anyio.to_thread.run_sync(self.lookup_path, path + ".gz")
            except (OSError, ValueError):
                found = None
            if found is not None and stat.S_ISREG(found.st_mode):
                media = mimetypes.guess_type(path)[0] or "application/octet-stream"  # the file's, not gzip's
                response = FileResponse(full, stat_result=found, media_type=media)
                response.headers["Content-Encoding"] = "gzip"
                if self.is_not_modified(response.headers, headers):
                    response = NotModifiedResponse(response.headers)
        if response is None:
            response = await super().get_response(path, scope)
            if path.endswith(".gz"):  # asked for by name: the gzip file itself, not what it holds
                response.headers["Content-Type"] = "application/gzip"
        response.headers["Vary"] = "Accept-Encoding"
        versioned = "v" in QueryParams(scope.get("query_string", b""))
        response.headers["Cache-Control"] = f"public, max-age={YEAR_S}, immutable" if versioned else "no-cache"
        return response


class ViewerPage:
    """viewer.html with its files' content versions in their URLs (re-read when a file changes)."""

    def __init__(self) -> None:
        self._seen: tuple[tuple[int, int], ...] = ()
        self._html = ""

    def html(self) -> str:
        files = [STATIC / "viewer.html", *(STATIC / name for name in VERSIONED)]
        try:
            stats = tuple((f.stat().st_mtime_ns, f.stat().st_size) for f in files)
        except FileNotFoundError as e:
            raise FavorError(
                "viewer-not-built",
                f"the viewer's {Path(e.filename).name} is missing: run make setup-web (scripts/setup_web.sh)",
                503,
            ) from e
        if stats != self._seen:
            html = files[0].read_text(encoding="utf-8")
            for name, f in zip(VERSIONED, files[1:], strict=True):
                version = hashlib.sha256(f.read_bytes()).hexdigest()[:12]
                html = html.replace(f'/viewer/static/{name}"', f'/viewer/static/{name}?v={version}"')
            self._html, self._seen = html, stats
        return self._html


async def negotiated_glb(
    request: Request, exports: Exports, job_id: str, motion_json: bytes, headers: dict[str, str]
) -> Response:
    """``/jobs/{id}/motion`` answered as GLB (``Accept`` asked for it); ``Vary: Accept``."""
    response = await exports.respond(job_id, "glb", motion_json, flag(request, "scene"), headers)
    response.headers["Vary"] = "Accept"
    return response
