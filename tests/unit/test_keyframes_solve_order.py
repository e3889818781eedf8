"""The order in which ``solve_step`` tries standing spots, carries and turns (the solver itself faked)."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from favor.keyframes import solve
from favor.keyframes.config import KeyframeOptions, SolveConfig
from favor.schemas.scene import BoxShape

pytestmark = pytest.mark.unit


def _result(spot: str, place_spot: str | None, miss_mm: float, rotation_deg: float, T: np.ndarray) -> Any:
    terms = {"place_position_mm": miss_mm, "place_rotation_deg": rotation_deg, "place_collision_mm": 0.0}
    return SimpleNamespace(
        spot=spot, hand="right", place_spot=place_spot, T_world_object_target=T, metrics=SimpleNamespace(contact=True),
        grasp_solution=SimpleNamespace(seconds=1.0), place_solution=SimpleNamespace(terms=terms, seconds=1.0),
    )  # fmt: skip


@pytest.fixture
def faked(monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """``solve_step`` with the problem, the spots and ``_solve_at`` replaced; ``outcome[(spot, place_spot)]``
    gives (miss mm, rotation deg) per attempt and ``calls`` records them."""
    state: dict[str, Any] = {"calls": [], "outcome": {}, "turned": {}, "left": {}}
    box = SimpleNamespace(shape=BoxShape(type="box", size=[0.15, 0.22, 0.03]))
    T_target = np.eye(4)
    T_target[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # a quarter turn
    monkeypatch.setattr(solve, "step_problem", lambda scene, step: (box, scene, np.eye(4), T_target))
    monkeypatch.setattr(solve, "step_spots", lambda *a, **k: [("a", "right", None), ("b", "right", None)])
    monkeypatch.setattr(solve, "carry_spots", lambda *a, **k: [("a", "c", "right")])

    def solve_at(*args: Any) -> Any:  # (model, scene, step, obj, spot, hand, betas, options, T, place_spot)
        spot, hand, T, place_spot = args[4], args[5], args[8], args[9] if len(args) > 9 else None
        turned = not np.allclose(T, T_target)
        state["calls"].append((spot, place_spot, turned) if hand == "right" else (spot, place_spot, turned, hand))
        table = state["left"] if hand == "left" else state["turned" if turned else "outcome"]
        miss, rot = table[(spot, place_spot)]
        result = _result(spot, place_spot, miss, rot, T)
        result.hand = hand
        return result

    monkeypatch.setattr(solve, "_solve_at", solve_at)
    return state


def test_a_place_no_single_spot_holds_is_carried_to_a_spot_beside_the_target(faked: dict[str, Any]) -> None:
    faked["outcome"] = {("a", None): (70.0, 5.0), ("b", None): (40.0, 5.0), ("a", "c"): (0.5, 5.0)}
    best = solve.solve_step(None, None, None, KeyframeOptions())  # type: ignore[arg-type]
    assert [c[:2] for c in faked["calls"]] == [("a", None), ("b", None), ("a", "c")]
    assert (best.spot, best.place_spot) == ("a", "c")


def test_no_carry_when_a_spot_holds_or_carries_are_off(faked: dict[str, Any]) -> None:
    faked["outcome"] = {("a", None): (70.0, 5.0), ("b", None): (1.0, 5.0), ("a", "c"): (0.5, 5.0)}
    best = solve.solve_step(None, None, None, KeyframeOptions())  # type: ignore[arg-type]
    assert [c[:2] for c in faked["calls"]] == [("a", None), ("b", None)] and best.spot == "b"
    faked["calls"].clear()
    faked["outcome"][("b", None)] = (40.0, 5.0)
    best = solve.solve_step(None, None, None, KeyframeOptions(carry_attempts=0))  # type: ignore[arg-type]
    assert [c[:2] for c in faked["calls"]] == [("a", None), ("b", None)] and best.spot == "b"  # the nearer miss


def test_a_place_past_the_wrist_range_is_tried_turned_the_other_way(faked: dict[str, Any]) -> None:
    faked["outcome"] = {("a", None): (1.0, 40.0)}
    faked["turned"] = {("a", None): (1.0, 12.0)}
    one_hand = KeyframeOptions(solve=SolveConfig(other_hand=False))
    best = solve.solve_step(None, None, None, one_hand)  # type: ignore[arg-type]
    assert faked["calls"] == [("a", None, False), ("a", None, True)]
    assert best.place_solution.terms["place_rotation_deg"] == 12.0
    yaw = math.degrees(math.atan2(best.T_world_object_target[1, 0], best.T_world_object_target[0, 0]))
    assert yaw == pytest.approx(-90.0)
    assert best.grasp_solution.seconds == 2.0  # the solve not kept still cost its time
    faked["calls"].clear()
    faked["turned"] = {("a", None): (1.0, 55.0)}  # worse turned: the first kept
    best = solve.solve_step(None, None, None, one_hand)  # type: ignore[arg-type]
    assert best.place_solution.terms["place_rotation_deg"] == 40.0 and len(faked["calls"]) == 2
    faked["calls"].clear()
    off = KeyframeOptions(solve=SolveConfig(other_turn=False, other_hand=False))
    solve.solve_step(None, None, None, off)  # type: ignore[arg-type]
    assert faked["calls"] == [("a", None, False)]


def test_a_place_still_past_the_range_is_tried_with_the_other_hand(faked: dict[str, Any]) -> None:
    faked["outcome"] = {("a", None): (1.0, 40.0)}
    faked["turned"] = {("a", None): (1.0, 35.0)}
    faked["left"] = {("a", None): (1.0, 20.0)}
    best = solve.solve_step(None, None, None, KeyframeOptions())  # type: ignore[arg-type]
    assert faked["calls"][-1] == ("a", None, True, "left")  # the other hand, at the better (turned) target
    assert best.hand == "left" and best.place_solution.terms["place_rotation_deg"] == 20.0
    assert best.grasp_solution.seconds == 3.0  # three solves paid for
    faked["calls"].clear()
    solve.solve_step(None, None, None, KeyframeOptions(hand="right"))  # type: ignore[arg-type]
    assert all(len(c) == 3 for c in faked["calls"])  # a hand the request fixed is kept
