"""The ``grounding`` pipeline stage: request → ``{"grounding": <the motion's grounding object>}``
(docs/contracts.md#motion)."""

from __future__ import annotations

from typing import Any

from favor.grounding.engine import GroundingOptions, ground
from favor.pipeline import StageInput, register


@register("grounding")
def grounding_stage(inp: StageInput) -> dict[str, Any]:
    """Pure function of the request; idempotent on (job id, stage) because it is deterministic."""
    hand = inp.options.hand if inp.options.hand in ("right", "left", "auto") else "auto"
    result = ground(inp.scene, inp.instruction, GroundingOptions(hand=hand))
    return {"grounding": result.model_dump(mode="json")}
