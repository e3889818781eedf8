"""The grounding worker: a thin adapter over ``favor.pipeline.get_stage("grounding")``.

Settings come from ``FAVOR_GROUNDING_*`` (see :class:`services.runtime.WorkerSettings`); queue
tuning from ``FAVOR_QUEUE_*``.  Run: ``python -m services.grounding.app``.
"""

from __future__ import annotations

from pydantic_settings import SettingsConfigDict

from services.runtime import WorkerSettings, main


class Settings(WorkerSettings):
    model_config = SettingsConfigDict(env_prefix="FAVOR_GROUNDING_", extra="forbid")


if __name__ == "__main__":
    main("grounding", Settings)
