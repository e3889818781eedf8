"""The pipelines and their stages as plain functions over JSON-able payloads.

A :class:`Pipeline` is a name, the model of its request, and its stages in order.  Three are
defined (docs/contracts.md#services, #http-api):

- ``rearrange`` (``POST /rearrange``, :class:`RearrangeRequest`): ``grounding`` → ``keyframe`` →
  ``inbetween``; each stage takes a :class:`StageInput` (the validated request plus the outputs of
  the stages before it);
- ``ingest`` (``POST /captures``, :class:`favor.schemas.captures.CaptureRequest`): one stage,
  ``ingest``, taking a :class:`CaptureInput` (the request and the capture file's bytes, which
  travel beside the request as the job's *payload*);
- ``export`` (the gateway's export routes, :class:`favor.schemas.exports.ExportRequest`): one
  stage, ``export``, taking an :class:`ExportInput` (the format and the scene, the motion's JSON
  bytes as the payload): the conversions that skin the body model run in a worker, not in the
  gateway (docs/services.md, "Exports").

Every stage returns its own output as a JSON-able dict.  The CLI chains them in-process; each
worker wraps exactly one of them.  Stage names are the stream names, unique over all pipelines, so
a stage belongs to exactly one pipeline (:func:`pipeline_of`).  A job's pipeline is stored in its
record when it is created; the stage list it stores is that pipeline's (or a prefix the gateway is
configured with), and the queue routes each job along its own list.

A stage whose library code is not present in this build is simply absent from :data:`STAGES`;
:func:`stage_names` lists what this build can run.
"""

from __future__ import annotations

import gc
import importlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel

from favor.errors import FavorError
from favor.schemas.api import Options, RearrangeRequest
from favor.schemas.captures import CaptureRequest, capture_request_from_obj
from favor.schemas.exports import ExportRequest
from favor.schemas.scene import Scene

ORDER = ("grounding", "keyframe", "inbetween")
"""The ``rearrange`` pipeline's stages (kept under this name: settings and tools import it)."""

DEFAULT_PIPELINE = "rearrange"
"""The pipeline of a job whose record names none (records written before pipelines had names)."""


@dataclass
class StageInput:
    """What a ``rearrange`` stage sees: the request and the earlier stages' outputs, by stage name."""

    scene: Scene
    instruction: str
    options: Options
    job_id: str | None = None
    previous: dict[str, dict[str, Any]] = field(default_factory=dict)

    @classmethod
    def from_request(cls, request: RearrangeRequest, job_id: str | None = None) -> StageInput:
        return cls(request.scene, request.instruction, request.options, job_id)


@dataclass
class CaptureInput:
    """What the ``ingest`` stage sees.

    Attributes:
        request: the validated capture request (file name, size, digest, :class:`IngestOptions`).
        data: the capture file's bytes (``len(data) == request.size``).
        job_id: the job, when run by a worker.
        previous: earlier stages' outputs (none: ``ingest`` is the pipeline's only stage).
        max_frames: the most capture frames the stage accepts (the worker's setting; ``None``: the
            library's own limit).
    """

    request: CaptureRequest
    data: bytes
    job_id: str | None = None
    previous: dict[str, dict[str, Any]] = field(default_factory=dict)
    max_frames: int | None = None


@dataclass
class ExportInput:
    """What the ``export`` stage sees.

    Attributes:
        request: the validated export request (format, scene, instruction, static objects).
        motion: the ``favor.motion/v1`` JSON bytes to convert (the job's payload; validated by the stage).
        job_id: the export job, when run by a worker.
        previous: earlier stages' outputs (none: ``export`` is the pipeline's only stage).
    """

    request: ExportRequest
    motion: bytes
    job_id: str | None = None
    previous: dict[str, dict[str, Any]] = field(default_factory=dict)


StageFn = Callable[[Any], dict[str, Any]]
"""``stage(input) -> output``: the input is the pipeline's input type (:class:`StageInput`,
:class:`CaptureInput`); raises :class:`favor.errors.FavorError` for the caller's mistakes."""

InputBuilder = Callable[[Any, str | None, bytes | None], Any]
"""``build(request_obj, job_id, payload) -> stage input``: validates a stored request again."""


def _rearrange_input(obj: Any, job_id: str | None, _payload: bytes | None) -> StageInput:
    from favor.schemas.validate import request_from_obj

    return StageInput.from_request(request_from_obj(obj), job_id)


def _capture_input(obj: Any, job_id: str | None, payload: bytes | None) -> CaptureInput:
    request = capture_request_from_obj(obj)
    if payload is None:
        raise FavorError("job-expired", f"the capture file of job {job_id} is no longer stored", 410)
    return CaptureInput(request, payload, job_id)


def _export_input(obj: Any, job_id: str | None, payload: bytes | None) -> ExportInput:
    from favor.schemas.validate import export_request_from_obj

    request = export_request_from_obj(obj)
    if payload is None:
        raise FavorError("job-expired", f"the motion of export {job_id} is no longer stored", 410)
    return ExportInput(request, payload, job_id)


@dataclass(frozen=True)
class Pipeline:
    """A named chain of stages.

    Attributes:
        name: the pipeline's name, stored in each job's record.
        request_model: the pydantic model of its request (the stored JSON validates against it).
        stages: its stage names in order (stream names, unique over all pipelines).
        build_input: turns a stored request (and the payload) into what its stages take.
        modules: the library modules whose import registers its stage functions.
        payload: whether its jobs carry a binary payload beside the request (the capture file).
    """

    name: str
    request_model: type[BaseModel]
    stages: tuple[str, ...]
    build_input: InputBuilder
    modules: tuple[str, ...] = ()
    payload: bool = False


PIPELINES: dict[str, Pipeline] = {
    "rearrange": Pipeline(
        "rearrange",
        RearrangeRequest,
        ORDER,
        _rearrange_input,
        ("favor.grounding.stage", "favor.keyframes.stage", "favor.motion.stage"),
    ),
    "ingest": Pipeline("ingest", CaptureRequest, ("ingest",), _capture_input, ("favor.capture.stage",), payload=True),
    "export": Pipeline("export", ExportRequest, ("export",), _export_input, ("favor.export.stage",), payload=True),
}

STAGES: dict[str, StageFn] = {}


def get_pipeline(name: str) -> Pipeline:
    """The pipeline called ``name``; ``KeyError`` naming the known ones otherwise."""
    try:
        return PIPELINES[name]
    except KeyError as e:
        raise KeyError(f"unknown pipeline {name!r}; pipelines are {', '.join(PIPELINES)}") from e


def pipeline_of(stage: str) -> Pipeline:
    """The pipeline ``stage`` belongs to; ``KeyError`` for a stage of none."""
    for p in PIPELINES.values():
        if stage in p.stages:
            return p
    known = ", ".join(s for p in PIPELINES.values() for s in p.stages)
    raise KeyError(f"unknown stage {stage!r}; stages are {known}")


def register(name: str) -> Callable[[StageFn], StageFn]:
    """Decorator registering ``fn`` as the stage ``name`` (a stage of one of :data:`PIPELINES`)."""
    try:
        pipeline_of(name)
    except KeyError as e:
        raise ValueError(str(e.args[0])) from None

    def deco(fn: StageFn) -> StageFn:
        STAGES[name] = fn
        return fn

    return deco


def stage_names(pipeline: str = DEFAULT_PIPELINE) -> tuple[str, ...]:
    """The stages of ``pipeline`` this build runs, in pipeline order."""
    _load_builtin_stages()
    return tuple(s for s in get_pipeline(pipeline).stages if s in STAGES)


def get_stage(name: str) -> StageFn:
    _load_builtin_stages()
    try:
        return STAGES[name]
    except KeyError as e:
        have = ", ".join(s for p in PIPELINES for s in stage_names(p))
        raise KeyError(f"stage {name!r} is not available; this build runs {have or 'none'}") from e


def run_all(inp: StageInput, until: str | None = None) -> dict[str, dict[str, Any]]:
    """Run every available ``rearrange`` stage in order in-process; returns outputs by stage."""
    for name in stage_names():
        inp.previous[name] = get_stage(name)(inp)
        if name == until:
            break
    return inp.previous


_loaded = False


def _load_builtin_stages() -> None:
    """Import the stage modules that register themselves (lazy: heavy imports).  A module that
    is not part of this build (or whose own package is absent) is skipped; any other failing
    import is an error."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    with _imports_outside_gc():
        for p in PIPELINES.values():
            for module in p.modules:
                try:
                    importlib.import_module(module)
                except ModuleNotFoundError as e:
                    if e.name is None or not module.startswith(e.name):
                        raise


@contextmanager
def _imports_outside_gc() -> Iterator[None]:
    """The stage imports (torch, scipy, trimesh, ...: ~300k objects that live as long as the process)
    with the cyclic garbage collector paused, then :func:`gc.freeze` d, so no later collection walks
    them again.  Each full collection walks every tracked object, and the imports alone triggered
    several (part of the cold start, docs/motion.md "Cold start"); a worker's or a batch's every
    full collection afterwards walked them too."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        if enabled:
            gc.enable()
