"""The ``optimize`` keyframe engine: paper eq. 1-4 by optimization from the rest pose.

Per step: the standing spot and hand, the grasp plan, a batched candidate reach, the refine and
closing phases (:func:`favor.keyframes.optimize.solve_grasp`) and the place carried rigidly
(:func:`~favor.keyframes.optimize.solve_place`), over up to ``options.spot_attempts`` spots —
:func:`favor.keyframes.solve.solve_step`, unchanged.  The ``knet`` engine's fallback.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from favor.keyframes.engines import KeyframeEngine, register_engine

if TYPE_CHECKING:
    import torch

    from favor.body import BodyModel
    from favor.keyframes.config import KeyframeOptions
    from favor.keyframes.solve import StepKeyframes
    from favor.keyframes.standing import StandingSpot
    from favor.schemas.motion import GroundingStep
    from favor.schemas.scene import Scene


@register_engine("optimize")
class OptimizeEngine(KeyframeEngine):
    """:func:`favor.keyframes.solve.solve_step` as an engine."""

    def solve_step(
        self,
        model: BodyModel,
        scene: Scene,
        step: GroundingStep,
        options: KeyframeOptions,
        betas: torch.Tensor | None = None,
        previous_spot: StandingSpot | None = None,
    ) -> StepKeyframes:
        from favor.keyframes.solve import solve_step

        return solve_step(model, scene, step, options, betas, previous_spot)
