"""Keyframes I: full-body grasp and place poses by optimization (paper eq. 1-4).

    >>> from favor.keyframes import KeyframeOptions, grasp_keyframes, keyframes_motion
    >>> steps = grasp_keyframes(scene, grounding, KeyframeOptions(hand="auto"))  # doctest: +SKIP
    >>> motion = keyframes_motion(scene, grounding, KeyframeOptions())          # doctest: +SKIP

Modules: :mod:`~favor.keyframes.standing` (where the avatar stands),
:mod:`~favor.keyframes.grasp_choice` (side / top / pinch, palm target, pre-shape),
:mod:`~favor.keyframes.losses` (the objective's terms), :mod:`~favor.keyframes.optimize`
(batched candidate reach, Adam refinement, place), :mod:`~favor.keyframes.closing` (fingers and
hand onto the surface, exact wrist moves), :mod:`~favor.keyframes.mirror` (left hands),
:mod:`~favor.keyframes.solve` (per step), :mod:`~favor.keyframes.motion` (the motion document),
:mod:`~favor.keyframes.stage` (pipeline stage), :mod:`~favor.keyframes.evaluate` (test sets, APD,
``favor eval keyframes``), :mod:`~favor.keyframes.render_pose` (PNG views, ``favor render-pose``).
"""

from favor.keyframes.config import KeyframeOptions, LossWeights
from favor.keyframes.evaluate_metrics import KeyframeMetrics
from favor.keyframes.motion import keyframes_motion, steps_to_motion
from favor.keyframes.solve import StepKeyframes, grasp_keyframes
from favor.keyframes.standing import StandingSpot, choose_standing_spot

__all__ = [
    "KeyframeMetrics",
    "KeyframeOptions",
    "LossWeights",
    "StandingSpot",
    "StepKeyframes",
    "choose_standing_spot",
    "grasp_keyframes",
    "keyframes_motion",
    "steps_to_motion",
]
