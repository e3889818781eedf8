"""Motion I: in-between motion with obstacle avoidance and the carried object (paper eq. 5-6).

    >>> from favor.motion import MotionOptions, synthesize_motion
    >>> motion = synthesize_motion(scene, grounding, keyframes_motion, MotionOptions(fps=30))  # doctest: +SKIP

Modules: :mod:`~favor.motion.config` (options), :mod:`~favor.motion.trajectories` (minimum
jerk, clearance arcs), :mod:`~favor.motion.phases` (the timeline), :mod:`~favor.motion.interpolate`
(SO(3) key interpolation), :mod:`~favor.motion.kinematics` (fast FK and subset skinning),
:mod:`~favor.motion.ik` (damped least squares), :mod:`~favor.motion.feet`,
:mod:`~favor.motion.avoidance` (eq. 5), :mod:`~favor.motion.carry` (eq. 6),
:mod:`~favor.motion.synthesize` (the entry point), :mod:`~favor.motion.measure` (metrics),
:mod:`~favor.motion.stage` (pipeline stage, :func:`rearrange`), :mod:`~favor.motion.render_motion`,
:mod:`~favor.motion.evaluate`.
"""

from favor.motion.config import MotionOptions, Timing
from favor.motion.synthesize import Synthesis, synthesize_detailed, synthesize_motion

__all__ = ["MotionOptions", "Synthesis", "Timing", "synthesize_detailed", "synthesize_motion"]
