"""The one unit-suffix rule (favor.units) on every field of the keyframe and motion configs."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import pytest

from favor.inet.rollout import RolloutConfig
from favor.keyframes import config as keyframe_config
from favor.keyframes import standing
from favor.keyframes.config import KeyframeOptions
from favor.motion import config as motion_config
from favor.motion.config import MotionOptions
from favor.units import Metres, Seconds, config_classes, name_suffix, unit_violations

pytestmark = pytest.mark.unit

CONFIGS = config_classes(KeyframeOptions, MotionOptions, RolloutConfig)
"""The keyframe and in-between options with everything nested in them, and the INET engine's rollout config."""


def _module_dataclasses(*modules: object) -> set[type]:
    return {v for m in modules for v in vars(m).values() if isinstance(v, type) and dataclasses.is_dataclass(v)}


def test_every_config_dataclass_is_reached_from_the_options() -> None:
    """A config class the options do not hold would escape the rule and the users."""
    declared = _module_dataclasses(keyframe_config, motion_config) | {standing.ReachModel, standing.SpotSearch}
    assert declared <= set(CONFIGS), declared - set(CONFIGS)


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__qualname__)
def test_config_fields_follow_the_unit_suffix_rule(cls: type) -> None:
    assert unit_violations(cls) == []


@dataclass(frozen=True)
class _Broken:
    gap_m: float = 0.1
    """A suffix without its unit type."""
    reach: Metres = 0.5
    """A unit type without its suffix."""
    wait: float = 0.2
    """How long to wait, seconds."""
    delay_s: Metres = 0.1
    """A suffix naming another unit than its type."""
    weight: float = 3.0
    """Per metre of depth (a weight may say what it is per)."""
    hold_s: Seconds = 0.3
    """Fine."""


def test_the_checker_reports_each_kind_of_break() -> None:
    problems = unit_violations(_Broken)
    assert len(problems) == 4, problems
    for name in ("gap_m", "reach", "wait", "delay_s"):
        assert any(f"_Broken.{name}:" in p for p in problems), (name, problems)


def test_suffixes_match_longest_first() -> None:
    assert name_suffix("hand_speed_m_s") == "m_s"
    assert name_suffix("max_joint_step_rad_s") == "rad_s"
    assert name_suffix("hold_s") == "s"
    assert name_suffix("ik_damping_m2") == "m2"
    assert name_suffix("lift_directions") is None
