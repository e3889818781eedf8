"""The JSON depth limit: the text scan (fast path) against the walk over the decoded document."""

from __future__ import annotations

import json
import random
from typing import Any

import pytest

from favor.errors import FavorError
from favor.schemas.validate import _json_depth, _text_depth, parse_json
from favor.settings import Limits

pytestmark = pytest.mark.unit

_TRICKY = ["a", "", "[", "]", '{"x": [1]}', "\\", '\\"', '"', '\\\\"[', "é[ü]", "\u2028", "\\u005b", "}}}]]]"]


def _random_doc(rng: random.Random, depth: int) -> Any:
    if depth == 0 or rng.random() < 0.25:
        return rng.choice([0, -1.5e-3, True, None, rng.choice(_TRICKY)])
    if rng.random() < 0.5:
        return [_random_doc(rng, depth - 1) for _ in range(rng.randint(0, 3))]
    return {rng.choice(_TRICKY) + str(i): _random_doc(rng, depth - 1) for i in range(rng.randint(0, 3))}


def test_the_text_scan_finds_the_depth_the_walk_finds() -> None:
    rng = random.Random(7)
    for _ in range(2000):
        doc = _random_doc(rng, rng.randint(0, 9))
        for text in (json.dumps(doc), json.dumps(doc, ensure_ascii=False, indent=1)):
            assert _text_depth(text.encode()) == _json_depth(doc, 10_000), text


def test_a_document_nested_past_the_limit_is_refused_and_one_at_it_is_not() -> None:
    limits = Limits(max_json_depth=5)
    at, past = '{"a": [[[["[[[[[["]]]]}', '{"a": [[[[["x"]]]]]}'
    assert parse_json(at, what="request", limits=limits) == {"a": [[[["[[[[[["]]]]}
    with pytest.raises(FavorError, match="nested deeper than 5 levels"):
        parse_json(past.encode(), what="request", limits=limits)
