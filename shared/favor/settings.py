"""Library settings (env prefix ``FAVOR_``), validated at start-up.

Each service adds its own settings class with its own prefix; these are the
knobs the library itself reads.  Invalid values fail with the list of valid
choices.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Limits(BaseSettings):
    """Input limits applied at every boundary (CLI, gateway, workers)."""

    model_config = SettingsConfigDict(env_prefix="FAVOR_LIMIT_", extra="forbid")

    max_scene_bytes: int = Field(32 * 1024 * 1024, gt=0, description="largest scene JSON accepted")
    max_mesh_bytes: int = Field(5 * 1024 * 1024, gt=0, description="decoded bytes per mesh object")
    max_mesh_faces: int = Field(200_000, gt=0, description="faces per mesh object")
    max_objects: int = Field(64, gt=0, le=64, description="objects per scene (the contract allows 64)")
    max_json_depth: int = Field(64, gt=0, description="deepest nesting of a JSON document")


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="FAVOR_", extra="ignore")

    body_model: Literal["mannequin", "smplx"] = Field("mannequin", description="body model backend")
    smplx_model_path: Path | None = Field(None, description="SMPLX_*.npz for the smplx backend")
    inbetween_engine: Literal["inet", "synth"] = Field(
        "synth", description="in-between engine when a request does not name one (FAVOR_INBETWEEN_ENGINE)"
    )
    keyframe_engine: Literal["knet", "optimize"] = Field(
        "knet",
        description="keyframe engine when a request names none (favor.keyframes.engines; docs/keyframes.md: knet "
        "meets every bound of the 200-configuration benchmark at ~1/6 of the optimizer's time)",
    )
    knet_samples: int = Field(8, ge=1, le=64, description="knet engine: latent samples decoded per keyframe")
    knet_weights: Path | None = Field(None, description="KNET weights folder (knet.onnx, knet.json); shipped when None")
    knet_threads: int = Field(1, ge=1, le=64, description="onnxruntime intra-op threads of the KNET decoder")
    cache_dir: Path | None = Field(
        None, description="on-disk cache of derived geometry (object voxels); ~/.cache/favor when None"
    )
    disk_cache: bool = Field(True, description="read and fill the on-disk cache (FAVOR_DISK_CACHE=0: never touch it)")


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()


@lru_cache(maxsize=1)
def get_limits() -> Limits:
    return Limits()
