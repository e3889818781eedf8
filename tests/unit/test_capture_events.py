"""Grasp and release events on synthetic trajectories and on the real Vicon box lift."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from favor.capture.events import EventConfig, detect_events, surface_distance
from favor.capture.objects import track_objects
from favor.capture.readers import read_capture
from favor.capture.types import CaptureEvent, MarkerCapture, TrackedObject

pytestmark = pytest.mark.unit

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "c3d"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real captures not found at {DATA} (../shared/data)")

RATE = 100.0
FRAMES = 300
BOX = {"type": "box", "size": [0.2, 0.2, 0.1]}


def _smooth(a: int, b: int) -> np.ndarray:
    s = np.clip((np.arange(FRAMES) - a) / (b - a), 0.0, 1.0)
    return s * s * (3 - 2 * s)


def _object(name: str, moves: list[tuple[int, int, np.ndarray]], start=(0.5, 0.0, 0.75), turn=None) -> TrackedObject:
    poses = np.tile(np.eye(4), (FRAMES, 1, 1))
    poses[:, :3, 3] = start
    for a, b, shift in moves:
        poses[:, :3, 3] += np.outer(_smooth(a, b), shift)
    if turn is not None:
        a, b, rotvec = turn
        poses[:, :3, :3] = Rotation.from_rotvec(np.outer(_smooth(a, b), rotvec)).as_matrix()
    return TrackedObject(name, BOX, poses, ("a", "b", "c"), 1.0)


def _hand(obj: TrackedObject, touch: int, leave: int | None, side: float = 1.0, seed: int = 0) -> np.ndarray:
    """``(T, 5, 3)`` hand points: far away, on the box's side from ``touch`` (carried with it), gone after ``leave``."""
    rng = np.random.default_rng(seed)
    local = np.array([0.0, side * 0.115, 0.05]) + rng.normal(scale=0.01, size=(5, 3))  # 1.5 cm off the side
    on_box = np.einsum("tij,kj->tki", obj.poses[:, :3, :3], local) + obj.poses[:, None, :3, 3]
    away = on_box + np.array([0.0, side * 0.6, 0.2])
    reach = np.clip((np.arange(FRAMES) - (touch - 30)) / 30.0, 0, 1)
    if leave is not None:
        reach = np.minimum(reach, np.clip(1 - (np.arange(FRAMES) - leave) / 30.0, 0, 1))
    pts = away + reach[:, None, None] * (on_box - away)
    return pts + rng.normal(scale=0.003, size=pts.shape)  # 3 mm noise


def _noisy(obj: TrackedObject, seed: int = 1) -> TrackedObject:
    poses = obj.poses.copy()
    poses[:, :3, 3] += np.random.default_rng(seed).normal(scale=0.001, size=(FRAMES, 3))
    return TrackedObject(obj.object_id, obj.shape, poses, obj.marker_labels, 1.0)


def _frames(events: list[CaptureEvent], kind: str) -> list[int]:
    return [e.frame for e in events if e.type == kind]


def test_surface_distance_of_the_primitives() -> None:
    pts = np.array([[0.0, 0.0, 0.05], [0.3, 0.0, 0.05], [0.0, 0.0, -0.1]])
    np.testing.assert_allclose(surface_distance(BOX, pts), [0.0, 0.2, 0.1])
    np.testing.assert_allclose(surface_distance({"type": "cylinder", "radius": 0.1, "height": 0.2}, pts), [0, 0.2, 0.1])
    np.testing.assert_allclose(surface_distance({"type": "sphere", "radius": 0.05}, pts), [0.0, 0.25, 0.1])


def test_pick_and_place_within_three_frames() -> None:
    obj = _object("cup", [(80, 180, np.array([0.2, 0.3, 0.25]))])
    events = detect_events({"right": _hand(obj, touch=70, leave=200)}, [_noisy(obj)], RATE)
    assert [(e.type, e.hand, e.object) for e in events] == [("grasp", "right", "cup"), ("release", "right", "cup")]
    assert abs(events[0].frame - 80) <= 3 and abs(events[1].frame - 180) <= 3


def test_a_turn_in_place_is_a_manipulation() -> None:
    obj = _object("cup", [], turn=(100, 160, np.array([0.0, 0.0, 1.5])))
    events = detect_events({"left": _hand(obj, touch=90, leave=190, side=-1.0)}, [_noisy(obj)], RATE)
    assert [e.type for e in events] == ["grasp", "release"] and all(e.hand == "left" for e in events)
    assert abs(events[0].frame - 100) <= 3 and abs(events[1].frame - 160) <= 3


def test_no_hand_no_motion_no_events() -> None:
    moved = _object("cup", [(80, 180, np.array([0.2, 0.3, 0.25]))])
    still = _object("cup", [])
    far = _hand(moved, touch=70, leave=200) + np.array([0.0, 1.0, 0.0])
    assert detect_events({"right": far}, [_noisy(moved)], RATE) == []  # moved by something else
    assert detect_events({"right": _hand(still, touch=70, leave=200)}, [_noisy(still)], RATE) == []  # touched only
    jitter = _object("cup", [(80, 90, np.array([0.0, 0.0, 0.01]))])  # a 1 cm nudge
    assert detect_events({"right": _hand(jitter, touch=70, leave=200)}, [jitter], RATE) == []


def test_held_still_in_the_air_is_one_hold_and_a_kept_hand_no_release() -> None:
    obj = _object("cup", [(60, 110, np.array([0.0, 0.0, 0.3])), (170, 220, np.array([0.3, 0.0, -0.3]))])
    events = detect_events({"right": _hand(obj, touch=50, leave=240)}, [_noisy(obj)], RATE)
    assert [e.type for e in events] == ["grasp", "release"]
    assert abs(events[0].frame - 60) <= 3 and abs(events[1].frame - 220) <= 3
    kept = detect_events({"right": _hand(obj, touch=50, leave=None)}, [_noisy(obj)], RATE)
    assert [e.type for e in kept] == ["grasp"]


def test_two_objects_two_hands() -> None:
    cup = _object("cup", [(60, 120, np.array([0.0, 0.2, 0.2]))])
    pan = _object("pan", [(150, 230, np.array([0.0, -0.2, 0.2]))], start=(0.5, -0.6, 0.75))
    hands = {"right": _hand(cup, touch=50, leave=140), "left": _hand(pan, touch=140, leave=250, side=-1.0, seed=3)}
    events = detect_events(hands, [_noisy(cup), _noisy(pan, seed=2)], RATE)
    got = [(e.type, e.object, e.hand) for e in events]
    assert got == [("grasp", "cup", "right"), ("release", "cup", "right"), ("grasp", "pan", "left"),
                   ("release", "pan", "left")]  # fmt: skip
    assert np.abs(np.array([e.frame for e in events]) - [60, 120, 150, 230]).max() <= 3


def test_thresholds_are_the_config() -> None:
    obj = _object("cup", [(80, 180, np.array([0.2, 0.3, 0.25]))])
    hand = _hand(obj, touch=70, leave=200) + np.array([0.0, 0.06, 0.0])  # the closest point 6.3 cm off
    assert detect_events({"right": hand}, [obj], RATE) == []
    assert (
        len(detect_events({"right": hand}, [obj], RATE, EventConfig(contact_distance_m=0.07, release_distance_m=0.09)))
        == 2
    )


@needs_data
def test_the_real_vicon_lift_has_one_grasp_and_one_release() -> None:
    cap = read_capture(DATA / "ezc3d-Vicon.c3d")
    assert isinstance(cap, MarkerCapture)
    [box] = track_objects(cap, {"boite": "box"})
    hand = [cap.labels.index(n) for n in ("INDEX", "MEDH", "LATH", "LASTC", "WRIST", "STYLr", "STYLu")]
    events = detect_events({"right": cap.positions[:, hand]}, [box], cap.rate_hz)
    assert [(e.type, e.hand, e.object) for e in events] == [("grasp", "right", "boite"), ("release", "right", "boite")]
    grasp, release = events[0].frame, events[1].frame
    assert 140 <= grasp <= 175 and 360 <= release <= 400  # the box leaves the table at ~1.6 s, settles at ~3.8 s
    assert box.poses[release, 2, 3] - box.poses[grasp, 2, 3] > 0.15
