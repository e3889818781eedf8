"""The in-between engines, by name (``synth``: the procedural synthesizer; ``inet``: the learned one).

Like the body model registry (:mod:`favor.body.registry`): an engine registers itself with
:func:`register_inbetween_engine`, and the ``inbetween`` stage picks one per request
(``options.inbetween_engine``, else ``Settings.inbetween_engine`` / ``FAVOR_INBETWEEN_ENGINE``).
An engine takes the stage input and whether to gate, and returns a motion whose
``generator.inbetween`` says what made it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from favor.errors import FavorError

if TYPE_CHECKING:
    from favor.pipeline import StageInput
    from favor.schemas.motion import Motion

InbetweenEngine = Callable[["StageInput", bool], "Motion"]
_ENGINES: dict[str, InbetweenEngine] = {}


def register_inbetween_engine(name: str) -> Callable[[InbetweenEngine], InbetweenEngine]:
    def deco(fn: InbetweenEngine) -> InbetweenEngine:
        _ENGINES[name] = fn
        return fn

    return deco


def inbetween_engine_names() -> tuple[str, ...]:
    return tuple(sorted(_ENGINES))


def get_inbetween_engine(name: str) -> InbetweenEngine:
    """The engine called ``name`` (``invalid-request`` naming the choices when there is none)."""
    if name not in _ENGINES:
        raise FavorError(
            "invalid-request", f"unknown in-between engine {name!r}; choices: {', '.join(inbetween_engine_names())}"
        )
    return _ENGINES[name]


def engine_for(requested: str | None) -> str:
    """The engine a request gets: its own choice, else the service's setting."""
    if requested is not None:
        return requested
    from favor.settings import get_settings

    return get_settings().inbetween_engine
