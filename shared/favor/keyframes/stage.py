"""The ``keyframe`` pipeline stage: grounding in, the keyframe motion document out.

Input: ``previous["grounding"]["grounding"]`` (the motion's grounding object, docs/contracts.md#motion).  Output:
``{"motion": <favor.motion/v1 with three frames per step>}``, its ``generator.keyframes`` filled.
The engine is the request's ``options.keyframe_engine``, else ``FAVOR_KEYFRAME_ENGINE``
(:mod:`favor.keyframes.engines`).  Deterministic for a given request (fixed seed) but for the
provenance's milliseconds, so idempotent on (job id, stage).
"""

from __future__ import annotations

from typing import Any

from favor.errors import FavorError
from favor.keyframes.config import KeyframeOptions
from favor.keyframes.motion import keyframes_motion
from favor.pipeline import StageInput, register
from favor.settings import get_settings


@register("keyframe")
def keyframe_stage(inp: StageInput) -> dict[str, Any]:
    try:
        grounding = inp.previous["grounding"]["grounding"]
    except KeyError as e:
        raise FavorError(
            "invalid-request", "the keyframe stage needs the grounding stage's output (previous.grounding.grounding)"
        ) from e
    engine = inp.options.keyframe_engine or get_settings().keyframe_engine
    options = KeyframeOptions(hand=inp.options.hand, seed=inp.options.seed, engine=engine)
    motion = keyframes_motion(inp.scene, grounding, options, fps=inp.options.fps, job_id=inp.job_id)
    return {"motion": motion.dump()}
