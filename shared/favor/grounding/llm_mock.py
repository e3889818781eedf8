"""Backend ``mock``: scripted programs, for tests and demos that must not depend on a parser or a network.

A script is a mapping ``instruction → program``, a sequence of programs served
in order, or a callable.  ``FAVOR_GROUNDING_MOCK_SCRIPT`` may name a JSON file
holding the mapping.  An instruction the script does not cover is a clear
``llm-invalid-output`` problem, never a silent fallback to another backend.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence

from favor.errors import FavorError
from favor.grounding.llm import LLM, GroundingSettings, register_llm
from favor.schemas.scene import Scene

Script = Mapping[str, str] | Sequence[str] | Callable[[str, Scene], str]


@register_llm("mock")
class MockLLM(LLM):
    name = "mock"

    def __init__(self, settings: GroundingSettings | None = None, script: Script | None = None) -> None:
        if script is None and settings is not None and settings.mock_script is not None:
            try:
                script = json.loads(settings.mock_script.read_text())
            except (OSError, ValueError) as e:
                raise ValueError(
                    f"FAVOR_GROUNDING_MOCK_SCRIPT={settings.mock_script}: cannot read a JSON "
                    f"object of instruction → program ({e})"
                ) from e
        self.script: Script = script if script is not None else {}
        self.calls: list[str] = []

    def write_program(self, instruction: str, scene: Scene) -> str:
        self.calls.append(instruction)
        s = self.script
        if callable(s):
            return s(instruction, scene)
        if isinstance(s, Mapping):
            if instruction in s:
                return s[instruction]
            raise FavorError(
                "llm-invalid-output",
                f"the mock LLM has no scripted program for '{instruction}'",
                502,
                "LLM output invalid",
            )
        k = len(self.calls) - 1
        if k < len(s):
            return s[k]
        raise FavorError(
            "llm-invalid-output", f"the mock LLM's script has only {len(s)} programs", 502, "LLM output invalid"
        )
