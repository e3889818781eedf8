"""String-keyed registry of body model backends and the cached :func:`get_body_model`.

Backends register themselves with :func:`register_body_model` when their module is
imported (``favor.body`` imports both built-in ones).  Callers never choose a backend
with if/elif: they ask for a name, or for the one in ``favor.settings`` (``FAVOR_BODY_MODEL``).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any, TypeVar

import numpy as np
import torch

from favor.body.base import NUM_BETAS, BodyModel
from favor.errors import FavorError

_REGISTRY: dict[str, type[BodyModel]] = {}
_INSTANCES: dict[tuple[Any, ...], BodyModel] = {}
_LOCK = threading.Lock()

M = TypeVar("M", bound=type[BodyModel])


def register_body_model(cls: M) -> M:
    """Class decorator: make ``cls`` available as ``get_body_model(cls.name)``."""
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise TypeError(f"{cls.__name__} needs a non-empty class attribute 'name'")
    if name in _REGISTRY and _REGISTRY[name] is not cls:
        raise ValueError(f"body model {name!r} is already registered by {_REGISTRY[name].__name__}")
    _REGISTRY[name] = cls
    return cls


def body_model_names() -> tuple[str, ...]:
    """Every registered backend name, sorted."""
    return tuple(sorted(_REGISTRY))


def available_body_models(**kwargs: Any) -> tuple[str, ...]:
    """Registered backends that can be built now (with ``kwargs`` filled from settings)."""
    from favor.settings import get_settings

    settings = get_settings()
    return tuple(
        n
        for n in body_model_names()
        if _REGISTRY[n].is_available(**_REGISTRY[n].resolve_kwargs(settings, dict(kwargs)))
    )


def _unavailable(detail: str) -> FavorError:
    return FavorError(
        "body-model-unavailable",
        detail,
        503,
        "Body model unavailable",
        extra={"choices": list(body_model_names())},
    )


def _betas_key(betas: Sequence[float] | np.ndarray | torch.Tensor | None) -> tuple[float, ...]:
    if betas is None:
        return (0.0,) * NUM_BETAS
    values = np.asarray(betas.detach().cpu() if isinstance(betas, torch.Tensor) else betas, dtype=np.float64)
    if values.shape != (NUM_BETAS,) or not np.all(np.isfinite(values)):
        raise FavorError("invalid-request", f"betas must be {NUM_BETAS} finite numbers, got shape {values.shape}")
    return tuple(float(v) for v in values)


def get_body_model(
    name: str | None = None,
    *,
    betas: Sequence[float] | np.ndarray | torch.Tensor | None = None,
    **kwargs: Any,
) -> BodyModel:
    """The body model backend ``name`` bound to ``betas``, built once and cached.

    Args:
        name: a registered backend (``"mannequin"``, ``"smplx"``); default ``settings.body_model``.
        betas: ``(10,)`` default shape of the instance; zeros when omitted.
        **kwargs: backend options (``model_path`` for ``smplx``: default ``settings.smplx_model_path``;
            ``flat_hand_mean``).

    Raises:
        FavorError: ``body-model-unavailable`` (HTTP 503) when the name is unknown or the backend
            cannot be built; the message lists the valid choices.
    """
    from favor.settings import get_settings

    settings = get_settings()
    name = settings.body_model if name is None else name
    if name not in _REGISTRY:
        raise _unavailable(f"unknown body model {name!r}; valid choices: {', '.join(body_model_names())}")
    cls = _REGISTRY[name]
    resolved = cls.resolve_kwargs(settings, dict(kwargs))
    reason = cls.unavailable_reason(**resolved)
    if reason is not None:
        others = [n for n in body_model_names() if n != name]
        raise _unavailable(f"body model {name!r} is not available: {reason} (other choices: {', '.join(others)})")
    betas_key = _betas_key(betas)
    key = (name, betas_key, tuple(sorted((k, repr(v)) for k, v in resolved.items())))
    with _LOCK:
        model = _INSTANCES.get(key)
        if model is None:
            model = cls(betas=torch.tensor(betas_key, dtype=torch.float64), **resolved)
            _INSTANCES[key] = model
    return model


def clear_body_model_cache() -> None:
    """Forget every cached instance (tests; a changed model file)."""
    with _LOCK:
        _INSTANCES.clear()
