"""The export worker: a thin adapter over ``favor.pipeline.get_stage("export")`` (the ``export``
pipeline's one stage: a motion's JSON in, a GLB / npz / BVH / USDZ file out).

The gateway answers its export routes with jobs of this pipeline, so the body model's skinning
(torch) runs here, not in the gateway.  Settings come from ``FAVOR_EXPORT_*`` (see
:class:`services.runtime.WorkerSettings`); queue tuning from ``FAVOR_QUEUE_*``.  The motion is read
from the job's payload key.  Run: ``python -m services.export.app``.
"""

from __future__ import annotations

from typing import Any

from pydantic_settings import SettingsConfigDict

from services.runtime import WorkerSettings, main


class Settings(WorkerSettings):
    model_config = SettingsConfigDict(env_prefix="FAVOR_EXPORT_", extra="forbid")


def warm(stage: Any) -> None:
    """The writers, torch and the body model, imported and built before the worker serves."""
    from favor.export.stage import export_stage
    from favor.export.stage import warm as warm_library

    if stage is export_stage:  # not for a fake stage plugged in by configuration
        warm_library()


if __name__ == "__main__":
    main("export", Settings, warm=warm)
