"""One small synthesized motion (the example can, 10 fps) shared by the export tests."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

from favor.motion import MotionOptions, synthesize_motion
from favor.motion.examples import make_case
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene


@cache
def can_motion() -> tuple[Scene, Motion]:
    """(scene, motion) of the right-hand can rearrangement, ~60 frames with a grasp and a release (~2 s)."""
    scene, grounding, doc = make_case()
    options = replace(MotionOptions(fps=10).fast(), avoid=False, carry_refine=False)
    return scene, synthesize_motion(scene, grounding, doc, options, job_id="0123456789abcdef0123456789abcdef")
