"""The gateway's routes, one module per resource, each an :class:`fastapi.APIRouter` that
:func:`gateway.app.create_app` includes: :mod:`~gateway.routes.jobs` (``/rearrange``,
``/jobs/{id}``…), :mod:`~gateway.routes.exports` (the motion's file formats, the viewer),
:mod:`~gateway.routes.health` (``/healthz``, ``/readyz``, ``/metrics``) and
:mod:`~gateway.routes.captures` (``/captures``…).  Their shared state and helpers:
:mod:`gateway.deps`.
"""
