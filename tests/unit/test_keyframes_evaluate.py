"""The generated evaluation set and its report."""

from __future__ import annotations

import math

import pytest

from favor.keyframes import KeyframeOptions
from favor.keyframes.evaluate import evaluate, evaluate_keyframes, generate_configurations

pytestmark = pytest.mark.unit


def test_generated_configurations_are_deterministic_and_on_the_table() -> None:
    a = generate_configurations(12, seed=3)
    b = generate_configurations(12, seed=3)
    assert [c.scene.dump() for c in a] == [c.scene.dump() for c in b]
    assert len({c.label for c in a}) > 3  # mixes primitives and assets
    for c in a:
        table, item = c.scene.object("table"), c.scene.object("item")
        assert item.position[2] == pytest.approx(table.shape.size[2])
        step = c.grounding.steps[0]
        dx = step.target_pose.position[0] - step.start_pose.position[0]
        dy = step.target_pose.position[1] - step.start_pose.position[1]
        assert math.hypot(dx, dy) > 0.2


def test_evaluate_reports_what_issue_4_asks() -> None:
    report, steps = evaluate(generate_configurations(1, seed=0), KeyframeOptions().fast())
    assert report.configurations == 1 and report.solved == 1 and report.unreachable == 0
    assert len(steps) == 1
    assert report.contact_ratio in (0.0, 1.0)
    assert report.seconds_per_keyframe_p50 > 0 and report.iterations_p50 >= 1
    assert report.siv_cm3_max >= 0.0
    assert set(report.contact_ratio_by_grasp) == {steps[0].grasp_type}


@pytest.mark.timeout(300)  # four full keyframe solves: ~40 s on 2 idle cores, past 120 s at load 7
def test_eval_entry_point_reports_apd_over_seeds() -> None:
    report = evaluate_keyframes(count=1, seeds=2, diversity_count=1, options=KeyframeOptions().fast())
    d = report.as_dict()
    assert d["configurations"] == 1 and d["apd_seeds"] == 2 and d["apd_configurations"] == 1
    assert d["apd_grasp_m_mean"] > 0.005  # seeds give different grasps (metres, mean per-vertex)
    assert 0.0 <= d["apd_contact_ratio"] <= 1.0
    assert evaluate_keyframes(count=1, seeds=1, options=KeyframeOptions().fast()).apd_seeds == 0
