"""The pipeline's stages as plain functions over JSON-able payloads.

Each stage takes a :class:`StageInput` (the validated request plus the outputs
of the stages before it) and returns its own output as a JSON-able dict.  The
CLI chains them in-process; each worker wraps exactly one of them.  Stage
names are the stream names of DESIGN §2: ``grounding`` → ``keyframe`` →
``inbetween``.

A stage whose library code is not present in this build is simply absent from
:data:`STAGES`; :func:`stage_names` lists what this build can run.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from favor.schemas.api import Options, RearrangeRequest
from favor.schemas.scene import Scene

ORDER = ("grounding", "keyframe", "inbetween")


@dataclass
class StageInput:
    """What a stage sees: the request and the earlier stages' outputs, by stage name."""

    scene: Scene
    instruction: str
    options: Options
    job_id: str | None = None
    previous: dict[str, dict[str, Any]] = field(default_factory=dict)

    @classmethod
    def from_request(cls, request: RearrangeRequest, job_id: str | None = None) -> StageInput:
        return cls(request.scene, request.instruction, request.options, job_id)


StageFn = Callable[[StageInput], dict[str, Any]]
STAGES: dict[str, StageFn] = {}


def register(name: str) -> Callable[[StageFn], StageFn]:
    if name not in ORDER:
        raise ValueError(f"unknown stage {name!r}; stages are {', '.join(ORDER)}")

    def deco(fn: StageFn) -> StageFn:
        STAGES[name] = fn
        return fn

    return deco


def stage_names() -> tuple[str, ...]:
    """The stages this build runs, in pipeline order."""
    _load_builtin_stages()
    return tuple(s for s in ORDER if s in STAGES)


def get_stage(name: str) -> StageFn:
    _load_builtin_stages()
    try:
        return STAGES[name]
    except KeyError as e:
        raise KeyError(f"stage {name!r} is not available; this build runs {', '.join(stage_names())}") from e


def run_all(inp: StageInput, until: str | None = None) -> dict[str, dict[str, Any]]:
    """Run every available stage in order in-process; returns outputs by stage."""
    for name in stage_names():
        inp.previous[name] = get_stage(name)(inp)
        if name == until:
            break
    return inp.previous


_loaded = False


def _load_builtin_stages() -> None:
    """Import the stage modules that register themselves (lazy: heavy imports)."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    import importlib

    for module in ("favor.grounding.stage", "favor.keyframes.stage", "favor.motion.stage"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name is None or not module.startswith(e.name):
                raise
