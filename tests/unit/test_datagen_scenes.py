"""Generated scenes over many seeds: valid, non-overlapping, settled on a support, reachable; templates."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from favor.cli import main
from favor.datagen.instructions import TEMPLATES, RuleParaphraser, fill_template, make_instruction
from favor.datagen.scenes import FURNITURE, GAP_M, ScenePlan, footprint, is_reachable, random_layout
from favor.datagen.settle import settle_scene
from favor.dataset.index import relations_from_instruction
from favor.errors import FavorError
from favor.grounding.solids import World
from favor.schemas.motion import SINGLE_REFERENCE_RELATIONS as RELATIONS
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit
SEEDS = 24


def _settled(seed: int) -> ScenePlan | None:
    rng = np.random.default_rng([123, seed])
    try:
        plan = random_layout(rng, f"t{seed}")
        return ScenePlan(settle_scene(plan.scene)[0], plan.task)
    except FavorError as e:
        assert e.type in ("scene-generation-failed", "unstable-scene")
        return None


@pytest.fixture(scope="module")
def plans() -> list[ScenePlan]:
    out = [p for p in (_settled(s) for s in range(SEEDS)) if p is not None]
    assert len(out) >= 0.75 * SEEDS
    return out


def test_scenes_are_valid_with_2_to_8_objects_and_some_furniture(plans):
    furniture = 0
    for plan in plans:
        scene = Scene.model_validate(plan.scene)
        movable = [o for o in scene.objects if not o.static]
        assert 2 <= len(movable) <= 8
        assert scene.objects[0].category in ("table", "counter") and scene.human is not None
        furniture += sum(o.static and o.shape.type == "asset" and o.shape.name in FURNITURE for o in scene.objects)
        heads = [o.category.split()[-1] for o in scene.objects]
        assert len(set(heads)) == len(heads), heads  # no ambiguous nouns ("bottle" / "wine bottle")
    assert furniture > 0


def test_footprints_do_not_overlap(plans):
    for plan in plans:
        objs = [o for o in plan.scene["objects"] if o["shape"]["type"] == "asset"]
        fps = []
        for o in objs:
            q = o["rotation"]
            yaw = 2 * np.arctan2(q[3], q[0])
            fps.append(footprint(o["shape"]["name"], o["shape"]["scale"], o["position"][0], o["position"][1], yaw))
        for i in range(len(fps)):
            for j in range(i + 1, len(fps)):
                assert fps[i].distance(fps[j]) >= GAP_M - 0.005, (plan.scene["name"], objs[i]["id"], objs[j]["id"])


def test_settled_objects_rest_on_the_support(plans):
    for k, plan in enumerate(plans):
        top = plan.scene["objects"][0]["shape"]["size"][2]
        for o in plan.scene["objects"][1:]:
            assert abs(o["position"][2] - top) < 0.005, (plan.scene["name"], o["id"], o["position"])
            assert abs(np.linalg.norm(o["rotation"]) - 1.0) < 1e-6
        if k < 4:  # the grounding's own support test (slower: builds every solid)
            world = World(Scene.model_validate(plan.scene))
            for o in plan.scene["objects"][1:]:
                sup = world.support_of(o["id"])
                assert sup is not None and sup.id == "support", (plan.scene["name"], o["id"])


def test_moved_object_is_reachable(plans):
    assert all(is_reachable(p) for p in plans[:4])


def test_settling_rejects_an_object_in_the_air(plans):
    scene = json.loads(json.dumps(plans[0].scene))
    scene["objects"][-1]["position"][2] += 0.2
    with pytest.raises(FavorError) as e:
        settle_scene(scene)
    assert e.value.type == "unstable-scene"


def test_every_relation_has_templates_and_appears():
    assert set(TEMPLATES) == set(RELATIONS)
    drawn: Counter[str] = Counter()
    for seed in range(120):
        try:
            drawn[random_layout(np.random.default_rng([5, seed]), "d").task.relation] += 1
        except FavorError:
            continue
    assert set(drawn) == set(RELATIONS)
    assert min(drawn.values()) >= 5  # roughly uniform over the 8 relations


@pytest.mark.parametrize("relation", RELATIONS)
def test_templates_read_back_as_their_relation(relation):
    rng = np.random.default_rng([7, RELATIONS.index(relation)])
    for _ in range(10):
        try:
            plan = random_layout(rng, "r", relation=relation)
            break
        except FavorError:
            continue
    seen = 0
    for k in range(6):
        rng = np.random.default_rng([8, k])
        text = make_instruction(plan, rng, RuleParaphraser(), paraphrase_p=0.5).text
        (rel,) = relations_from_instruction(json.dumps(plan.scene), text)
        assert rel.relation == relation, text
        if relation == "at":
            assert rel.region == plan.task.region, text
        seen += text != fill_template(plan, np.random.default_rng([8, k]))[0]
    assert seen > 0  # some paraphrases differ from the plain template


def test_generated_scene_passes_favor_validate(plans, tmp_path, capsys):
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(plans[0].scene))
    assert main(["validate", str(path)]) == 0
    assert json.loads(capsys.readouterr().out)["valid"] is True


def test_confusable_names_are_kept_apart():
    from favor.datagen.scenes import distinct_names

    assert distinct_names(["wine_bottle", "lamp", "toaster", "knife", "cup"], {"bottle", "table", "bread"}) == ["cup"]
    assert distinct_names(["bottle", "apple"], {"wine_bottle"}) == ["apple"]


def test_in_relation_holds_inside_a_container_asset():
    """verify_step judges 'in' by the floor and footprint, not as touching the container's walls."""
    from favor.datagen.scenes import asset_object
    from favor.geometry.assets import container_floor_z
    from favor.grounding.physics import verify_step

    sup = {"id": "support", "category": "table", "static": True, "shape": {"type": "box", "size": [1.4, 0.8, 0.75]},
           "position": [0, 0, 0], "rotation": [1, 0, 0, 0]}  # fmt: skip
    floor = 0.75 + float(container_floor_z("basket"))
    objects = [sup, asset_object("basket", "basket_0", 0, 0, 0.75, 0, 1, False)]
    inside = {
        "schema": "favor.scene/v1",
        "objects": [*objects, asset_object("apple", "apple_0", 0, 0, floor, 0, 1, False)],
    }
    assert verify_step(World(Scene.model_validate(inside)), "apple_0", "in", "basket_0", None) == []
    beside = {
        "schema": "favor.scene/v1",
        "objects": [*objects, asset_object("apple", "apple_0", 0.3, 0, 0.75, 0, 1, False)],
    }
    assert verify_step(World(Scene.model_validate(beside)), "apple_0", "in", "basket_0", None)
    bowl = asset_object("bowl", "bowl_0", 0.0, 0.0, floor, 0, 1, False)  # something else touching it still counts
    crowded = {
        "schema": "favor.scene/v1",
        "objects": [*objects, asset_object("apple", "apple_0", 0, 0, floor, 0, 1, False), bowl],
    }
    assert any(
        "bowl_0" in p for p in verify_step(World(Scene.model_validate(crowded)), "apple_0", "in", "basket_0", None)
    )
