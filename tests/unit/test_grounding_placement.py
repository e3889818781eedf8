"""Target poses: every relation holds, nothing collides, it stays put, the avatar can reach it."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

from favor.errors import FavorError
from favor.grounding.engine import GroundingOptions, ground_detailed
from favor.grounding.physics import MujocoCheck, verify_step
from favor.grounding.solids import World
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def load(name: str) -> dict:
    return json.loads((EXAMPLES / f"{name}.json").read_text())


def scene(name: str, edit=None) -> Scene:
    d = load(name)
    if edit:
        edit(d)
    return Scene.model_validate(d)


CASES = [
    ("kitchen_counter", "put the wine bottle on top of the rack"),
    ("kitchen_counter", "put the apple next to the mug"),
    ("kitchen_counter", "put the mug to the left of the plate"),
    ("kitchen_counter", "put the apple to the right of the rack"),
    ("kitchen_counter", "put the mug in front of the plate"),
    ("kitchen_counter", "put the apple behind the mug"),
    ("kitchen_counter", "put the mug on the left side of the counter"),
    ("kitchen_counter", "put the mug in the back right corner"),
    ("kitchen_counter", "put the apple at the front edge"),
    ("kitchen_counter", "put the mug and the apple on the plate"),
    ("breakfast_table", "put the orange in the bowl"),
    ("lab_bench", "put the beaker in the tray and the flask next to it"),
    ("office_desk", "put the red book on the blue book and then the cup on the red book"),
    ("shelf", "put the candle on the shelf"),
    ("coffee_table", "put the magazine on top of the bowl"),
]


@pytest.mark.parametrize("name, instruction", CASES)
def test_steps_satisfy_their_relation_with_clearance_and_upright(name: str, instruction: str) -> None:
    sc = scene(name)
    r = ground_detailed(sc, instruction, GroundingOptions(physics=True))
    moved = set()
    for k, step in enumerate(r.grounding.steps):
        if step.object not in moved:  # start pose = the exact scene pose
            obj = sc.object(step.object)
            assert step.start_pose.position == obj.position and step.start_pose.rotation == obj.rotation
        moved.add(step.object)
        q = np.asarray(step.target_pose.rotation)
        assert abs(q[1]) < 1e-9 and abs(q[2]) < 1e-9, "upright: rotation about z only"
        assert r.details[k].physics is not None and r.details[k].physics.stable
    w = r.world
    last = r.grounding.steps[-1]
    assert verify_step(w, last.object, last.relation, last.reference, last.region) == []
    me = w[last.object]
    support = w.support_of(last.object)
    for other in w:
        if other.id in (last.object, support.id if support else None):
            continue
        if min(other.z_max, me.z_max) - max(other.z_min, me.z_min) > 1e-3:
            assert other.footprint.distance(me.footprint) >= 0.005 - 1e-6, other.id


def test_multi_step_sees_previous_results() -> None:
    r = ground_detailed(scene("kitchen_counter"), "put the mug and the apple on the plate")
    mug, apple = (np.asarray(s.target_pose.position) for s in r.grounding.steps)
    assert np.linalg.norm(mug[:2] - apple[:2]) >= 0.045 + 0.04 + 0.005 - 1e-6
    assert mug[2] == pytest.approx(0.92) and apple[2] == pytest.approx(0.92)


def test_on_prefers_the_centre_of_the_top() -> None:
    r = ground_detailed(scene("kitchen_counter"), "put the wine bottle on the rack")
    assert r.grounding.steps[0].target_pose.position == pytest.approx([0.35, 0.12, 1.02], abs=0.011)


def test_regions_are_in_the_avatars_frame() -> None:
    def turn(d: dict) -> None:  # the avatar on the far side, facing -y: its left is +x
        d["human"] = {"position": [0.0, 0.75], "yaw": -math.pi / 2}

    left = ground_detailed(scene("kitchen_counter", turn), "put the mug on the left side of the counter")
    assert left.grounding.steps[0].target_pose.position[0] > 0.23
    right = ground_detailed(scene("kitchen_counter"), "put the mug on the right side of the counter")
    assert right.grounding.steps[0].target_pose.position[0] > 0.23
    front = ground_detailed(scene("kitchen_counter"), "put the apple at the front edge of the counter")
    assert front.grounding.steps[0].target_pose.position[1] < -0.2


def test_without_human_the_avatar_stands_in_front_of_the_largest_table() -> None:
    def drop(d: dict) -> None:
        del d["human"]

    w = World(scene("kitchen_counter", drop))
    assert w.avatar.position == pytest.approx([0.0, -0.85])
    assert w.avatar.yaw == pytest.approx(math.pi / 2)
    r = ground_detailed(scene("kitchen_counter", drop), "put the apple to the left of the plate")
    assert r.grounding.steps[0].target_pose.position[0] < 0.05 - 0.12


@pytest.mark.parametrize(
    "name, instruction, problem",
    [
        ("kitchen_counter", "put the apple in the mug", "placement-infeasible"),
        ("kitchen_counter", "put the plate on the apple", "placement-infeasible"),
        ("shelf", "put the book in the jar", "placement-infeasible"),
        ("kitchen_counter", "put the rack next to the mug", "static-object"),
        ("office_desk", "put the monitor on the desk", "static-object"),
    ],
)
def test_impossible_placements(name: str, instruction: str, problem: str) -> None:
    with pytest.raises(FavorError) as e:
        ground_detailed(scene(name), instruction)
    assert e.value.type == problem
    assert e.value.detail


def test_something_resting_on_the_object_blocks_moving_it() -> None:
    def stack(d: dict) -> None:
        phone = next(o for o in d["objects"] if o["id"] == "phone")
        phone["position"] = [-0.4, 0.0, 0.77]  # on the red book

    with pytest.raises(FavorError, match="rests on") as e:
        ground_detailed(scene("office_desk", stack), "put the red book next to the cup")
    assert e.value.type == "placement-infeasible"


def _deep_counter(apple_xy: list[float], size: tuple[float, float] = (1.4, 1.6)):  # type: ignore[no-untyped-def]
    def edit(d: dict) -> None:
        d["objects"][0]["shape"]["size"] = [size[0], size[1], 0.9]  # front edge at y = -0.35
        d["objects"][0]["position"] = [0.0, size[1] / 2 - 0.35, 0.0]
        apple = next(o for o in d["objects"] if o["id"] == "apple")
        apple["position"] = [*apple_xy, 0.9]

    return scene("kitchen_counter", edit)


def test_objects_out_of_reach_from_every_side_are_unreachable() -> None:
    # the middle of a 2.2 x 2.2 m counter: 1.1 m from every side, 1.3 m from the closest standing spot;
    # the keyframes' ReachModel reaches ~0.95 m at counter height (bending 60 degrees)
    with pytest.raises(FavorError) as e:
        ground_detailed(_deep_counter([0.0, 0.75], (2.2, 2.2)), "put the apple on the plate")
    assert e.value.type == "unreachable"


def test_an_object_at_the_far_side_is_reached_by_walking_round() -> None:
    """The far side of a deep counter is out of reach from the front, within reach from behind it."""
    result = ground_detailed(_deep_counter([0.0, 1.1]), "put the apple next to the mug")
    assert result.grounding.steps[0].object == "apple"


@pytest.mark.skipif(not MujocoCheck.is_available(), reason="mujoco not installed")
def test_drop_test_tells_stable_from_falling() -> None:
    w = World(scene("kitchen_counter"))
    check = MujocoCheck()
    ok = check.check(w, "mug", [-0.05, -0.12, 0.9], [1.0, 0.0, 0.0, 0.0])
    assert ok.stable and ok.displacement_m < 0.005 and ok.tilt_deg < 5
    edge = check.check(w, "wine_bottle", [0.0, -0.36, 0.9], [1.0, 0.0, 0.0, 0.0])  # centre 1 cm past the edge
    assert not edge.stable


def test_physics_can_be_switched_off_and_results_do_not_change() -> None:
    on = ground_detailed(scene("kitchen_counter"), "put the apple next to the mug", GroundingOptions(physics=True))
    off = ground_detailed(scene("kitchen_counter"), "put the apple next to the mug", GroundingOptions(physics=False))
    assert off.details[0].physics is None
    assert on.grounding.steps[0].target_pose == off.grounding.steps[0].target_pose


def test_left_hand_reach_changes_nothing_for_central_targets() -> None:
    r = ground_detailed(scene("kitchen_counter"), "put the mug on the plate", GroundingOptions(hand="left"))
    assert r.grounding.steps[0].reference == "plate"


def test_scene_is_not_mutated() -> None:
    sc = scene("kitchen_counter")
    before = copy.deepcopy(sc.dump())
    ground_detailed(sc, "put the mug on the plate and the apple next to it")
    assert sc.dump() == before


def test_rotation_matrix_matches_the_geometry_library() -> None:
    from favor.geometry.transforms import quat_wxyz_to_rotmat
    from favor.grounding.solids import _rotmat

    rng = np.random.default_rng(0)
    for q in rng.normal(size=(20, 4)):
        q = q / np.linalg.norm(q)
        assert np.allclose(_rotmat(list(q)), np.asarray(quat_wxyz_to_rotmat(q)), atol=1e-12)


@pytest.mark.parametrize(
    "name, instruction",
    [("shelf", "put the candle in front of the lamp"), ("kitchen_counter", "put the mug in front of the plate")],
)
def test_a_side_placement_leaves_room_for_the_releasing_hand(name: str, instruction: str) -> None:
    """Gaps of 1.5 and 2.5 cm fit too, but the fingers round the object would end inside the reference."""
    from favor.grounding.placement import HAND_ROOM_M

    r = ground_detailed(scene(name), instruction, GroundingOptions(physics=False))
    step = r.grounding.steps[0]
    gap = r.world[step.object].footprint.distance(r.world[step.reference].footprint)
    assert HAND_ROOM_M <= gap <= 0.30
