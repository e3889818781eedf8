"""Open-vocabulary 2D detection over rendered views: the interface and its registry.

A :class:`Detector` takes the rendered views and the noun-phrase queries the
parser produced and returns 2D boxes.  Backends register under a string key;
settings pick one (``FAVOR_DETECT_BACKEND``):

- ``scene-labels`` (:mod:`favor.grounding.detect_labels`): boxes and masks read
  off the renderer's instance masks for the scene objects the parser matched.
  Exact, needs no model; the default when no OWL-ViT model is configured.
- ``owlvit`` (:mod:`favor.grounding.detect_owlvit`): OWL-ViT exported to ONNX,
  run with onnxruntime.  Needs ``FAVOR_DETECT_OWLVIT_MODEL``.
- ``auto``: ``owlvit`` when a model path is set, else ``scene-labels``.

A backend's heavy imports happen when it is created, never at import of this
module, and a configured backend that cannot run is an error — there is no
silent fall-back to another backend.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar, Literal

import numpy as np
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from favor.errors import FavorError

if TYPE_CHECKING:
    from favor.grounding.render import View


class DetectSettings(BaseSettings):
    """Detector selection and thresholds (env prefix ``FAVOR_DETECT_``)."""

    model_config = SettingsConfigDict(env_prefix="FAVOR_DETECT_", extra="forbid")

    backend: Literal["auto", "scene-labels", "owlvit"] = Field("auto", description="which detector runs")
    owlvit_model: Path | None = Field(None, description="OWL-ViT ONNX file (owlvit_int8.onnx or owlvit_fp32.onnx)")
    owlvit_tokenizer: Path | None = Field(None, description="tokenizer.json; default: beside the ONNX file")
    owlvit_threads: int = Field(2, ge=1, le=256, description="onnxruntime intra-op threads")
    prompt: str = Field("a photo of a {}", description="text template each query is put into for OWL-ViT")
    score_threshold: float = Field(0.1, ge=0.0, le=1.0, description="minimum detection score (OWL-ViT card: 0.1)")
    nms_iou: float = Field(0.3, gt=0.0, le=1.0, description="per-query NMS IoU threshold")
    max_per_view: int = Field(3, ge=1, le=100, description="detections kept per query and view")
    min_mask_pixels: int = Field(20, ge=1, description="scene-labels: fewer visible pixels count as unseen")


@dataclass(frozen=True)
class DetectionQuery:
    """What to find: a noun phrase, and the scene object the parser matched it to (if any)."""

    text: str
    object_id: str | None = None


@dataclass(frozen=True)
class Detection2D:
    """One 2D detection in one view.

    ``box_xyxy``: ``(4,)`` float64 pixels ``[x0, y0, x1, y1]``, x right, y down,
    pixel edges (a box around pixel column ``i`` alone spans ``[i, i + 1]``).
    ``mask``: ``(H, W)`` bool when the backend knows the exact pixels, else None.
    """

    view_index: int
    query_index: int
    box_xyxy: np.ndarray
    score: float
    mask: np.ndarray | None = None
    object_id: str | None = None


class Detector(ABC):
    """A 2D detector over rendered views."""

    name: ClassVar[str]
    needs_color: ClassVar[bool] = True
    """Whether the views must carry the colour pass (the label detector reads masks only)."""

    @classmethod
    def unavailable_reason(cls, settings: DetectSettings) -> str | None:
        """Why this backend cannot run with ``settings`` here (dependencies, model files); None if it can."""
        return None

    @classmethod
    def is_available(cls, settings: DetectSettings) -> bool:
        return cls.unavailable_reason(settings) is None

    @abstractmethod
    def detect(self, views: Sequence[View], queries: Sequence[DetectionQuery]) -> list[Detection2D]:
        """Detections for every query in every view, best first within each (view, query)."""


_REGISTRY: dict[str, str | Callable[[DetectSettings], Detector]] = {
    "scene-labels": "favor.grounding.detect_labels:SceneLabelDetector",
    "owlvit": "favor.grounding.detect_owlvit:OwlVitDetector",
}


def register_detector(name: str, factory: str | Callable[[DetectSettings], Detector]) -> None:
    """Add a backend: a ``"module:Class"`` path (imported lazily) or a factory taking the settings."""
    _REGISTRY[name] = factory


def detector_names() -> list[str]:
    return sorted(_REGISTRY)


def _resolve(name: str) -> Callable[[DetectSettings], Detector]:
    try:
        target = _REGISTRY[name]
    except KeyError:
        raise FavorError(
            "invalid-settings", f"unknown detector {name!r}; choose one of {', '.join(detector_names())}", 500
        ) from None
    if isinstance(target, str):
        module, _, attr = target.partition(":")
        factory: Callable[[DetectSettings], Detector] = getattr(importlib.import_module(module), attr)
        return factory
    return target


def resolve_backend(settings: DetectSettings) -> str:
    """The backend name ``settings`` selects (``auto`` resolved)."""
    if settings.backend == "auto":
        return "owlvit" if settings.owlvit_model is not None else "scene-labels"
    return settings.backend


def create_detector(settings: DetectSettings | None = None) -> Detector:
    """The detector ``settings`` select, ready to run; ``detector-unavailable`` if it cannot."""
    s = settings or DetectSettings()
    name = resolve_backend(s)
    factory = _resolve(name)
    reason = factory.unavailable_reason(s) if isinstance(factory, type) and issubclass(factory, Detector) else None
    if reason is not None:
        raise FavorError(
            "detector-unavailable", f"detector {name!r} cannot run here: {reason}", 503, "Detector unavailable"
        )
    return factory(s)


# --------------------------------------------------------------------------- box helpers shared by backends


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of ``(N, 4)`` and ``(M, 4)`` xyxy boxes → ``(N, M)``."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0.0, None), axis=-1)
    area_a = np.prod(np.clip(a[:, 2:] - a[:, :2], 0.0, None), axis=-1)
    area_b = np.prod(np.clip(b[:, 2:] - b[:, :2], 0.0, None), axis=-1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy non-maximum suppression; indices kept, highest score first."""
    order = np.argsort(-np.asarray(scores), kind="stable")
    keep: list[int] = []
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    while order.size:
        i = int(order[0])
        keep.append(i)
        if order.size == 1:
            break
        ious = box_iou(boxes[i : i + 1], boxes[order[1:]])[0]
        order = order[1:][ious <= iou_threshold]
    return np.asarray(keep, dtype=np.int64)


def mask_box(mask: np.ndarray) -> np.ndarray | None:
    """Tight xyxy box (pixel edges) around a ``(H, W)`` bool mask, or None when empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], dtype=np.float64)
