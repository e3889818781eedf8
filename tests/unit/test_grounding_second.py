"""Grounding II (issue 14): objects picked out by place, multi-word attributes, best match, parts,
"between", coreference and stacking, pushing verbs, and the one reach model."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from favor.errors import FavorError
from favor.grounding.engine import GroundingOptions, ground_detailed
from favor.grounding.llm_mock import MockLLM
from favor.grounding.llm_rules import parse_instruction, to_program
from favor.grounding.parts import resolve_part
from favor.grounding.physics import verify_step
from favor.grounding.placement import PlacementSolver
from favor.grounding.program import Place, parse_program, run_program
from favor.grounding.solids import World
from favor.schemas.motion import GroundingStep
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
OFF = GroundingOptions(base_dir=EXAMPLES, visual="off", physics=False)


def scene(name: str, edit=None) -> Scene:  # type: ignore[no-untyped-def]
    d = json.loads((EXAMPLES / f"{name}.json").read_text())
    if edit:
        edit(d)
    return Scene.model_validate(d)


def steps(name: str, text: str, options: GroundingOptions = OFF) -> list[tuple]:
    r = ground_detailed(scene(name), text, options)
    return [(s.object, s.relation, s.reference, s.references, s.part) for s in r.grounding.steps]


def program(text: str) -> str:
    return to_program(parse_instruction(text))


# --- parser ---------------------------------------------------------------------------------


def test_a_coordination_of_colours_is_one_object() -> None:
    assert 'locate("yellow and white mug")' in program("put the yellow and white mug on the plate")
    assert program("put the yellow and white mug on the plate").count("place(") == 1
    two = program("put both the white mug and the yellow and white mug in the tray")
    assert two.count("place(") == 2 and 'locate("yellow and white mug")' in two
    assert program("put the orange and the apple in the bowl").count("place(") == 2  # the orange is a fruit
    assert 'locate("red mug")' in program("put the red and the blue mug on the tray")


def test_between_parses_as_a_relation_and_as_a_place() -> None:
    assert program("put the mug between the plate and the bowl").endswith("place(mug, between(plate, bowl))")
    text = program("put the bowl between the plate and the ramekin on the stove")
    assert 'locate("bowl between the plate and the ramekin")' in text and text.endswith("on(stove))")
    with pytest.raises(FavorError) as e:
        program("put the mug between the plate")
    assert e.value.type == "invalid-instruction"


def test_part_phrases_become_a_part_argument() -> None:
    assert program("put the fork in the back compartment of the caddy").endswith(
        'place(fork, inside(caddy, "back compartment"))'
    )
    assert program("put the spoon in the caddy's left compartment").endswith(
        'place(spoon, inside(caddy, "left compartment"))'
    )
    assert program("put the book on the top shelf").endswith('place(book, on(shelf, "top shelf"))')
    assert program("put the cup in the second drawer").endswith('inside(drawer, "second drawer"))')
    assert program("place the jar on the wall shelf").endswith("place(jar, on(shelf))")  # a compound noun


def test_pick_up_clause_keeps_its_locative() -> None:
    text = program("pick up the black bowl on the cookie box and place it on the plate")
    assert 'locate("black bowl on the cookie box")' in text and text.count("place(") == 1
    text = program("pick up the black bowl at the back, then place it on the plate")
    assert 'locate("black bowl at the back")' in text and text.count("place(") == 1


def test_stacking_then_them_moves_the_base() -> None:
    text = program("stack the left bowl on the right bowl and place them in the tray")
    assert text.splitlines()[-1] == "place(bowl_2, inside(tray))"
    assert "place(bowl, on(bowl_2))" in text
    text = program("stack the black bowl at the front on the black bowl in the middle and place them on the plate")
    assert text.count("place(") == 2 and text.splitlines()[-1] == "place(bowl_2, on(plate))"


def test_push_verbs_and_to_the_front_of() -> None:
    assert program("push the plate to the front of the stove").endswith("place(plate, in_front_of(stove))")
    assert program("nudge the mug next to the plate").endswith("place(mug, next_to(plate))")
    assert program("drag the book to the left of the lamp").endswith("place(book, left_of(lamp))")


# --- program --------------------------------------------------------------------------------


def test_program_grammar_of_between_and_parts() -> None:
    p = parse_program('a = locate("mug"); b = locate("plate"); c = locate("bowl"); place(a, between(b, c))')
    assert p.steps == [Place("a", "between", "b", second="c")]
    p = parse_program('a = locate("fork"); c = locate("caddy"); place(a, inside(c, "back compartment"))')
    assert p.steps == [Place("a", "in", "c", part="back compartment")]
    for bad in (
        'a = locate("mug"); b = locate("plate"); place(a, between(b))',
        'a = locate("mug"); b = locate("plate"); place(a, between(b, b))',
        'a = locate("mug"); b = locate("plate"); place(a, between(a, b))',
        'a = locate("mug"); b = locate("plate"); place(a, next_to(b, "top shelf"))',
        'a = locate("mug"); b = locate("plate"); place(a, on(b, c))',
    ):
        with pytest.raises(FavorError) as e:
            parse_program(bad)
        assert e.value.type == "invalid-instruction"


class _Recorder:
    """A scripted executor: ids by variable name, places recorded, undo supported."""

    def __init__(self) -> None:
        self.log: list[tuple] = []

    def locate(self, var: str, phrase: str, all_matches: bool, exclude: list[str]) -> list[str]:
        return [phrase]

    def place(self, obj: str, relation: str, reference, region, **extra) -> None:  # type: ignore[no-untyped-def]
        self.log.append(("place", obj, relation, reference, tuple(sorted(extra.items()))))

    def unplace(self, obj: str) -> None:
        self.log.append(("unplace", obj))


def test_moving_a_base_takes_its_rider_off_and_puts_it_back() -> None:
    p = parse_program('a = locate("top"); b = locate("base"); t = locate("tray")\nplace(a, on(b))\nplace(b, inside(t))')
    rec = _Recorder()
    run_program(p, rec)
    assert rec.log == [
        ("place", "top", "on", "base", ()),
        ("unplace", "top"),
        ("place", "base", "in", "tray", ()),
        ("place", "top", "on", "base", ()),
    ]


# --- matcher --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, obj",
    [
        ("put the black bowl at the back on the plate", "bowl_back"),
        ("put the middle black bowl on the plate", "bowl_middle"),
        ("put the bowl from the table center on the stove", "bowl_middle"),
        ("put the bowl at the front on the stove", "bowl_front"),
        ("put the bowl on the cookie box in the tray", "bowl_on_box"),
        ("pick up the bowl between the plate and the ramekin and put it in the tray", "bowl_middle"),
        ("put the one nearest to me in the tray", "bowl_front"),
        ("put the white mug on the plate", "mug_white"),
        ("put the yellow and white mug on the plate", "mug_yellow_white"),
    ],
)
def test_objects_picked_out_by_place_and_attributes(text: str, obj: str) -> None:
    assert steps("kitchen_bowls", text)[0][0] == obj


def test_a_real_tie_is_ambiguous_and_lists_the_candidates() -> None:
    with pytest.raises(FavorError) as e:
        steps("kitchen_bowls", "put the black bowl on the plate")
    assert e.value.type == "ambiguous-reference"
    assert set(e.value.extra["candidates"]) == {"bowl_back", "bowl_middle", "bowl_front", "bowl_on_box"}


def test_best_match_penalises_only_colours_the_phrase_leaves_out() -> None:
    def both_white(d: dict) -> None:
        for o in d["objects"]:
            if o["id"] == "mug_yellow_white":
                o["id"] = "mug_2"
                o["description"] = "white mug"
                o["color"] = [0.95, 0.95, 0.95]

    with pytest.raises(FavorError) as e:  # two white mugs: a tie, not a guess
        ground_detailed(scene("kitchen_bowls", both_white), "put the white mug on the plate", OFF)
    assert e.value.type == "ambiguous-reference"


# --- parts ----------------------------------------------------------------------------------


def test_library_assets_declare_their_parts() -> None:
    from favor.geometry.assets import SPECS

    assert [p.name for p in SPECS["caddy"].parts] == ["left compartment", "right compartment"]
    assert [p.name for p in SPECS["shelf"].parts] == ["bottom shelf", "middle shelf", "top shelf"]
    assert [p.name for p in SPECS["rack"].parts] == ["bottom shelf", "middle shelf", "top shelf"]
    assert all(p.relation == "on" for p in SPECS["shelf"].parts)


def test_part_phrases_resolve_in_the_avatar_frame() -> None:
    w = World(scene("kitchen_caddy"), EXAMPLES)
    caddy, shelf = w["caddy"], w["shelf"]  # the caddy is turned a quarter: its +x compartment is at the back
    assert resolve_part(caddy.parts, "back compartment", "caddy", w.avatar).name == "right compartment"
    assert resolve_part(caddy.parts, "front compartment", "caddy", w.avatar).name == "left compartment"
    assert resolve_part(caddy.parts, "nearest compartment", "caddy", w.avatar).name == "left compartment"
    assert resolve_part(shelf.parts, "top shelf", "shelf", w.avatar).name == "top shelf"
    assert resolve_part(shelf.parts, "second shelf", "shelf", w.avatar).name == "middle shelf"
    assert resolve_part(shelf.parts, "lowest tier", "shelf", w.avatar).name == "bottom shelf"
    with pytest.raises(FavorError) as e:
        resolve_part(shelf.parts, "shelf", "shelf", w.avatar)
    assert e.value.type == "ambiguous-reference" and len(e.value.extra["candidates"]) == 3
    with pytest.raises(FavorError) as e:
        resolve_part(shelf.parts, "second drawer", "shelf", w.avatar)
    assert e.value.type == "object-not-found"


@pytest.mark.parametrize(
    "text, part",
    [
        ("put the fork in the back compartment of the caddy", "right compartment"),
        ("put the spoon in the front compartment of the caddy", "left compartment"),
        ("put the mug on the middle shelf", "middle shelf"),
        ("put the bowl on the bottom shelf", "bottom shelf"),
    ],
)
def test_placement_targets_the_part(text: str, part: str) -> None:
    r = ground_detailed(scene("kitchen_caddy"), text, OFF)
    step = r.grounding.steps[0]
    assert step.part == part
    ref = r.world[step.reference]  # type: ignore[index]
    wp = ref.part(part)
    moved = r.world[step.object]
    assert wp.footprint.buffer(1e-3).contains(moved.footprint)
    z, _ = ref.part_surface(part)  # type: ignore[misc]
    assert abs(moved.z_min - z) < 0.002
    assert moved.z_max <= wp.z1 + 1e-6 or wp.relation == "in"
    assert verify_step(r.world, step.object, step.relation, step.reference, None, part=part) == []
    # the same pose checked against the other part fails
    other = next(p.name for p in ref.parts if p.name != part and p.relation == wp.relation)
    assert verify_step(r.world, step.object, step.relation, step.reference, None, part=other) != []


def test_a_region_of_an_object_with_compartments_is_its_compartment() -> None:
    assert steps("kitchen_caddy", "put the spoon in the front part of the caddy")[0][4] == "left compartment"


def test_an_object_too_tall_for_the_shelf_room_is_refused() -> None:
    def tall(d: dict) -> None:
        for o in d["objects"]:
            if o["id"] == "candle":
                o["shape"]["height"] = 0.3

    with pytest.raises(FavorError) as e:
        ground_detailed(scene("kitchen_caddy", tall), "put the candle on the bottom shelf", OFF)
    assert e.value.type == "placement-infeasible"


def test_declared_scene_parts_override_the_asset_and_validate() -> None:
    def declare(d: dict) -> None:
        for o in d["objects"]:
            if o["id"] == "caddy":
                o["parts"] = [
                    {
                        "name": "utensil compartment",
                        "relation": "in",
                        "center": [0.074, 0, 0],
                        "size": [0.14, 0.168, 0.1],
                    }
                ]

    w = World(scene("kitchen_caddy", declare), EXAMPLES)
    assert [p.name for p in w["caddy"].parts] == ["utensil compartment"]
    with pytest.raises(ValueError):
        scene(
            "kitchen_caddy",
            lambda d: d["objects"][1].update(
                parts=[{"name": "a", "relation": "under", "center": [0, 0, 0], "size": [1, 1, 1]}]
            ),
        )
    dup = [{"name": "Top", "relation": "on", "center": [0, 0, 0], "size": [1, 1, 1]}] * 2
    with pytest.raises(ValueError, match="duplicate part"):
        scene("kitchen_caddy", lambda d: d["objects"][1].update(parts=dup))


# --- between --------------------------------------------------------------------------------


def test_between_is_centred_on_the_line_on_the_common_support() -> None:
    r = ground_detailed(scene("study_table"), "put the pen between the left bowl and the right bowl", OFF)
    step = r.grounding.steps[0]
    assert step.relation == "between" and step.references == ["bowl_left", "bowl_right"]
    a, b, c = (r.world[i].centroid for i in ("bowl_left", "bowl_right", "pen"))
    d = b - a
    t = float((c - a) @ d / (d @ d))
    assert 0 < t < 1 and np.linalg.norm(c - (a + t * d)) <= 0.03
    assert verify_step(r.world, "pen", "between", "bowl_left", None, second="bowl_right") == []
    r.world.move("pen", [0.0, 0.3, 0.75], [1.0, 0.0, 0.0, 0.0])  # off the line
    assert verify_step(r.world, "pen", "between", "bowl_left", None, second="bowl_right") != []


def test_between_references_on_different_supports_is_infeasible() -> None:
    w = World(scene("kitchen_caddy"), EXAMPLES)
    top = w["shelf"].part_surface("top shelf")
    assert top is not None
    c = top[1].centroid
    w.move("candle", [c.x, c.y, top[0]], [1.0, 0.0, 0.0, 0.0])  # up on the shelf: no support in common
    with pytest.raises(FavorError) as e:
        PlacementSolver(w).solve("mug", "between", "candle", None, second="book")
    assert e.value.type == "placement-infeasible" and "common support" in e.value.detail
    # a notebook lying on a (movable) book and a plate on the table share the table under the book
    w = World(scene("study_table"), EXAMPLES)
    book = w["book"]
    w.move("notebook", [float(book.centroid[0]), float(book.centroid[1]), book.z_max], [1.0, 0.0, 0.0, 0.0])
    assert w.support_of("notebook").id == "book"  # type: ignore[union-attr]
    p = PlacementSolver(w).solve("pen", "between", "notebook", None, second="plate")
    assert p.support == "table"


def test_step_contract_carries_references_and_part() -> None:
    pose = {"position": [0, 0, 0], "rotation": [1, 0, 0, 0]}
    s = GroundingStep(
        object="a", relation="between", reference="b", references=["b", "c"], start_pose=pose, target_pose=pose
    )
    assert s.model_dump()["references"] == ["b", "c"]
    with pytest.raises(ValueError):
        GroundingStep(
            object="a", relation="between", reference="b", references=["b"], start_pose=pose, target_pose=pose
        )


# --- coreference, stacking, pushing ------------------------------------------------------------


def test_stack_then_move_them_satisfies_both_relations() -> None:
    r = ground_detailed(scene("study_table"), "stack the left bowl on the right bowl and place them in the tray", OFF)
    got = [(s.object, s.relation, s.reference) for s in r.grounding.steps]
    assert got == [("bowl_right", "in", "tray"), ("bowl_left", "on", "bowl_right")]
    assert verify_step(r.world, "bowl_right", "in", "tray", None) == []
    assert verify_step(r.world, "bowl_left", "on", "bowl_right", None) == []
    start = {o.id: o.position for o in scene("study_table").objects}
    assert r.grounding.steps[1].start_pose.position == start["bowl_left"]  # taken from where it stood


def test_a_program_that_moves_the_base_later_is_replanned() -> None:
    text = 'a = locate("left bowl"); b = locate("right bowl"); t = locate("tray")\nplace(a, on(b))\nplace(b, inside(t))'
    r = ground_detailed(
        scene("study_table"), "x", GroundingOptions(llm=MockLLM(script={"x": text}), visual="off", physics=False)
    )
    assert [(s.object, s.reference) for s in r.grounding.steps] == [("bowl_right", "tray"), ("bowl_left", "bowl_right")]


def test_push_is_a_placement() -> None:
    assert steps("kitchen_bowls", "push the plate to the front of the stove")[0][:3] == (
        "plate",
        "in_front_of",
        "stove",
    )


# --- the one reach model ----------------------------------------------------------------------


def test_reach_check_is_the_keyframes_reach_model() -> None:
    from favor.keyframes.standing import ReachModel, StandingSpot

    w = World(scene("kitchen_counter"), EXAMPLES)
    solver = PlacementSolver(w, hand="right")
    rm = ReachModel()
    top = 0.9
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-1.0, 1.0, 300), rng.uniform(-1.2, 1.4, 300)]
    got = np.isfinite(solver.reach_cost(pts, 0.0, top + 0.05, top))
    want = np.zeros(len(pts), dtype=bool)
    for (x, y), right in zip(solver._spots, solver._rights, strict=True):
        spot = StandingSpot(float(x), float(y), math.atan2(right[0], -right[1]), False)
        assert np.allclose(spot.right[:2], right)
        for k, p in enumerate(pts):
            if not want[k]:
                want[k] = np.isfinite(rm.lean_needed(spot, np.array([p[0], p[1], top + 0.05]), "right", top))
    # the model is sampled at the same 31 bends: the two agree but for points on the boundary
    assert np.mean(got == want) > 0.98 and got.any() and not got.all()


# --- drawers, and parts picked out by nearness ------------------------------------------------


def test_the_drawer_unit_declares_its_open_drawers() -> None:
    from favor.geometry.assets import SPECS, asset_mesh

    spec = SPECS["drawer_unit"]
    assert [p.name for p in spec.parts] == ["bottom drawer", "middle drawer", "top drawer"]
    assert all(p.relation == "in" for p in spec.parts) and not spec.graspable
    mesh = asset_mesh("drawer_unit")
    assert mesh.is_watertight and len(mesh.split()) == 1
    assert np.allclose(mesh.extents, spec.size, atol=1e-6)
    # each drawer's part is open from above: a ray straight down over it first meets that drawer's floor
    for p in spec.parts:
        x, y, z = p.center
        origin = np.array([[x, y, spec.size[2] + 0.05]])
        hits, _, _ = mesh.ray.intersects_location(origin, np.array([[0.0, 0.0, -1.0]]))
        assert len(hits) and abs(hits[:, 2].max() - z) < 1e-6, p.name
    # ... and the drawers step out towards the front (-y), the bottom one furthest
    fronts = [p.center[1] - p.size[1] / 2 for p in spec.parts]
    assert fronts[0] < fronts[1] < fronts[2]


@pytest.mark.parametrize(
    "text, part",
    [
        ("put the spoon in the second drawer", "middle drawer"),
        ("put the remote in the top drawer", "top drawer"),
        ("put the apple in the third drawer", "bottom drawer"),
        ("put the spoon in the drawer closest to me", "bottom drawer"),
        ("put the remote in the drawer that is furthest from me", "top drawer"),
        ("put the spoon in the drawer unit's top drawer", "top drawer"),
    ],
)
def test_drawers_are_targeted_in_the_avatar_frame(text: str, part: str) -> None:
    r = ground_detailed(scene("desk_drawers"), text, OFF)
    step = r.grounding.steps[0]
    assert (step.reference, step.relation, step.part) == ("drawers", "in", part)
    ref = r.world["drawers"]
    assert ref.part(part).footprint.buffer(1e-3).contains(r.world[step.object].footprint)
    assert verify_step(r.world, step.object, "in", "drawers", None, part=part) == []


def test_a_position_after_the_part_word_picks_the_part() -> None:
    assert program("put the fork in the compartment closest to me").endswith(
        'place(fork, inside(compartment, "near compartment"))'
    )
    assert steps("kitchen_caddy", "put the fork in the compartment farthest from me")[0][4] == "right compartment"
    assert steps("kitchen_caddy", "put the fork in the compartment nearest to me")[0][4] == "left compartment"
    # shelves right above one another: nearness is to the shoulder (a table-top shelf's top board)
    assert steps("kitchen_caddy", "put the book on the shelf nearest to me")[0][4] == "top shelf"
    assert steps("kitchen_caddy", "put the candle on the shelf farthest from me")[0][4] == "bottom shelf"


def test_an_ordinal_past_the_last_part_is_not_found() -> None:
    with pytest.raises(FavorError) as e:
        ground_detailed(scene("desk_drawers"), "put the spoon in the fourth drawer", OFF)
    assert e.value.type == "object-not-found" and "3 drawers" in e.value.detail


def test_a_generic_noun_picked_out_by_place_is_the_object_there() -> None:
    assert steps("desk_drawers", "put the thing nearest to me in the top drawer")[0][0] == "stapler"
    assert steps("desk_drawers", "put the leftmost object on the book")[0][0] == "sponge"
