"""Standing spot and grasp choice: where the avatar stands, which grasp it takes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from favor.errors import FavorError
from favor.geometry.primitives import world_aabb
from favor.keyframes.grasp_choice import classify, plan_grasp
from favor.keyframes.standing import StandingSpot, choose_standing_spot
from favor.schemas.scene import Scene, SceneObject

pytestmark = pytest.mark.unit

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _scene(name: str) -> Scene:
    return Scene.model_validate(json.loads((EXAMPLES / name).read_text()))


def _centre(obj: SceneObject) -> np.ndarray:
    box = world_aabb(obj)
    return (box[0] + box[1]) / 2


def test_human_spot_steps_up_to_the_table_when_too_far() -> None:
    scene = _scene("kitchen_counter.json")
    spot, side = choose_standing_spot(scene, [_centre(scene.object("wine_bottle"))], "auto")
    assert spot.yaw == pytest.approx(scene.human.yaw)
    assert spot.x == pytest.approx(0.0, abs=1e-3)
    # the counter's front edge is at y = -0.35: the avatar walks up to it but not into it
    assert -0.65 < spot.y < -0.45
    assert side == "left"  # the bottle stands at x = -0.35, left of the avatar


def test_auto_spot_faces_the_table_from_the_nearest_side() -> None:
    scene = _scene("kitchen_counter.json").model_copy(update={"human": None})
    mug = scene.object("mug")  # at y = -0.12, near the front (-y) edge
    spot, _ = choose_standing_spot(scene, [_centre(mug)], "right")
    assert spot.chosen
    assert spot.y < -0.35 and abs(spot.yaw - math.pi / 2) < 1e-6  # in front, facing +y


def test_far_object_is_unreachable() -> None:
    scene = _scene("kitchen_counter.json")
    with pytest.raises(FavorError) as err:
        choose_standing_spot(scene, [np.array([0.0, 3.0, 1.0])], "right")
    assert err.value.type == "unreachable"
    assert err.value.problem()["status"] == 422


def test_explicit_hand_is_respected() -> None:
    scene = _scene("kitchen_counter.json")
    _, side = choose_standing_spot(scene, [_centre(scene.object("wine_bottle"))], "right")
    assert side == "right"


@pytest.mark.parametrize(
    ("extents", "kind"),
    [((0.075, 0.075, 0.30), "side"), ((0.26, 0.26, 0.022), "top"), ((0.075, 0.15, 0.01), "pinch"),
     ((0.16, 0.16, 0.07), "top"), ((0.066, 0.066, 0.122), "side"), ((0.04, 0.16, 0.015), "pinch")],
)  # fmt: skip
def test_grasp_type_follows_geometry(extents: tuple[float, float, float], kind: str) -> None:
    assert classify(np.asarray(extents)) == kind


def test_side_grasp_palm_faces_the_bottle_at_mid_height() -> None:
    scene = _scene("kitchen_counter.json")
    bottle = scene.object("wine_bottle")
    spot = StandingSpot(-0.35, -0.55, math.pi / 2, False)
    plan = plan_grasp(bottle, spot.shoulder("right"), "right")
    assert plan.type == "side"
    to_axis = np.array([bottle.position[0], bottle.position[1]]) - plan.palm_position[:2]
    assert np.dot(to_axis, plan.palm_normal[:2]) > 0  # the palm faces the bottle
    assert 0.9 < plan.palm_position[2] < 0.9 + 0.3
    assert abs(plan.hand_axis[2]) < 1e-9 and abs(np.dot(plan.palm_normal, plan.hand_axis)) < 1e-9


def test_top_grasp_is_palm_down_above_the_object() -> None:
    scene = _scene("kitchen_counter.json")
    plate = scene.object("plate")
    spot = StandingSpot(0.05, -0.55, math.pi / 2, False)
    plan = plan_grasp(plate, spot.shoulder("right"), "right")
    assert plan.type == "top"
    np.testing.assert_allclose(plan.palm_normal, [0, 0, -1])
    assert plan.palm_position[2] > world_aabb(plate)[1, 2]


def _step_points(scene: Scene, oid: str, target: list[float]) -> list[np.ndarray]:
    obj = scene.object(oid)
    moved = obj.model_copy(update={"position": target})
    return [_centre(obj), _centre(moved)]


def test_far_side_object_is_reached_from_a_spot_that_reaches_both_points() -> None:
    """breakfast_table: the green mug at the far right corner, placed next to the bowl.

    The old model (a 0.9 m sphere at the shoulder, the human spot or straight ahead) called this
    unreachable; the spot found must reach both points and stand clear of every static object.
    """
    from favor.keyframes.standing import ReachModel, _blocked, _support_top

    scene = _scene("breakfast_table.json")
    points = _step_points(scene, "mug_green", [0.135, -0.064, 0.75])
    spot, side = choose_standing_spot(scene, points, "auto")
    assert not _blocked(scene, spot)
    model = ReachModel()
    assert all(math.isfinite(model.lean_needed(spot, p, side, _support_top(scene, p))) for p in points)


def test_low_coffee_table_is_reached_with_a_deeper_bend() -> None:
    from favor.keyframes.standing import ReachModel, _support_top

    scene = _scene("coffee_table.json")
    points = _step_points(scene, "can", [0.25, 0.12, 0.51])
    spot, side = choose_standing_spot(scene, points, "auto")
    model = ReachModel()
    leans = [model.lean_needed(spot, p, side, _support_top(scene, p)) for p in points]
    assert max(leans) > math.radians(30)  # the can is 0.9 m below the shoulder: a bow, not a standing reach
    assert max(leans) <= model.max_lean(0.45)
    assert model.max_lean(0.45) > model.max_lean(0.9)


def test_a_static_obstacle_in_front_moves_the_spot_elsewhere() -> None:
    from favor.keyframes.standing import _blocked

    scene = _scene("kitchen_counter.json").model_copy(update={"human": None})
    mug = scene.object("mug")
    free, _ = choose_standing_spot(scene, [_centre(mug)], "right")
    crate = SceneObject.model_validate({
        "id": "crate", "category": "crate", "static": True, "shape": {"type": "box", "size": [0.5, 0.4, 0.6]},
        "position": [free.x, free.y, 0.0],
    })  # fmt: skip
    blocked = scene.model_copy(update={"objects": [*scene.objects, crate]})
    spot, _ = choose_standing_spot(blocked, [_centre(mug)], "right")
    assert _blocked(blocked, free) and not _blocked(blocked, spot)
    assert math.hypot(spot.x - free.x, spot.y - free.y) > 0.2


def test_both_ends_of_a_long_table_are_unreachable_from_one_spot() -> None:
    scene = Scene.model_validate({
        "schema": "favor.scene/v1", "name": "long",
        "objects": [
            {"id": "table", "category": "table", "static": True, "shape": {"type": "box", "size": [4.0, 0.7, 0.75]},
             "position": [0.0, 0.0, 0.0]},
            {"id": "cup", "category": "cup", "shape": {"type": "cylinder", "radius": 0.04, "height": 0.1},
             "position": [-1.8, 0.0, 0.75]},
        ],
    })  # fmt: skip
    with pytest.raises(FavorError) as err:
        choose_standing_spot(scene, _step_points(scene, "cup", [1.8, 0.0, 0.75]), "auto")
    assert err.value.type == "unreachable"


def test_a_later_step_stays_where_the_previous_one_stood() -> None:
    scene = _scene("breakfast_table.json")
    first, _ = choose_standing_spot(scene, _step_points(scene, "mug_green", [0.135, -0.064, 0.75]), "auto")
    again, _ = choose_standing_spot(scene, _step_points(scene, "bowl", [0.05, -0.1, 0.75]), "auto", start=first)
    # at most the last couple of centimetres up to the table edge, no walk around the table
    assert math.hypot(again.x - first.x, again.y - first.y) < 0.05 and again.yaw == pytest.approx(first.yaw)


def test_alternative_spots_are_ranked_after_the_chosen_one_and_apart() -> None:
    from favor.keyframes.standing import SpotSearch, ranked_standing_spots

    scene = _scene("office_desk.json")
    points = _step_points(scene, "phone", [0.3275, 0.22, 0.74])
    ranked = ranked_standing_spots(scene, points, "auto")
    assert ranked[0] == choose_standing_spot(scene, points, "auto")
    assert len(ranked) >= 2
    for k, (spot, _) in enumerate(ranked):
        for other, _ in ranked[:k]:
            assert math.hypot(spot.x - other.x, spot.y - other.y) >= SpotSearch().alternative_m


def test_a_turned_target_turns_the_grasp_approach_back_by_half() -> None:
    """The object turned 80 degrees about the vertical: a top grasp approaching along the reach would
    arrive 80 degrees off it at the place; the approach takes back half (and none without a turn)."""
    from favor.geometry.transforms import T_from_pose
    from favor.keyframes.grasp_choice import place_twist

    box = SceneObject.model_validate({
        "id": "box", "category": "box", "shape": {"type": "box", "size": [0.12, 0.12, 0.06]},
        "position": [0.5, 0.0, 0.8],
    })  # fmt: skip
    shoulder = np.array([0.0, -0.16, 1.38])
    turn = math.radians(80.0)
    T_carry = T_from_pose([0.0, 0.2, 0.0], [math.cos(turn / 2), 0.0, 0.0, math.sin(turn / 2)])
    assert place_twist(_centre(box), shoulder, T_carry) == pytest.approx(-turn / 2)
    assert place_twist(_centre(box), shoulder, T_from_pose([0.0, 0.2, 0.0], [1.0, 0.0, 0.0, 0.0])) == pytest.approx(0)
    straight = plan_grasp(box, shoulder, "right")
    turned = plan_grasp(box, shoulder, "right", T_carry=T_carry)
    angle = math.atan2(np.cross(straight.hand_axis, turned.hand_axis)[2], straight.hand_axis @ turned.hand_axis)
    assert angle == pytest.approx(-turn / 2, abs=1e-6)


def test_a_regrasp_approach_takes_the_whole_turn_up_to_its_cap() -> None:
    """``fraction`` 1 puts the whole carry turn on the grasp approach (at most ``max_regrasp_deg``), 0.5 half
    of it (at most ``max_split_deg``), 0 none."""
    from favor.geometry.transforms import T_from_pose
    from favor.keyframes.config import GraspConfig
    from favor.keyframes.grasp_choice import place_twist

    box = SceneObject.model_validate({
        "id": "box", "category": "box", "shape": {"type": "box", "size": [0.12, 0.12, 0.06]},
        "position": [0.5, 0.0, 0.8],
    })  # fmt: skip
    shoulder = np.array([0.0, -0.16, 1.38])

    def carry(deg: float) -> np.ndarray:
        t = math.radians(deg)
        return T_from_pose([0.0, 0.2, 0.0], [math.cos(t / 2), 0.0, 0.0, math.sin(t / 2)])

    c = _centre(box)
    assert place_twist(c, shoulder, carry(80.0), 1.0) == pytest.approx(math.radians(-80.0))
    assert place_twist(c, shoulder, carry(80.0), 0.0) == pytest.approx(0.0)
    assert place_twist(c, shoulder, carry(150.0), 1.0) == pytest.approx(-math.radians(GraspConfig().max_regrasp_deg))
    assert place_twist(c, shoulder, carry(150.0), 0.5) == pytest.approx(-math.radians(GraspConfig().max_split_deg))
    whole = plan_grasp(box, shoulder, "right", T_carry=carry(80.0), twist_fraction=1.0)
    straight = plan_grasp(box, shoulder, "right")
    angle = math.atan2(np.cross(straight.hand_axis, whole.hand_axis)[2], straight.hand_axis @ whole.hand_axis)
    assert angle == pytest.approx(math.radians(-80.0), abs=1e-6)


def test_place_fit_orders_clear_then_on_target_then_the_rotation_misfit() -> None:
    from favor.keyframes.optimize import Solution
    from favor.keyframes.solve import _place_fit, _turns

    def sol(collision: float, position: float, rotation: float) -> Solution:
        terms = {"place_collision_mm": collision, "place_position_mm": position, "place_rotation_deg": rotation}
        return Solution(None, 0, 0.0, 0.0, terms)  # type: ignore[arg-type]

    from favor.keyframes.config import KeyframeOptions

    options = KeyframeOptions()
    ranked = sorted(
        [sol(0, 0.1, 40), sol(3, 0.1, 1), sol(0, 5, 2), sol(0, 0.2, 12), sol(0, 9, 0)],
        key=lambda s: _place_fit(s, options),
    )
    assert [s.terms["place_rotation_deg"] for s in ranked] == [12, 40, 2, 0, 1]  # both missing: the nearer first
    from favor.geometry.transforms import T_from_pose

    assert _turns(T_from_pose([0.1, 0, 0], [math.cos(0.4), 0.0, 0.0, math.sin(0.4)]))
    assert not _turns(T_from_pose([0.1, 0, 0], [1.0, 0.0, 0.0, 0.0]))


def test_wrist_misfit_reads_the_turn_after_the_shape_symmetry() -> None:
    from favor.keyframes.wrist_misfit import distribution, yaw_turn_deg

    book = {"type": "box", "size": [0.15, 0.22, 0.03]}
    can = {"type": "cylinder", "radius": 0.03, "height": 0.1}
    q90 = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]
    q180 = [0.0, 0.0, 0.0, 1.0]
    start = ([0.0, 0.0, 0.75], [1.0, 0.0, 0.0, 0.0])

    obj = SceneObject.model_validate({"id": "b", "category": "book", "shape": book, "position": [0, 0, 0.75]})
    cyl = SceneObject.model_validate({"id": "c", "category": "can", "shape": can, "position": [0, 0, 0.75]})
    assert yaw_turn_deg(obj.shape, start, ([0.2, 0.0, 0.75], q90)) == pytest.approx(90.0, abs=1e-6)
    assert yaw_turn_deg(obj.shape, start, ([0.2, 0.0, 0.75], q180)) == pytest.approx(0.0, abs=1e-6)  # a box's half turn
    assert yaw_turn_deg(cyl.shape, start, ([0.2, 0.0, 0.75], q90)) == pytest.approx(0.0, abs=1e-6)
    assert distribution([1.0, 2.0, 3.0, 10.0]) == {"p50": 2.5, "p90": 7.9, "max": 10.0, "n": 4}
    assert distribution([])["n"] == 0


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_place_past_the_wrist_range_is_regrasped_and_never_worse() -> None:
    """of-07: the red book turned a quarter to the right of the cup.  With the grasp split (half the turn at
    each keyframe) the place wrist still leaves its range; the regrasp takes the whole turn at the
    grasp and keeps whichever place fits better, so it is never worse than the plain choice."""
    from favor.body import get_body_model
    from favor.grounding import GroundingOptions, ground_detailed
    from favor.keyframes.config import KeyframeOptions
    from favor.keyframes.solve import solve_step
    from favor.keyframes.wrist_misfit import measure_step

    scene = _scene("office_desk.json")
    step = ground_detailed(
        scene, "put the hardcover to the right of the cup", GroundingOptions(base_dir=EXAMPLES, visual="off")
    ).grounding.steps[0]
    from favor.keyframes.config import SolveConfig

    model = get_body_model()
    one_way = SolveConfig(other_turn=False, other_hand=False)  # the regrasp alone, the target turned as given
    plain = measure_step(model, solve_step(model, scene, step, KeyframeOptions(regrasp=False, solve=one_way)), 90.0)
    regrasped_step = solve_step(model, scene, step, KeyframeOptions(solve=one_way))
    regrasped = measure_step(model, regrasped_step, 90.0)
    assert plain.regrasps == 0 and plain.follow_deg > KeyframeOptions().regrasp_deg
    assert regrasped.regrasps >= 1
    assert regrasped.follow_deg <= plain.follow_deg + 1e-6
    assert regrasped_step.metrics.contact
    # the default also turns the book the other way (it rests the same half turned): its wrist stays in range
    turned_step = solve_step(model, scene, step, KeyframeOptions())
    turned = measure_step(model, turned_step, 90.0)
    assert turned.follow_deg <= min(regrasped.follow_deg, KeyframeOptions().regrasp_deg) + 1e-6
    assert turned_step.metrics.contact


def test_leans_needed_is_the_first_bend_whose_shoulder_reaches_each_point() -> None:
    """The batched reach test against its definition: the first of the bends from upright to the support's
    limit at which the bent shoulder (``ReachModel.shoulders``) is within the arm of the point."""
    from favor.keyframes.standing import ReachModel

    model = ReachModel()
    rng = np.random.default_rng(7)
    spots = [StandingSpot(float(x), float(y), float(a), False) for x, y, a in rng.uniform(-1, 1, (40, 3)) * [1, 1, 3]]
    points = [np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), z]) for z in (0.45, 0.8, 1.1)]
    tops = [0.4, 0.75, 1.0]
    for side in ("right", "left"):
        got = model.leans_needed(spots, points, side, tops)
        assert got.shape == (40, 3) and np.isfinite(got).any() and np.isinf(got).any()
        for i, spot in enumerate(spots):
            for j, (p, top) in enumerate(zip(points, tops, strict=True)):
                leans = np.linspace(0.0, model.max_lean(top), 31)
                near = np.linalg.norm(model.shoulders(spot, side, leans) - p, axis=1) <= model.arm_m
                want = leans[np.flatnonzero(near)[0]] if near.any() else math.inf
                assert got[i, j] == want and model.lean_needed(spot, p, side, top) == want
    assert model.leans_needed([], points, "right", tops).shape == (0, 3)
