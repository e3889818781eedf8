"""LLM backends: registry and settings, the scripted mock, the OpenAI-compatible client (httpx MockTransport)."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import pytest
from pydantic import ValidationError

from favor.errors import FavorError
from favor.grounding.engine import GroundingOptions, ground
from favor.grounding.llm import GroundingSettings, get_llm, llm_names
from favor.grounding.llm_mock import MockLLM
from favor.grounding.llm_openai import OpenAILLM, OpenAISettings
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
GOOD = 'bottle = locate("wine bottle")\nrack = locate("rack")\nplace(bottle, on(rack))'


@pytest.fixture(scope="module")
def kitchen() -> Scene:
    return Scene.model_validate(json.loads((EXAMPLES / "kitchen_counter.json").read_text()))


def test_backends_are_chosen_by_settings_and_unknown_names_list_the_choices(monkeypatch) -> None:
    assert set(llm_names()) == {"rules", "openai", "mock"}
    monkeypatch.setenv("FAVOR_GROUNDING_LLM", "mock")
    assert GroundingSettings().llm == "mock"
    assert get_llm(settings=GroundingSettings()).name == "mock"
    monkeypatch.setenv("FAVOR_GROUNDING_LLM", "gpt5")
    with pytest.raises(ValidationError, match="rules, openai, mock"):
        GroundingSettings()
    assert get_llm("rules", GroundingSettings(llm="rules")).name == "rules"


def test_mock_mapping_sequence_and_missing(kitchen: Scene, tmp_path: Path) -> None:
    m = MockLLM(script={"go": GOOD})
    assert m.write_program("go", kitchen) == GOOD
    with pytest.raises(FavorError) as e:
        m.write_program("other", kitchen)
    assert e.value.type == "llm-invalid-output"
    seq = MockLLM(script=[GOOD])
    assert seq.write_program("anything", kitchen) == GOOD
    with pytest.raises(FavorError):
        seq.write_program("again", kitchen)
    f = tmp_path / "script.json"
    f.write_text(json.dumps({"x": GOOD}))
    assert MockLLM(GroundingSettings(mock_script=f)).write_program("x", kitchen) == GOOD


def test_ground_runs_a_scripted_program_and_returns_its_text(kitchen: Scene) -> None:
    g = ground(kitchen, "whatever the user said", GroundingOptions(llm=MockLLM(script=[GOOD])))
    assert g.program == GOOD
    assert [(s.object, s.relation, s.reference) for s in g.steps] == [("wine_bottle", "on", "rack")]


def test_a_hostile_mock_program_is_refused_before_it_runs(kitchen: Scene) -> None:
    evil = 'x = locate("rack")\n__import__("os").system("echo hi")'
    with pytest.raises(FavorError) as e:
        ground(kitchen, "x", GroundingOptions(llm=MockLLM(script=[evil])))
    assert e.value.type == "invalid-instruction"


def _reply(content: str, status: int = 200, **headers: str) -> httpx.Response:
    return httpx.Response(
        status, json={"choices": [{"message": {"role": "assistant", "content": content}}]}, headers=headers
    )


def _client(handler, **cfg) -> tuple[OpenAILLM, list[float]]:
    sleeps: list[float] = []
    settings = OpenAISettings(
        base_url="http://llm.test/v1", model="tiny", api_key="sk-test", max_retries=2, backoff_s=0.25, **cfg
    )
    return OpenAILLM(llm_settings=settings, transport=httpx.MockTransport(handler), sleep=sleeps.append), sleeps


def test_openai_request_shape_and_success(kitchen: Scene) -> None:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return _reply(json.dumps({"program": GOOD, "refusal": None}))

    llm, sleeps = _client(handler)
    assert llm.write_program("put the wine bottle on the rack", kitchen) == GOOD
    req = seen[0]
    assert str(req.url) == "http://llm.test/v1/chat/completions"
    assert req.headers["authorization"] == "Bearer sk-test"
    body = json.loads(req.content)
    assert body["model"] == "tiny" and body["temperature"] == 0
    assert body["response_format"]["type"] == "json_schema"
    assert body["response_format"]["json_schema"]["schema"]["required"] == ["program", "refusal"]
    user = json.loads(body["messages"][1]["content"])
    assert user["instruction"] == "put the wine bottle on the rack"
    assert {"id": "rack", "category": "rack", "description": "wooden dish rack", "static": True} in user[
        "scene_objects"
    ]
    assert sleeps == []


def test_openai_retries_5xx_and_429_with_backoff_then_succeeds(kitchen: Scene) -> None:
    answers = [
        httpx.Response(503, text="busy"),
        httpx.Response(429, headers={"retry-after": "1.5"}, text="slow"),
        _reply("```json\n" + json.dumps({"program": GOOD, "refusal": None}) + "\n```"),
    ]

    llm, sleeps = _client(lambda r: answers.pop(0))
    assert llm.write_program("x", kitchen) == GOOD
    assert sleeps == [0.25, 1.5]


def test_openai_timeouts_become_llm_unavailable(kitchen: Scene) -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        raise httpx.ReadTimeout("slow", request=request)

    llm, sleeps = _client(handler)
    with pytest.raises(FavorError) as e:
        llm.write_program("x", kitchen)
    assert e.value.type == "llm-unavailable" and e.value.status == 503
    assert "timed out" in e.value.detail and "3 attempts" in e.value.detail
    assert sleeps == [0.25, 0.5]


def test_openai_auth_failure_is_not_retried(kitchen: Scene) -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(1)
        return httpx.Response(401, json={"error": "bad key"})

    llm, _ = _client(handler)
    with pytest.raises(FavorError, match="HTTP 401") as e:
        llm.write_program("x", kitchen)
    assert e.value.type == "llm-unavailable" and len(calls) == 1


def test_openai_invalid_replies_are_fed_back_then_reported(kitchen: Scene) -> None:
    bodies: list[dict] = []

    def handler(request: httpx.Request) -> httpx.Response:
        bodies.append(json.loads(request.content))
        return _reply(json.dumps({"program": "import os", "refusal": None}))

    llm, _ = _client(handler)
    with pytest.raises(FavorError) as e:
        llm.write_program("x", kitchen)
    assert e.value.type == "llm-invalid-output" and "imports are not allowed" in e.value.detail
    assert len(bodies) == 3
    assert "refused" in bodies[-1]["messages"][-1]["content"]


@pytest.mark.parametrize("content", ["not json", json.dumps({"program": GOOD, "extra": 1}), json.dumps([1])])
def test_openai_schema_violations_are_retried(kitchen: Scene, content: str) -> None:
    answers = [_reply(content), _reply(json.dumps({"program": GOOD, "refusal": None}))]
    llm, _ = _client(lambda r: answers.pop(0))
    assert llm.write_program("x", kitchen) == GOOD


def test_openai_refusal_and_broken_envelopes(kitchen: Scene) -> None:
    llm, _ = _client(lambda r: _reply(json.dumps({"program": "", "refusal": "nothing to move"})))
    with pytest.raises(FavorError) as e:
        llm.write_program("hello", kitchen)
    assert e.value.type == "invalid-instruction" and "nothing to move" in e.value.detail
    llm, _ = _client(lambda r: httpx.Response(200, json={"id": "x"}))
    with pytest.raises(FavorError) as e:
        llm.write_program("x", kitchen)
    assert e.value.type == "llm-invalid-output"
    llm, _ = _client(lambda r: httpx.Response(200, text="<html>"))
    with pytest.raises(FavorError) as e:
        llm.write_program("x", kitchen)
    assert e.value.type == "llm-invalid-output"


def test_openai_without_configuration_is_a_clear_problem(monkeypatch) -> None:
    for var in ("FAVOR_LLM_BASE_URL", "FAVOR_LLM_MODEL"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(FavorError) as e:
        get_llm("openai", GroundingSettings())
    assert e.value.type == "llm-unavailable" and "FAVOR_LLM_BASE_URL" in e.value.detail
