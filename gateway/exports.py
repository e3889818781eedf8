"""The motion in the formats AR apps and animation tools play, and the browser viewer (issue 17).

Routes (installed by :func:`install`):

- ``GET /jobs/{id}/motion.glb`` (``model/gltf-binary``), ``/motion.npz``, ``/motion.bvh`` and
  ``/motion.usdz`` (``model/vnd.usdz+zip``, when usd-core is installed): the job's motion (the same
  answers as ``/jobs/{id}/motion`` while it runs or when it failed) exported with
  :mod:`favor.export`; ``?scene=true`` adds the static scene to the GLB and the USDZ.
- ``GET /jobs/{id}/motion`` with ``Accept: model/gltf-binary`` preferred over JSON: the GLB
  (:func:`wants_glb`, called by that route).
- ``POST /exports/glb``: a ``favor.motion/v1`` body (a file dropped on the viewer) as GLB.
- ``GET /viewer``: the three.js page of ``gateway/static/`` (``/viewer?job={id}``), its files under
  ``/viewer/static/`` (three.js is copied there by ``make setup``; nothing comes from a CDN).

Exports run off the event loop; the last few are kept (a finished job's motion never changes).
"""

from __future__ import annotations

import asyncio
import json
import threading
from collections import OrderedDict
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request, Response
from fastapi.responses import FileResponse
from starlette.staticfiles import StaticFiles

from favor.errors import FavorError
from favor.export import MEDIA_TYPES, WITH_SCENE
from favor.schemas.scene import Scene
from gateway.security import client_id

STATIC = Path(__file__).resolve().parent / "static"
CACHE_SIZE = 8
MAX_DROPPED_BYTES = 64 * 1024 * 1024
_TRUE = {"1", "true", "yes"}
_FALSE = {"0", "false", "no", ""}

MotionRoute = Callable[..., Awaitable[Response]]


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
    if not request.url.path.endswith("/motion"):
        return False
    if not accept or "gltf" not in accept.lower():
        return False
    q = _q_values(accept)
    glb = q.get("model/gltf-binary", q.get("model/*", 0.0))
    json_q = max(q.get("application/json", 0.0), q.get("application/*", 0.0), q.get("*/*", 0.0))
    return glb > 0 and glb > json_q


def _flag(request: Request, name: str) -> bool:
    raw = request.query_params.get(name)
    if raw is None or raw.lower() in _FALSE:
        return False
    if raw.lower() in _TRUE:
        return True
    raise FavorError("invalid-query", f"{name} must be true or false, got {raw[:32]!r}", 400)


class _Exports:
    """The export work of one app: the job's stored request, the conversion, a small cache."""

    def __init__(self, store: Any) -> None:
        self.store = store
        self._cache: OrderedDict[tuple[str, str, bool], bytes] = OrderedDict()
        self._lock = threading.Lock()

    async def job_request(self, job_id: str) -> tuple[Scene | None, str]:
        """The job's scene and instruction from its stored request (None, "" when gone)."""
        raw = await self.store.lean.call("GET", self.store.keys.request(job_id))
        if raw is None:
            return None, ""
        obj = json.loads(raw)
        return Scene.model_validate(obj["scene"]), str(obj.get("instruction", ""))

    def convert(
        self, key: tuple[str, str, bool] | None, motion_json: bytes, scene: Scene | None, instruction: str
    ) -> bytes:
        from favor.export.formats import export_motion, motion_from_bytes

        if key is not None:
            with self._lock:
                if key in self._cache:
                    self._cache.move_to_end(key)
                    return self._cache[key]
        motion = motion_from_bytes(motion_json)
        data = export_motion(motion, key[1] if key else "glb", scene, include_static=bool(key and key[2]),
                             instruction=instruction)  # fmt: skip
        if key is not None:
            with self._lock:
                self._cache[key] = data
                while len(self._cache) > CACHE_SIZE:
                    self._cache.popitem(last=False)
        return data

    async def respond(
        self, job_id: str, fmt: str, motion_json: bytes, static: bool, headers: dict[str, str]
    ) -> Response:
        scene, instruction = await self.job_request(job_id)
        if static and scene is None:
            raise FavorError("job-expired", f"the scene of job {job_id} is no longer stored", 410)
        data = await asyncio.to_thread(self.convert, (job_id, fmt, static), motion_json, scene, instruction)
        disposition = {"Content-Disposition": f'inline; filename="{job_id}.{fmt}"'}
        return Response(data, media_type=MEDIA_TYPES[fmt], headers={**headers, **disposition})


def install(app: FastAPI, job_motion: MotionRoute) -> None:
    """Add the export and viewer routes; ``job_motion`` is the app's ``/jobs/{id}/motion`` route."""
    exports = _Exports(app.state.store)
    app.state.exports = exports

    def export_route(fmt: str) -> Callable[[Request, str], Awaitable[Response]]:
        async def route(request: Request, job_id: str) -> Response:
            static = _flag(request, "scene")
            if static and fmt not in WITH_SCENE:
                raise FavorError("invalid-query", f"scene=true is for {' and '.join(WITH_SCENE)} only", 400)
            answer = await job_motion(request, job_id)
            if answer.status_code != 200:
                return answer
            extra = {k: v for k, v in answer.headers.items() if k.lower() == "preference-applied"}
            return await exports.respond(job_id, fmt, bytes(answer.body), static, extra)

        route.__name__ = f"job_motion_{fmt}"
        return route

    for fmt in MEDIA_TYPES:
        app.add_api_route(
            f"/jobs/{{job_id}}/motion.{fmt}",
            export_route(fmt),
            methods=["GET"],
            responses={200: {"content": {MEDIA_TYPES[fmt]: {}}, "description": f"the motion as {fmt}"}},
            summary=f"the job's motion as {fmt.upper()} (docs/export.md)",
        )

    @app.post("/exports/glb", include_in_schema=False)
    async def export_dropped(request: Request) -> Response:
        """A ``favor.motion/v1`` document (the body) as GLB, without objects' meshes (no scene)."""
        await request.app.state.limiter.check(client_id(request, request.app.state.settings))
        body = await request.body()
        if len(body) > MAX_DROPPED_BYTES:
            raise FavorError("payload-too-large", f"the motion is over {MAX_DROPPED_BYTES} bytes", 413)
        data = await asyncio.to_thread(exports.convert, None, body, None, "")
        return Response(data, media_type=MEDIA_TYPES["glb"])

    @app.get("/viewer", include_in_schema=False)
    async def viewer() -> Response:
        return FileResponse(STATIC / "viewer.html", media_type="text/html")

    app.mount("/viewer/static", StaticFiles(directory=STATIC, check_dir=False), name="viewer-static")


async def negotiated_glb(request: Request, job_id: str, motion_json: bytes, headers: dict[str, str] | None) -> Response:
    """``/jobs/{id}/motion`` answered as GLB (``Accept`` asked for it); ``Vary: Accept``."""
    exports: _Exports = request.app.state.exports
    response = await exports.respond(job_id, "glb", motion_json, _flag(request, "scene"), headers or {})
    response.headers["Vary"] = "Accept"
    return response
