"""The motion's file formats and the viewer (docs/export.md): ``GET /jobs/{id}/motion.glb``,
``.npz``, ``.bvh`` and ``.usdz``, ``POST /exports/glb`` and ``GET /viewer`` (its files are mounted
at ``/viewer/static`` by :func:`gateway.app.create_app`: a mount is not a route a router carries).
The conversion, its cache and the page are :mod:`gateway.exports`.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

from fastapi import APIRouter, Request, Response

from favor.errors import FavorError
from favor.export import MEDIA_TYPES, WITH_SCENE
from gateway.deps import ExportsDep, LimiterDep, SettingsDep, StoreDep, ViewerDep
from gateway.exports import MAX_DROPPED_BYTES, flag
from gateway.routes.jobs import motion_answer
from gateway.security import client_id

router = APIRouter()

ExportRoute = Callable[..., Awaitable[Response]]


def _export_route(fmt: str) -> ExportRoute:
    """The route of ``/jobs/{id}/motion.{fmt}``: the answer of ``/jobs/{id}/motion`` (the same
    problems while the job runs or when it failed) converted to ``fmt``."""

    async def route(
        request: Request, job_id: str, settings: SettingsDep, store: StoreDep, limiter: LimiterDep, exports: ExportsDep
    ) -> Response:
        static = flag(request, "scene")
        if static and fmt not in WITH_SCENE:
            raise FavorError("invalid-query", f"scene=true is for {' and '.join(WITH_SCENE)} only", 400)
        answer = await motion_answer(request, job_id, settings, store, limiter, exports)
        if answer.status_code != 200:
            return answer
        extra = {k: v for k, v in answer.headers.items() if k.lower() == "preference-applied"}
        return await exports.respond(job_id, fmt, bytes(answer.body), static, extra)

    return route


for _fmt in MEDIA_TYPES:
    router.add_api_route(
        f"/jobs/{{job_id}}/motion.{_fmt}",
        _export_route(_fmt),
        methods=["GET"],
        name=f"job_motion_{_fmt}",
        responses={200: {"content": {MEDIA_TYPES[_fmt]: {}}, "description": f"the motion as {_fmt}"}},
        summary=f"the job's motion as {_fmt.upper()} (docs/export.md)",
    )


@router.post("/exports/glb", include_in_schema=False)
async def export_dropped(request: Request, settings: SettingsDep, limiter: LimiterDep, exports: ExportsDep) -> Response:
    """A ``favor.motion/v1`` document (the body) as GLB, without objects' meshes (no scene)."""
    await limiter.check(client_id(request, settings))
    body = await request.body()
    if len(body) > MAX_DROPPED_BYTES:
        raise FavorError("payload-too-large", f"the motion is over {MAX_DROPPED_BYTES} bytes", 413)
    data = await exports.convert(body, "glb")
    return Response(data, media_type=MEDIA_TYPES["glb"])


@router.get("/viewer", include_in_schema=False)
async def viewer(page: ViewerDep) -> Response:
    html = await asyncio.to_thread(page.html)
    return Response(html, media_type="text/html", headers={"Cache-Control": "no-cache"})
