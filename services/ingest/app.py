"""The ingest worker: a thin adapter over ``favor.pipeline.get_stage("ingest")`` (the ``ingest``
pipeline's one stage: a capture file in, the fitted sequence, its report and motion out).

Settings come from ``FAVOR_INGEST_*`` (see :class:`services.runtime.WorkerSettings`); queue
tuning from ``FAVOR_QUEUE_*``.  The capture file is read from the job's payload key.  Run:
``python -m services.ingest.app``.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from favor.pipeline import CaptureInput
from services.runtime import WorkerSettings, main


class Settings(WorkerSettings):
    model_config = SettingsConfigDict(env_prefix="FAVOR_INGEST_", extra="forbid")

    max_frames: int = Field(
        180_000,
        ge=1,
        description="most capture frames one job may have (15 min at 200 Hz); more is a 422 "
        "capture-too-long problem before any fitting",
    )


def configure(settings: WorkerSettings, inp: Any) -> None:
    """The worker's frame limit on each capture input."""
    if isinstance(settings, Settings) and isinstance(inp, CaptureInput):
        inp.max_frames = settings.max_frames


def warm(stage: Any) -> None:
    """The library's start-up work, before the worker serves (its startup probe covers it)."""
    from favor.capture.stage import ingest_stage
    from favor.capture.stage import warm as warm_library

    if stage is ingest_stage:  # not for a fake stage plugged in by configuration
        warm_library()


if __name__ == "__main__":
    main("ingest", Settings, configure, warm)
