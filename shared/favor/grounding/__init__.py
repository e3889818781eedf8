"""Scene-language grounding: instruction → locate() program → start and target poses (docs/contracts.md#pipeline).

Public API::

    from favor.grounding import ground, GroundingOptions
    grounding = ground(scene, "please put the wine bottle on top of the rack")

Heavy parts (MuJoCo, the MiniLM embedder, httpx for the openai backend) are
imported only when used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from favor.grounding.engine import GroundingOptions, GroundingResult, ground, ground_detailed, warm_up
    from favor.grounding.llm import LLM, GroundingSettings, get_llm, register_llm

__all__ = [
    "LLM",
    "GroundingOptions",
    "GroundingResult",
    "GroundingSettings",
    "get_llm",
    "ground",
    "ground_detailed",
    "register_llm",
    "warm_up",
]

_WHERE = {
    "GroundingOptions": "favor.grounding.engine",
    "GroundingResult": "favor.grounding.engine",
    "ground": "favor.grounding.engine",
    "ground_detailed": "favor.grounding.engine",
    "LLM": "favor.grounding.llm",
    "GroundingSettings": "favor.grounding.llm",
    "get_llm": "favor.grounding.llm",
    "register_llm": "favor.grounding.llm",
    "warm_up": "favor.grounding.engine",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'favor.grounding' has no attribute {name!r}")
