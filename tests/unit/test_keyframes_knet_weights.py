"""The shipped KNET weights (``favor/weights/knet/``) through the knet engine: the refined keyframes
meet the gates without the optimizer's fallback on generated cases.

These tests fail, not skip, when the shipped weights are missing: the product ships them.
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from favor.errors import FavorError
from favor.keyframes import KeyframeOptions, grasp_keyframes
from favor.keyframes.config import KnetOptions
from favor.keyframes.engines.knet import KnetEngine, gate_failures
from favor.keyframes.evaluate import generate_configurations
from favor.knet.runtime import KnetRuntime, shipped_weights

pytestmark = pytest.mark.unit
CASES = 3


@pytest.fixture(scope="module")
def engine() -> KnetEngine:
    assert (shipped_weights() / "knet.onnx").is_file(), f"the shipped KNET weights are missing in {shipped_weights()}"
    return KnetEngine(KnetRuntime.load(shipped_weights()))


def test_shipped_weights_meet_the_gates_without_fallback(engine: KnetEngine) -> None:
    options = replace(KeyframeOptions(engine="knet"), knet=KnetOptions(fallback=False))
    solved = 0
    for config in generate_configurations(12, seed=0):
        if solved == CASES:
            break
        try:
            [step] = grasp_keyframes(config.scene, config.grounding, options, engine=engine)
        except FavorError as e:
            assert e.type == "unreachable"
            continue
        solved += 1
        assert step.engine == "knet" and not step.fallback
        assert not gate_failures(step.metrics, step.place_solution, options), (config.label, step.metrics)
        assert step.metrics.contact and step.metrics.place_contact
    assert solved == CASES
