"""Paraphrasers: the rules keep the asset, the LLM paraphraser uses the endpoint and falls back to the rules."""

from __future__ import annotations

import json

import httpx
import numpy as np
import pytest

from favor.datagen.instructions import LLMParaphraser, RuleParaphraser, default_paraphraser, fill_template
from favor.datagen.scenes import random_layout
from favor.errors import FavorError
from favor.geometry.assets import find_asset
from favor.grounding.llm_openai import OpenAISettings

pytestmark = pytest.mark.unit


def _plan(relation: str = "next_to"):
    rng = np.random.default_rng([1, 2])
    for _ in range(10):
        try:
            return random_layout(rng, "p", relation=relation)
        except FavorError:
            continue
    raise AssertionError("no layout")


def test_rule_paraphrases_vary_and_name_the_same_assets():
    plan = _plan()
    rules = RuleParaphraser()
    texts = {rules.paraphrase(fill_template(plan, np.random.default_rng(k))[0], plan, np.random.default_rng(k))
             for k in range(30)}  # fmt: skip
    assert len(texts) >= 10
    moved = next(o for o in plan.scene["objects"] if o["id"] == plan.task.object)["shape"]["name"]
    for text in texts:
        words = text.lower().rstrip("?").replace(", please", "").split(" the ")
        assert any(find_asset(w.split(" next")[0].split(" beside")[0].split(" near")[0]) == moved for w in words), text


def _settings() -> OpenAISettings:
    return OpenAISettings(base_url="http://llm.test/v1", model="m")


def test_llm_paraphraser_uses_the_endpoint():
    seen = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(json.loads(request.content))
        return httpx.Response(200, json={"choices": [{"message": {"content": '"kindly put the mug by the plate"'}}]})

    p = LLMParaphraser(_settings(), transport=httpx.MockTransport(handler))
    out = p.paraphrase("put the mug next to the plate", _plan(), np.random.default_rng(0))
    assert out == "kindly put the mug by the plate"
    assert seen[0]["model"] == "m" and seen[0]["messages"][1]["content"] == "put the mug next to the plate"


def test_llm_paraphraser_falls_back_to_the_rules_when_the_endpoint_fails():
    p = LLMParaphraser(_settings(), transport=httpx.MockTransport(lambda r: httpx.Response(503, text="busy")))
    plan = _plan()
    text = fill_template(plan, np.random.default_rng(3))[0]
    out = p.paraphrase(text, plan, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    rng.integers(2**31)  # the request's seed was drawn before the endpoint failed
    assert out == RuleParaphraser().paraphrase(text, plan, rng)


def test_default_paraphraser_is_the_rules_without_an_llm_backend():
    assert default_paraphraser().name == "rules"
