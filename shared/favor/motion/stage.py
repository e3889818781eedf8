"""The ``inbetween`` pipeline stage, and the whole rearrangement in-process.

Input: ``previous["keyframe"]["motion"]`` (the keyframe document) and, when present,
``previous["grounding"]["grounding"]``.  Output: ``{"motion": <favor.motion/v1>}``.
Deterministic for a given request, so idempotent on (job id, stage).

Every motion the stage returns has passed the gate of :mod:`favor.motion.bounds`; one that breaks a
bound fails the job with a ``motion-infeasible`` problem listing the broken bounds, never a silent
success.
"""

from __future__ import annotations

from typing import Any

from favor.errors import FavorError
from favor.motion.bounds import enforce_bounds as gate
from favor.motion.config import MotionOptions
from favor.motion.synthesize import synthesize_motion
from favor.pipeline import StageInput, register, run_all
from favor.schemas.api import Options
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene


def options_from_request(options: Options) -> MotionOptions:
    """The synthesizer's options for an API request's ``options``."""
    return MotionOptions(fps=options.fps, start_pose=options.start_pose)


def _synthesize(inp: StageInput) -> Motion:
    try:
        keyframes = inp.previous["keyframe"]["motion"]
    except KeyError as e:
        raise FavorError(
            "invalid-request", "the inbetween stage needs the keyframe stage's output (previous.keyframe.motion)"
        ) from e
    grounding = inp.previous.get("grounding", {}).get("grounding")
    return synthesize_motion(inp.scene, grounding, keyframes, options_from_request(inp.options), job_id=inp.job_id)


@register("inbetween")
def inbetween_stage(inp: StageInput) -> dict[str, Any]:
    motion = _synthesize(inp)
    gate(inp.scene, motion)
    return {"motion": motion.dump()}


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
    motion = _synthesize(inp)
    if enforce_bounds:
        gate(scene, motion)
    return motion
