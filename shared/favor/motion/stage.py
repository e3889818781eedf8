"""The ``inbetween`` pipeline stage, and the whole rearrangement in-process.

Input: ``previous["keyframe"]["motion"]`` (the keyframe document) and, when present,
``previous["grounding"]["grounding"]``.  Output: ``{"motion": <favor.motion/v1>}``.
Deterministic for a given request, so idempotent on (job id, stage).

Every motion the stage returns has passed the gate of :mod:`favor.motion.bounds`.  A motion that
breaks a bound is made again with the next plan (:data:`PLANS`: the default, then
:meth:`MotionOptions.cautious` — slower hands and steps, wider walks round the furniture, more eq. 5);
when no plan passes, the job fails with a ``motion-infeasible`` problem listing the broken bounds of
the last plan, never a silent success.  ``generator.inbetween`` says which plan made the motion.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from favor.errors import FavorError
from favor.motion.bounds import enforce_bounds as gate
from favor.motion.config import MotionOptions
from favor.motion.synthesize import synthesize_motion
from favor.pipeline import StageInput, register, run_all
from favor.schemas.api import Options
from favor.schemas.motion import Generator, InbetweenProvenance, Motion
from favor.schemas.scene import Scene


def options_from_request(options: Options) -> MotionOptions:
    """The synthesizer's options for an API request's ``options``."""
    return MotionOptions(fps=options.fps, start_pose=options.start_pose)


PLANS: tuple[tuple[str, Callable[[MotionOptions], MotionOptions]], ...] = (
    ("default", lambda o: o),
    ("cautious", MotionOptions.cautious),
)
"""The synthesizer's plans, tried in order until one's motion passes the bounds gate."""


def _synthesize(inp: StageInput, options: MotionOptions) -> Motion:
    try:
        keyframes = inp.previous["keyframe"]["motion"]
    except KeyError as e:
        raise FavorError(
            "invalid-request", "the inbetween stage needs the keyframe stage's output (previous.keyframe.motion)"
        ) from e
    grounding = inp.previous.get("grounding", {}).get("grounding")
    return synthesize_motion(inp.scene, grounding, keyframes, options, job_id=inp.job_id)


def _gated(inp: StageInput, enforce: bool = True) -> Motion:
    """The first plan's motion that passes the gate (ungated: the first plan's motion)."""
    base = options_from_request(inp.options)
    t0 = time.perf_counter()
    broken: FavorError | None = None
    for k, (name, plan) in enumerate(PLANS):
        motion = _synthesize(inp, plan(base))
        if enforce:
            try:
                gate(inp.scene, motion)
            except FavorError as e:
                if e.type != "motion-infeasible":
                    raise
                broken = e
                continue
        ms = round(1000.0 * (time.perf_counter() - t0), 1)
        inbetween = InbetweenProvenance(engine="synth", fallback=k > 0, plan=name, ms=ms)
        return motion.model_copy(update={"generator": Generator(inbetween=inbetween)})
    if broken is None:  # pragma: no cover - the loop returns unless every plan broke a bound
        raise RuntimeError("PLANS is empty")
    broken.extra["plans"] = [name for name, _ in PLANS]
    raise broken


@register("inbetween")
def inbetween_stage(inp: StageInput) -> dict[str, Any]:
    return {"motion": _gated(inp).dump()}


def rearrange(
    scene: Scene,
    instruction: str,
    options: Options | None = None,
    job_id: str | None = None,
    *,
    enforce_bounds: bool = True,
) -> Motion:
    """``favor rearrange``: grounding -> keyframes -> in-between motion, in-process (no Redis).

    Args:
        enforce_bounds: gate the motion as the ``inbetween`` stage does (``motion-infeasible`` when a
            bound is broken); ``favor eval motion`` turns it off to report the values instead.
    """
    inp = StageInput(scene, instruction, options or Options(), job_id)
    outputs = run_all(inp, until="keyframe")
    if "keyframe" not in outputs:
        raise FavorError(
            "stage-unavailable", "this build cannot run the whole pipeline (grounding, keyframe, inbetween)", 503
        )
    return _gated(inp, enforce_bounds)
