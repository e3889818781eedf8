"""Instructions for a generated task: templates over every relation, then a paraphrase.

:data:`TEMPLATES` holds several phrasings per relation of docs/contracts.md#relations (``{obj}``, ``{ref}``,
``{region}``, ``{support}`` are noun phrases).  A :class:`Paraphraser` rewrites the filled
template: :class:`RuleParaphraser` (the default, offline) swaps the verb, adds or drops a polite
frame and names an object by one of its asset-library synonyms that maps back to the same asset
(:func:`favor.geometry.assets.find_asset`), so the grounding can still resolve it;
:class:`LLMParaphraser` asks the OpenAI-compatible endpoint of :mod:`favor.grounding.llm_openai`
when grounding is configured with ``FAVOR_GROUNDING_LLM=openai`` (falling back to the rules
when the endpoint fails).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from favor.datagen.scenes import ScenePlan, category_of
from favor.errors import FavorError
from favor.geometry.assets import SPECS, find_asset

TEMPLATES: dict[str, tuple[str, ...]] = {
    "on": ("put the {obj} on the {ref}", "place the {obj} on top of the {ref}", "set the {obj} onto the {ref}"),
    "in": ("put the {obj} in the {ref}", "place the {obj} inside the {ref}", "drop the {obj} into the {ref}"),
    "next_to": ("put the {obj} next to the {ref}", "place the {obj} beside the {ref}", "move the {obj} near the {ref}"),
    "left_of": ("put the {obj} to the left of the {ref}", "place the {obj} left of the {ref}"),
    "right_of": ("put the {obj} to the right of the {ref}", "place the {obj} right of the {ref}"),
    "in_front_of": ("put the {obj} in front of the {ref}", "move the {obj} in front of the {ref}"),
    "behind": ("put the {obj} behind the {ref}", "place the {obj} behind the {ref}"),
    "at": (
        "put the {obj} on the {region} side of the {support}",
        "set the {obj} on the {region} half of the {support}",
        "place the {obj} on the {region} part of the {support}",
    ),
}
"""Phrasings per relation; every relation of :data:`favor.schemas.motion.SINGLE_REFERENCE_RELATIONS` has some
(the generator makes no "between" tasks)."""
REGION_WORDS = {"left": "left", "right": "right", "front": "front", "back": "back", "center": "middle"}
VERBS = {"put": ("put", "place", "set"), "place": ("place", "put", "set"), "move": ("move", "put"),
         "set": ("set", "put"), "drop": ("drop", "put")}  # fmt: skip
FRAMES = ("{}", "please {}", "could you {}?", "{}, please", "I'd like you to {}", "can you {} for me?")


@dataclass(frozen=True)
class Instruction:
    """The instruction text and how it was made (template index, paraphraser)."""

    text: str
    template: str
    paraphrase: str


class Paraphraser(Protocol):
    name: str

    def paraphrase(self, text: str, plan: ScenePlan, rng: np.random.Generator) -> str: ...


def _asset_of(plan: ScenePlan, oid: str) -> str:
    obj = next(o for o in plan.scene["objects"] if o["id"] == oid)
    return str(obj["shape"].get("name", obj["category"])) if obj["shape"]["type"] == "asset" else obj["category"]


def fill_template(plan: ScenePlan, rng: np.random.Generator) -> tuple[str, str]:
    """``(text, template)`` of a randomly chosen template of the plan's relation."""
    t = plan.task
    options = TEMPLATES[t.relation]
    template = options[int(rng.integers(len(options)))]
    support = plan.category("support")
    words = {
        "obj": plan.category(t.object),
        "ref": plan.category(t.reference) if t.reference else "",
        "region": REGION_WORDS.get(t.region or "", t.region or ""),
        "support": support,
    }
    if t.relation == "at" and t.region == "center":
        template = "put the {obj} in the {region} of the {support}"
    return template.format(**words), template


class RuleParaphraser:
    """Offline paraphrases: verb swap, a polite frame, asset synonyms that still name the same asset."""

    name = "rules"

    def paraphrase(self, text: str, plan: ScenePlan, rng: np.random.Generator) -> str:
        words = text.split(" ", 1)
        verb, rest = words[0], words[1] if len(words) > 1 else ""
        verb = str(rng.choice(VERBS.get(verb, (verb,))))
        for oid in (plan.task.object, plan.task.reference):
            if not oid or oid == "support" or rng.random() < 0.5:
                continue
            asset = _asset_of(plan, oid)
            if asset not in SPECS:
                continue
            cat = category_of(asset)
            names = [s for s in SPECS[asset].synonyms if find_asset(s) == asset and s not in (cat, cat + "s")]
            if names:
                rest = rest.replace(f"the {category_of(asset)}", f"the {rng.choice(names)}", 1)
        frame = FRAMES[int(rng.integers(len(FRAMES)))]
        return frame.format(f"{verb} {rest}".strip())


class LLMParaphraser:
    """Paraphrases from the OpenAI-compatible chat endpoint (``FAVOR_LLM_*``); the rules when it fails."""

    name = "openai"

    def __init__(self, settings: Any = None, transport: Any = None) -> None:
        import httpx

        from favor.grounding.llm_openai import OpenAISettings

        self.cfg = settings or OpenAISettings()
        self.fallback = RuleParaphraser()
        headers = {"Content-Type": "application/json"}
        if self.cfg.api_key is not None:
            headers["Authorization"] = f"Bearer {self.cfg.api_key.get_secret_value()}"
        self.client = httpx.Client(
            base_url=self.cfg.base_url.rstrip("/") + "/",
            headers=headers,
            transport=transport,
            timeout=self.cfg.timeout_s,
        )

    def paraphrase(self, text: str, plan: ScenePlan, rng: np.random.Generator) -> str:
        import httpx

        body = {
            "model": self.cfg.model,
            "temperature": 0.9,
            "seed": int(rng.integers(2**31)),
            "messages": [
                {"role": "system", "content": "Rephrase the tabletop instruction once, as a person would say it. "
                 "Keep every object name and the spatial relation; answer with the sentence only."},
                {"role": "user", "content": text},
            ],
        }  # fmt: skip
        try:
            r = self.client.post("chat/completions", json=body)
            r.raise_for_status()
            out = str(r.json()["choices"][0]["message"]["content"]).strip().strip('"')
        except (httpx.HTTPError, KeyError, IndexError, TypeError, json.JSONDecodeError):
            return self.fallback.paraphrase(text, plan, rng)
        return out if 0 < len(out) <= 300 else self.fallback.paraphrase(text, plan, rng)


def default_paraphraser() -> Paraphraser:
    """:class:`LLMParaphraser` when grounding uses the openai backend and it is configured, else the rules."""
    from favor.grounding.llm import get_grounding_settings

    if get_grounding_settings().llm == "openai":
        try:
            return LLMParaphraser()
        except (FavorError, ValueError):
            pass
    return RuleParaphraser()


def make_instruction(
    plan: ScenePlan, rng: np.random.Generator, paraphraser: Paraphraser | None = None, paraphrase_p: float = 0.7
) -> Instruction:
    """A template filled for the plan, paraphrased with probability ``paraphrase_p``."""
    text, template = fill_template(plan, rng)
    if rng.random() < paraphrase_p:
        p = paraphraser or RuleParaphraser()
        return Instruction(p.paraphrase(text, plan, rng), template, p.name)
    return Instruction(text, template, "none")
