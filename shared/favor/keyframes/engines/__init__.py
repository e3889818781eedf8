"""String-keyed registry of keyframe engines: what makes a step's grasp and place keyframes.

One folder per engine (:mod:`~favor.keyframes.engines.optimize`: the eq. 1-4 optimizer;
:mod:`~favor.keyframes.engines.knet`: the learned cVAE refined by the optimizer's refine and
closing phases).  An engine registers itself with :func:`register_engine` when its module is
imported (this package imports both built-in ones); callers ask for a name
(``KeyframeOptions.engine``: the request's ``options.keyframe_engine`` or ``FAVOR_KEYFRAME_ENGINE``)
and never choose with if/elif.  The shared losses stay in :mod:`favor.keyframes.losses` and the
Adam loop in :mod:`favor.keyframes.optimize`.

    >>> get_engine("optimize").name
    'optimize'
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import TYPE_CHECKING, TypeVar

from favor.errors import FavorError

if TYPE_CHECKING:
    import torch

    from favor.body import BodyModel
    from favor.keyframes.config import KeyframeOptions
    from favor.keyframes.solve import StepKeyframes
    from favor.keyframes.standing import StandingSpot
    from favor.schemas.motion import GroundingStep
    from favor.schemas.scene import Scene


class KeyframeEngine(ABC):
    """Solves one grounding step: its start, grasp and place keyframes (:class:`StepKeyframes`)."""

    name: str = ""

    @abstractmethod
    def solve_step(
        self,
        model: BodyModel,
        scene: Scene,
        step: GroundingStep,
        options: KeyframeOptions,
        betas: torch.Tensor | None = None,
        previous_spot: StandingSpot | None = None,
    ) -> StepKeyframes:
        """The step's keyframes in ``scene`` (objects where the step starts); see
        :func:`favor.keyframes.solve.solve_step` for the contract.  ``StepKeyframes.provenance`` says
        which engine made each keyframe and whether it fell back."""


E = TypeVar("E", bound=type[KeyframeEngine])

_REGISTRY: dict[str, type[KeyframeEngine]] = {}
_INSTANCES: dict[str, KeyframeEngine] = {}
_LOCK = threading.Lock()


def register_engine(name: str) -> Callable[[E], E]:
    """Class decorator: make the engine class available as ``get_engine(name)``."""
    if not name or not name.isidentifier():
        raise ValueError(f"engine names are identifiers, got {name!r}")

    def deco(cls: E) -> E:
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise ValueError(f"keyframe engine {name!r} is already registered by {_REGISTRY[name].__name__}")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def engine_names() -> tuple[str, ...]:
    """Every registered engine name, sorted."""
    return tuple(sorted(_REGISTRY))


def get_engine(name: str) -> KeyframeEngine:
    """The engine ``name``, built once per process and shared (an engine loads its model lazily, once).

    Raises:
        FavorError: ``invalid-request`` (HTTP 422) for an unknown name; the detail lists the names.
    """
    if name not in _REGISTRY:
        raise FavorError(
            "invalid-request",
            f"unknown keyframe engine {name!r}; valid choices: {', '.join(engine_names())}",
            extra={"choices": list(engine_names())},
        )
    with _LOCK:
        engine = _INSTANCES.get(name)
        if engine is None:
            engine = _INSTANCES[name] = _REGISTRY[name]()
    return engine


def clear_engine_cache() -> None:
    """Forget the built engines (tests; new weights)."""
    with _LOCK:
        _INSTANCES.clear()


# the built-in engines register themselves
from favor.keyframes.engines import knet, optimize  # noqa: E402

__all__ = [
    "KeyframeEngine",
    "clear_engine_cache",
    "engine_names",
    "get_engine",
    "knet",
    "optimize",
    "register_engine",
]
