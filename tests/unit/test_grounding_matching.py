"""Noun phrase → scene object: words, synonyms, colours, places, ambiguity."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from favor.errors import FavorError
from favor.grounding.matching import Matcher, color_names
from favor.grounding.solids import World
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def matcher(name: str, embedder=None) -> Matcher:
    scene = Scene.model_validate(json.loads((EXAMPLES / f"{name}.json").read_text()))
    return Matcher(World(scene), embedder)


@pytest.mark.parametrize(
    "scene, phrase, expected",
    [
        ("kitchen_counter", "wine bottle", "wine_bottle"),
        ("kitchen_counter", "bottle of wine", "wine_bottle"),
        ("kitchen_counter", "cup", "mug"),
        ("kitchen_counter", "teacup", "mug"),
        ("kitchen_counter", "dish rack", "rack"),
        ("kitchen_counter", "fruit", "apple"),
        ("kitchen_counter", "worktop", "counter"),
        ("kitchen_counter", "table", "counter"),
        ("coffee_table", "soda", "can"),
        ("coffee_table", "coke", "can"),
        ("coffee_table", "magazine", "magazine"),
        ("coffee_table", "remote control", "remote"),
        ("lab_bench", "glass", "beaker"),
        ("lab_bench", "flask", "flask"),
        ("lab_bench", "cardboard box", "sample_box"),
        ("lab_bench", "table", "bench"),
        ("office_desk", "mug", "cup"),
        ("office_desk", "screen", "monitor"),
        ("office_desk", "smartphone", "phone"),
        ("office_desk", "paperback", "book_blue"),
        ("office_desk", "hardcover", "book_red"),
        ("shelf", "glass jar", "jar"),
        ("shelf", "table", "sideboard"),
        ("breakfast_table", "red mug", "mug_red"),
        ("breakfast_table", "green cup", "mug_green"),
        ("breakfast_table", "mug on the left", "mug_red"),
        ("breakfast_table", "rightmost mug", "mug_green"),
        ("breakfast_table", "mug closest to me", "mug_red"),
        ("breakfast_table", "far mug", "mug_green"),
        ("breakfast_table", "mug near the milk carton", "mug_red"),
        ("breakfast_table", "mug nearest to the orange", "mug_green"),
        ("breakfast_table", "mug that is red", "mug_red"),
        ("breakfast_table", "white bowl", "bowl"),
        ("breakfast_table", "cereal", "cereal"),
        ("breakfast_table", "carton", "milk"),
        ("office_desk", "book on the left", "book_red"),
        ("office_desk", "big book", "book_red"),
        ("office_desk", "red one", "book_red"),
        ("mug_red", "mug_red", "mug_red"),
    ],
)
def test_phrase_names_the_object(scene: str, phrase: str, expected: str) -> None:
    scene = "breakfast_table" if scene == "mug_red" else scene
    assert matcher(scene).locate(phrase) == [expected]


@pytest.mark.parametrize(
    "scene, phrase, candidates",
    [
        ("breakfast_table", "mug", {"mug_red", "mug_green"}),
        ("breakfast_table", "cup", {"mug_red", "mug_green"}),
        ("office_desk", "book", {"book_red", "book_blue"}),
        ("office_desk", "notebook", {"book_red", "book_blue"}),
    ],
)
def test_ambiguity_lists_the_candidates(scene: str, phrase: str, candidates: set[str]) -> None:
    with pytest.raises(FavorError) as e:
        matcher(scene).locate(phrase)
    assert e.value.type == "ambiguous-reference"
    assert set(e.value.extra["candidates"]) == candidates
    assert e.value.problem()["candidates"]


@pytest.mark.parametrize(
    "scene, phrase",
    [
        ("kitchen_counter", "banana"),
        ("kitchen_counter", "blue mug"),
        ("breakfast_table", "purple mug"),
        ("kitchen_counter", "floor"),
        ("shelf", "plastic jar"),
        ("office_desk", "stapler"),
    ],
)
def test_nothing_matches(scene: str, phrase: str) -> None:
    with pytest.raises(FavorError) as e:
        matcher(scene).locate(phrase)
    assert e.value.type == "object-not-found"


def test_other_and_exclude_and_plurals() -> None:
    m = matcher("breakfast_table")
    assert m.locate("other mug", located=["mug_red"]) == ["mug_green"]
    assert m.locate("mug", exclude=["mug_green"]) == ["mug_red"]
    assert sorted(m.locate("both mugs")) == ["mug_green", "mug_red"]
    assert sorted(m.locate("mugs", all_matches=True)) == ["mug_green", "mug_red"]
    with pytest.raises(FavorError) as e:
        m.locate("both bowls")
    assert e.value.type == "object-not-found"


def test_description_modifiers_are_not_head_nouns() -> None:
    assert matcher("kitchen_counter").locate("dish") == ["plate"]  # not the "wooden dish rack"
    assert matcher("shelf").locate("lamp") == ["lamp"]
    assert matcher("kitchen_counter").locate("wooden rack") == ["rack"]


def test_colour_names_from_rgb() -> None:
    assert "red" in color_names([0.8, 0.1, 0.1])
    assert "green" in color_names([0.1, 0.45, 0.2])
    assert "white" in color_names([0.95, 0.95, 0.95])
    assert "brown" in color_names([0.6, 0.45, 0.3])
    assert "red" not in color_names([0.1, 0.2, 0.8])


class _FakeEmbedder:
    """Says 'fizzy' means the soda can; counts its calls."""

    def __init__(self) -> None:
        self.calls = 0

    def similarities(self, query: str, texts: list[str]) -> np.ndarray:
        self.calls += 1
        return np.array([0.8 if ("soda" in t and query == "fizzy") else 0.1 for t in texts])


def test_embeddings_decide_only_for_words_the_lexicon_does_not_know() -> None:
    with pytest.raises(FavorError):
        matcher("coffee_table").locate("fizzy")
    fake = _FakeEmbedder()
    assert matcher("coffee_table", fake).locate("fizzy") == ["can"]
    assert matcher("coffee_table", fake).locate("vase") == ["vase"]
    assert fake.calls == 1  # a word match needs no embedding
    with pytest.raises(FavorError) as e:
        matcher("coffee_table", fake).locate("banana")  # a known noun that is not here: not found
    assert e.value.type == "object-not-found" and fake.calls == 1
