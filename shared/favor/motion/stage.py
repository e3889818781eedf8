"""The ``inbetween`` pipeline stage, and the whole rearrangement in-process.

Input: ``previous["keyframe"]["motion"]`` (the keyframe document) and, when present,
``previous["grounding"]["grounding"]``.  Output: ``{"motion": <favor.motion/v1>}``.
Deterministic for a given request, so idempotent on (job id, stage).
"""

from __future__ import annotations

from typing import Any

from favor.errors import FavorError
from favor.motion.config import MotionOptions
from favor.motion.synthesize import synthesize_motion
from favor.pipeline import StageInput, register, run_all
from favor.schemas.api import Options
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene


def options_from_request(options: Options) -> MotionOptions:
    """The synthesizer's options for an API request's ``options``."""
    return MotionOptions(fps=options.fps, start_pose=options.start_pose)


@register("inbetween")
def inbetween_stage(inp: StageInput) -> dict[str, Any]:
    try:
        keyframes = inp.previous["keyframe"]["motion"]
    except KeyError as e:
        raise FavorError(
            "invalid-request", "the inbetween stage needs the keyframe stage's output (previous.keyframe.motion)"
        ) from e
    grounding = inp.previous.get("grounding", {}).get("grounding")
    motion = synthesize_motion(inp.scene, grounding, keyframes, options_from_request(inp.options), job_id=inp.job_id)
    return {"motion": motion.dump()}


def rearrange(scene: Scene, instruction: str, options: Options | None = None, job_id: str | None = None) -> Motion:
    """``favor rearrange``: grounding -> keyframes -> in-between motion, in-process (no Redis)."""
    inp = StageInput(scene, instruction, options or Options(), job_id)
    outputs = run_all(inp)
    if "inbetween" not in outputs:
        raise FavorError(
            "stage-unavailable", "this build cannot run the whole pipeline (grounding, keyframe, inbetween)", 503
        )
    return Motion.model_validate(outputs["inbetween"]["motion"])
