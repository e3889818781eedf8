"""Queue tuning shared by the gateway and every worker (env prefix ``FAVOR_QUEUE_``)."""

from __future__ import annotations

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class QueueConfig(BaseSettings):
    """Delivery, lease and retention knobs; the same values must reach every service."""

    model_config = SettingsConfigDict(env_prefix="FAVOR_QUEUE_", extra="forbid")

    prefix: str = Field("favor", pattern=r"^[A-Za-z0-9_.-]{1,32}$", description="key prefix of every Redis key")
    max_deliveries: int = Field(3, ge=1, le=100, description="attempts of one stage before dead-letter")
    lease_s: float = Field(
        30.0,
        gt=0,
        description="idle time after which another replica reclaims an entry; a live worker "
        "heartbeats every lease_s/3, so this only has to outlast a missed heartbeat, not a stage",
    )
    block_ms: int = Field(1000, ge=10, le=60_000, description="how long one XREADGROUP waits for new entries")
    reclaim_interval_s: float = Field(1.0, gt=0, description="how often a worker scans for idle entries")
    trim_interval_s: float = Field(10.0, gt=0, description="how often a worker trims acknowledged entries")
    job_ttl_s: int = Field(7 * 24 * 3600, ge=60, description="lifetime of job records, requests and results")
    events_maxlen: int = Field(200, ge=10, description="status events kept per job (SSE replay window)")
    dead_letter_maxlen: int = Field(100_000, ge=100, description="entries kept in the dead-letter stream")
    retry_backoff_s: float = Field(0.2, ge=0, description="first retry delay after a crash; doubles per attempt")

    @model_validator(mode="after")
    def _heartbeat_fits(self) -> QueueConfig:
        if self.block_ms / 1000 >= self.lease_s:
            raise ValueError(f"block_ms ({self.block_ms}) must be shorter than lease_s ({self.lease_s} s)")
        return self

    @property
    def heartbeat_s(self) -> float:
        return self.lease_s / 3
