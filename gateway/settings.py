"""Gateway settings (env prefix ``FAVOR_GATEWAY_``); invalid values stop the start-up."""

from __future__ import annotations

from typing import Annotated

from pydantic import AliasChoices, Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from favor.pipeline import ORDER


def _csv(v: object) -> object:
    if isinstance(v, str):
        return [s.strip() for s in v.split(",") if s.strip()]
    return v


class GatewaySettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="FAVOR_GATEWAY_", extra="forbid", populate_by_name=True)

    host: str = Field("127.0.0.1", description="bind address; the container sets 0.0.0.0")
    port: int = Field(8000, ge=1, le=65535)
    redis_url: str = Field(
        "redis://127.0.0.1:6379/0", validation_alias=AliasChoices("FAVOR_GATEWAY_REDIS_URL", "FAVOR_REDIS_URL")
    )
    stages: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: list(ORDER),
        description="the stages a job runs, in order (a subset of grounding,keyframe,inbetween)",
    )
    api_keys: Annotated[list[SecretStr], NoDecode] = Field(
        default_factory=list, description="comma-separated keys; when set, every job route needs one"
    )
    rate_limit_per_minute: int = Field(600, ge=0, description="requests per API key (or client address); 0: off")
    max_body_bytes: int = Field(33 * 1024 * 1024, gt=0, description="largest request body accepted")
    max_capture_bytes: int = Field(
        64 * 1024 * 1024,
        gt=0,
        description="largest POST /captures body (file and options); the file is held in Redis "
        "until the job expires, so this bounds Redis memory per capture",
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(default_factory=list, description="allowed CORS origins")
    sse_keepalive_s: float = Field(15.0, gt=0, description="comment line sent when no event came for this long")
    sse_max_s: float = Field(3600.0, gt=0, description="an event stream closes after this long")
    max_wait_s: float = Field(
        60.0, ge=0, description="longest a GET /jobs/{id}/motion with Prefer: wait=N is held (0: never waits)"
    )
    export_timeout_s: float = Field(
        120.0,
        gt=0,
        description="longest an export (motion.glb|npz|bvh|usdz, POST /exports/glb) waits for the export "
        "worker; then 503 export-unavailable",
    )
    export_ttl_s: int = Field(
        3600, ge=60, description="lifetime in Redis of an export job the gateway did not collect (it deletes the rest)"
    )
    workers: int = Field(1, ge=1, le=64, description="uvicorn worker processes")

    _split = field_validator("stages", "api_keys", "cors_origins", mode="before")(_csv)

    @field_validator("stages")
    @classmethod
    def _known_stages(cls, v: list[str]) -> list[str]:
        unknown = [s for s in v if s not in ORDER]
        if unknown or not v:
            raise ValueError(f"stages must be a non-empty subset of {','.join(ORDER)}; got {','.join(v) or '(none)'}")
        if v != sorted(v, key=ORDER.index) or len(set(v)) != len(v):
            raise ValueError(f"stages must be in pipeline order ({','.join(ORDER)}) without repeats")
        return v
