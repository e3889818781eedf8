"""Schemathesis against the live OpenAPI spec: at least 1,000 generated requests, no 5xx (slow).

Cases are drawn per operation with Hypothesis from schemathesis' strategies (its pytest plugin
does not support this pytest version), sent over loopback, and checked with ``not_a_server_error``.
"""

from __future__ import annotations

from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error

from tests.integration.stack import Stack

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

PER_OPERATION = 200
PER_MODE_ON_POST = 400


@pytest.mark.timeout(600)  # >= 1,000 real HTTP requests: ~60-110 s on 2 busy cores, more than the default 120 s allows
def test_generated_requests_never_get_a_server_error(stack: Stack) -> None:
    schema = schemathesis.openapi.from_url(f"{stack.url}/openapi.json")
    sent: dict[str, int] = {}
    for result in schema.get_all_operations():
        op = result.ok()
        label = f"{op.method.upper()} {op.path}"
        if op.method.upper() == "POST":  # the request body is where the input surface is
            for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
                fuzz(op, f"{label} {mode.value}", stack.url, sent, mode, PER_MODE_ON_POST)
        else:
            fuzz(op, label, stack.url, sent, GenerationMode.POSITIVE, PER_OPERATION)
    assert sum(sent.values()) >= 1000, sent


def fuzz(op: Any, label: str, base_url: str, sent: dict[str, int], mode: GenerationMode, n: int) -> None:
    sent[label] = 0

    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True, database=None)
    @given(case=op.as_strategy(generation_mode=mode))
    def check(case: Any) -> None:
        sent[label] += 1
        case.call_and_validate(base_url=base_url, checks=[not_a_server_error], timeout=10)

    check()
