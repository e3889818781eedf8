"""Backend ``openai``: any OpenAI-compatible chat-completions endpoint (OpenAI, vLLM, llama.cpp, Ollama).

Settings (env prefix ``FAVOR_LLM_``): ``BASE_URL`` and ``MODEL`` are required,
``API_KEY`` optional (local servers need none).  The reply is constrained by a
JSON schema (``response_format``), then validated twice before use: as JSON of
that schema, and as a program the whitelist grammar accepts.  Transport
errors, timeouts, 429 and 5xx are retried with exponential backoff (honouring
``Retry-After``); an invalid reply is retried with the reason fed back.  Every
failure ends as a :class:`FavorError` — ``llm-unavailable`` (503) or
``llm-invalid-output`` (502) — never as an exception from httpx.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, SecretStr, ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

from favor.errors import FavorError
from favor.grounding.llm import LLM, GroundingSettings, register_llm, scene_summary
from favor.grounding.program import RELATION_FUNCTIONS, parse_program
from favor.schemas.scene import Scene

RETRY_STATUS = frozenset({408, 409, 425, 429, 500, 502, 503, 504})


class OpenAISettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="FAVOR_LLM_", extra="ignore")

    base_url: str = Field(description="e.g. https://api.openai.com/v1 or http://localhost:11434/v1")
    model: str = Field(min_length=1)
    api_key: SecretStr | None = None
    timeout_s: float = Field(30.0, gt=0, le=600)
    connect_timeout_s: float = Field(5.0, gt=0, le=120)
    max_retries: int = Field(3, ge=0, le=10, description="retries after the first attempt")
    backoff_s: float = Field(0.5, ge=0, le=30)
    max_backoff_s: float = Field(8.0, ge=0, le=120)
    temperature: float = Field(0.0, ge=0, le=2)
    structured_output: bool = Field(True, description="send response_format=json_schema (off: json_object)")


class Reply(BaseModel):
    """The JSON the model must answer with."""

    model_config = ConfigDict(extra="forbid")
    program: str = Field(max_length=4000)
    refusal: str | None = None


REPLY_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "program": {"type": "string", "description": "the locate() program, one statement per line"},
        "refusal": {"type": ["string", "null"], "description": "why the instruction asks for no rearrangement"},
    },
    "required": ["program", "refusal"],
    "additionalProperties": False,
}

SYSTEM_PROMPT = f"""You turn a rearrangement instruction for a tabletop scene into a tiny program.
Grammar (nothing else is accepted):
  var = locate("noun phrase from the instruction")      # one object
  var = locate("noun phrase", exclude=[other_var])     # a different one ("the other mug")
  var = locate_all("noun phrase")                      # several ("both mugs")
  place(var, RELATION(ref_var))     RELATION in {", ".join(sorted(set(RELATION_FUNCTIONS) - {"in_", "at"}))}
  place(var, at(support_var, "REGION"))  or  place(var, at("REGION"))
REGION in left, right, front, back, center, front_left, front_right, back_left, back_right, front_edge,
back_edge, left_edge, right_edge, corner, side.  Left/right/front/back are from the avatar's point of view.
One place() per object moved, in the order the instruction gives.  Keep the instruction's own words in
locate() (colour, material, size, "on the left"); use object ids only when the words name an id exactly.
If the instruction asks to move nothing, answer with an empty program and say why in "refusal".
Example: "please put the wine bottle on top of the rack" ->
{{"program": "bottle = locate(\\"wine bottle\\")\\nrack = locate(\\"rack\\")\\nplace(bottle, on(rack))",
 "refusal": null}}"""


def unavailable(detail: str) -> FavorError:
    return FavorError("llm-unavailable", detail, 503, "LLM unavailable")


def invalid_output(detail: str) -> FavorError:
    return FavorError("llm-invalid-output", detail, 502, "LLM output invalid")


@register_llm("openai")
class OpenAILLM(LLM):
    name = "openai"

    def __init__(
        self,
        settings: GroundingSettings | None = None,
        llm_settings: OpenAISettings | None = None,
        transport: Any = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        import httpx

        try:
            self.cfg = llm_settings or OpenAISettings()
        except ValidationError as e:
            missing = ", ".join("FAVOR_LLM_" + str(err["loc"][0]).upper() for err in e.errors())
            raise unavailable(
                f"the openai LLM backend is not configured: set {missing} "
                "(FAVOR_LLM_BASE_URL, FAVOR_LLM_MODEL, optional FAVOR_LLM_API_KEY)"
            ) from e
        headers = {"Content-Type": "application/json"}
        if self.cfg.api_key is not None:
            headers["Authorization"] = f"Bearer {self.cfg.api_key.get_secret_value()}"
        self._httpx = httpx
        self.client = httpx.Client(
            base_url=self.cfg.base_url.rstrip("/") + "/",
            headers=headers,
            transport=transport,
            timeout=httpx.Timeout(self.cfg.timeout_s, connect=self.cfg.connect_timeout_s),
        )
        self.sleep = sleep

    @classmethod
    def is_available(cls) -> bool:
        try:
            import httpx  # noqa: F401
        except ImportError:
            return False
        return True

    def _body(self, messages: list[dict[str, str]]) -> dict[str, Any]:
        fmt: dict[str, Any] = (
            {"type": "json_schema", "json_schema": {"name": "locate_program", "strict": True, "schema": REPLY_SCHEMA}}
            if self.cfg.structured_output
            else {"type": "json_object"}
        )
        return {
            "model": self.cfg.model,
            "messages": messages,
            "temperature": self.cfg.temperature,
            "response_format": fmt,
        }

    def _post(self, body: dict[str, Any]) -> dict[str, Any]:
        """One chat completion, retried on transient failures."""
        httpx = self._httpx
        attempt = 0
        while True:
            delay = min(self.cfg.max_backoff_s, self.cfg.backoff_s * 2**attempt)
            try:
                r = self.client.post("chat/completions", json=body)
            except httpx.TimeoutException as e:
                why = f"the LLM endpoint timed out ({type(e).__name__}, timeout {self.cfg.timeout_s:g} s)"
            except httpx.HTTPError as e:
                why = f"cannot reach the LLM endpoint {self.cfg.base_url}: {type(e).__name__}: {e}"
            else:
                if r.status_code == 200:
                    try:
                        data = r.json()
                    except ValueError as e:
                        raise invalid_output(f"the LLM endpoint answered non-JSON: {r.text[:200]!r}") from e
                    if not isinstance(data, dict):
                        raise invalid_output("the LLM endpoint answered JSON that is not an object")
                    return data
                why = f"the LLM endpoint answered HTTP {r.status_code}: {r.text[:200]}"
                if r.status_code not in RETRY_STATUS:
                    raise unavailable(why)
                retry_after = r.headers.get("retry-after")
                if retry_after:
                    with contextlib.suppress(ValueError):
                        delay = min(self.cfg.max_backoff_s, max(delay, float(retry_after)))
            if attempt >= self.cfg.max_retries:
                raise unavailable(f"{why} (after {attempt + 1} attempts)")
            attempt += 1
            self.sleep(delay)

    @staticmethod
    def _content(data: dict[str, Any]) -> str:
        try:
            message = data["choices"][0]["message"]
        except (KeyError, IndexError, TypeError) as e:
            raise invalid_output("the LLM reply has no choices[0].message") from e
        if message.get("refusal"):
            raise FavorError(
                "invalid-instruction", f"the LLM refused: {message['refusal']}", 422, "Invalid instruction"
            )
        content = message.get("content")
        if not isinstance(content, str) or not content.strip():
            raise invalid_output("the LLM reply has no text content")
        text = content.strip()
        if text.startswith("```"):
            text = text.strip("`").removeprefix("json").strip()
        return text

    def write_program(self, instruction: str, scene: Scene) -> str:
        user = json.dumps({"scene_objects": scene_summary(scene), "instruction": instruction})
        messages = [{"role": "system", "content": SYSTEM_PROMPT}, {"role": "user", "content": user}]
        problem = ""
        for _ in range(self.cfg.max_retries + 1):
            text = self._content(self._post(self._body(messages)))
            try:
                reply = Reply.model_validate_json(text)
            except ValidationError as e:
                problem = f"the reply is not JSON of the required schema: {e.errors()[0]['msg']}"
            else:
                if reply.refusal and not reply.program.strip():
                    raise FavorError("invalid-instruction", reply.refusal, 422, "Invalid instruction")
                try:
                    parse_program(reply.program)
                    return reply.program
                except FavorError as e:
                    problem = e.detail
            messages = [
                *messages,
                {"role": "assistant", "content": text},
                {
                    "role": "user",
                    "content": f"That was refused: {problem}. Answer again, following the grammar exactly.",
                },
            ]
        raise invalid_output(
            f"the LLM did not produce a valid program after {self.cfg.max_retries + 1} tries: {problem}"
        )
