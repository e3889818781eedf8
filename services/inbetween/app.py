"""The inbetween worker: a thin adapter over ``favor.pipeline.get_stage("inbetween")``.

Settings come from ``FAVOR_INBETWEEN_*`` (see :class:`services.runtime.WorkerSettings`); queue
tuning from ``FAVOR_QUEUE_*``.  Run: ``python -m services.inbetween.app``.
"""

from __future__ import annotations

from pydantic_settings import SettingsConfigDict

from services.runtime import WorkerSettings, main


class Settings(WorkerSettings):
    model_config = SettingsConfigDict(env_prefix="FAVOR_INBETWEEN_", extra="forbid")


if __name__ == "__main__":
    main("inbetween", Settings)
