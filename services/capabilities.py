"""What optional machinery a worker has: renderer, text embeddings, detector, body model.

The grounding stage's ``auto`` modes fall back quietly when a piece is missing (no rendered
views without an EGL context, no embeddings without the MiniLM wheel, scene labels without the
OWL-ViT model), and a keyframe, in-between, ingest or export worker needs the configured body model.  A worker
probes the pieces its stage uses once at start, logs them, reports them on ``/readyz``, and with
``FAVOR_<STAGE>_REQUIRE=renderer,embeddings,...`` refuses to start (exit 78) when one of those
is missing, so an image built without a piece cannot pass for a complete one.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

CAPABILITIES = ("renderer", "embeddings", "detector", "body_model")
"""Every optional capability a worker can report."""

STAGE_CAPABILITIES: dict[str, tuple[str, ...]] = {
    "grounding": ("renderer", "embeddings", "detector"),
    "keyframe": ("body_model",),
    "inbetween": ("body_model",),
    "ingest": ("body_model",),
    "export": ("body_model",),
}
"""The capabilities each stage's worker probes (the ones its stage can use)."""


@dataclass(frozen=True)
class Capability:
    name: str
    available: bool
    detail: str
    """What is there (``egl``, the body model's name ...) or why it is missing."""

    def as_dict(self) -> dict[str, object]:
        return {"available": self.available, "detail": self.detail}


def _renderer() -> tuple[bool, str]:
    try:
        from favor.grounding.render import is_available
    except ImportError as e:
        return False, f"pyrender/PyOpenGL not installed ({e.name or e}; the 'render' extra and pyrender)"
    if is_available("egl"):
        return True, "off-screen EGL context"
    return False, "no off-screen EGL context could be created (Mesa EGL libraries: libegl1, libegl-mesa0)"


def _embeddings() -> tuple[bool, str]:
    from favor.grounding import embedding

    if embedding.is_available():
        return True, f"MiniLM in {embedding.model_dir()}"
    return False, f"the MiniLM text embedder is not installed ({embedding.PACKAGE} wheel, tokenizers, safetensors)"


def _detector() -> tuple[bool, str]:
    from favor.grounding.detect import DetectSettings
    from favor.grounding.detect_owlvit import OwlVitDetector

    settings = DetectSettings()
    reason = OwlVitDetector.unavailable_reason(settings)
    if reason is None:
        return True, f"OWL-ViT {settings.owlvit_model}"
    return False, f"OWL-ViT: {reason}; the scene's labels are matched instead"


def _body_model() -> tuple[bool, str]:
    from favor.body import registry
    from favor.settings import get_settings

    name = get_settings().body_model
    if name in registry.available_body_models():
        return True, name
    return False, f"the configured body model {name!r} cannot be built here (FAVOR_BODY_MODEL, its model files)"


PROBES: dict[str, Callable[[], tuple[bool, str]]] = {
    "renderer": _renderer,
    "embeddings": _embeddings,
    "detector": _detector,
    "body_model": _body_model,
}


def probe(names: Iterable[str]) -> dict[str, Capability]:
    """Probe ``names`` (each once); a probe that raises reports the capability missing."""
    out = {}
    for name in names:
        try:
            ok, detail = PROBES[name]()
        except Exception as e:  # a broken install is a missing capability, with its reason
            ok, detail = False, f"{type(e).__name__}: {e}"
        out[name] = Capability(name, ok, detail)
    return out


def missing_required(found: dict[str, Capability], required: Iterable[str]) -> list[Capability]:
    """The required capabilities that are missing (one this stage does not probe counts as missing)."""
    return [
        found[n] if n in found else Capability(n, False, "not a capability this stage uses")
        for n in required
        if n not in found or not found[n].available
    ]
