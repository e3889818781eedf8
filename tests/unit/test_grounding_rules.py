"""The offline rule parser: instruction text → locate() program."""

from __future__ import annotations

import pytest

from favor.errors import FavorError
from favor.grounding.llm_rules import parse_instruction, to_program
from favor.grounding.program import parse_program

pytestmark = pytest.mark.unit


def steps(text: str) -> list[tuple]:
    """(object phrase, relation, reference phrase or None, region) per step."""
    program = parse_program(to_program(parse_instruction(text)))
    phrases = {s.var: s.phrase for s in program.statements if hasattr(s, "phrase")}
    return [
        (phrases[s.obj], s.relation, phrases.get(s.reference) if s.reference else None, s.region) for s in program.steps
    ]


def test_paper_example_program_text() -> None:
    assert to_program(parse_instruction("please put the wine bottle on top of the rack")) == (
        'bottle = locate("wine bottle")\nrack = locate("rack")\nplace(bottle, on(rack))'
    )


@pytest.mark.parametrize(
    "text, expected",
    [
        ("Could you place the red mug onto the plate?", [("red mug", "on", "plate", None)]),
        ("I'd like the mug to end up on the plate", [("mug", "on", "plate", None)]),
        ("move the mug so it stands next to the plate", [("mug", "next_to", "plate", None)]),
        ("would you mind moving the soda to the right of the magazine", [("soda", "right_of", "magazine", None)]),
        ("set the phone down in front of the monitor", [("phone", "in_front_of", "monitor", None)]),
        ("put the book behind the cup", [("book", "behind", "cup", None)]),
        ("drop the apple into the bowl", [("apple", "in", "bowl", None)]),
        ("put the apple inside the box", [("apple", "in", "box", None)]),
        ("move the apple to the bowl", [("apple", "in", "bowl", None)]),
        ("move the apple to the rack", [("apple", "on", "rack", None)]),
        ("put the mug beside the plate", [("mug", "next_to", "plate", None)]),
        ("put the mug on the left side of the table", [("mug", "at", "table", "left")]),
        ("put the can on the table's left side", [("can", "at", "table", "left")]),
        ("put the apple in the centre", [("apple", "at", None, "center")]),
        ("put the mug at the front edge of the counter", [("mug", "at", "counter", "front_edge")]),
        ("put the book in the far right corner", [("book", "at", None, "back_right")]),
        ("bring the mug closer to me", [("mug", "at", None, "front")]),
        ("put the mug on the left next to the plate", [("mug on the left", "next_to", "plate", None)]),
        ("put the mug that is next to the plate on the rack", [("mug that is next to the plate", "on", "rack", None)]),
        ("move the mug from the table to the rack", [("mug from the table", "on", "rack", None)]),
        ("put the jar with the lid on the shelf", [("jar with the lid", "on", "shelf", None)]),
        ("put the mug next to the plate on the right", [("mug", "next_to", "plate on the right", None)]),
    ],
)
def test_single_step_phrasings(text: str, expected: list[tuple]) -> None:
    assert steps(text) == expected


@pytest.mark.parametrize(
    "text, expected",
    [
        ("pick up the apple and put it in the bowl", [("apple", "in", "bowl", None)]),
        ("grab the bottle, then put it next to the rack", [("bottle", "next_to", "rack", None)]),
        (
            "put the mug on the plate and the apple next to it",
            [("mug", "on", "plate", None), ("apple", "next_to", "mug", None)],
        ),
        ("put the mug and the apple on the plate", [("mug", "on", "plate", None), ("apple", "on", "plate", None)]),
        ("put both the mug and the apple on the plate", [("mug", "on", "plate", None), ("apple", "on", "plate", None)]),
        (
            "take the mug and the apple and put them on the plate",
            [("mug", "on", "plate", None), ("apple", "on", "plate", None)],
        ),
        (
            "put the mug on the left and the apple on the plate",
            [("mug", "at", None, "left"), ("apple", "on", "plate", None)],
        ),
        (
            "place the bottle on the rack. Then put the mug on the plate.",
            [("bottle", "on", "rack", None), ("mug", "on", "plate", None)],
        ),
        (
            "First put the apple on the plate, then move the mug to the left of the plate, and finally put the "
            "bottle on the rack",
            [("apple", "on", "plate", None), ("mug", "left_of", "plate", None), ("bottle", "on", "rack", None)],
        ),
    ],
)
def test_multi_step(text: str, expected: list[tuple]) -> None:
    assert steps(text) == expected


def test_the_other_one_and_the_green_one_inherit_the_noun() -> None:
    program = to_program(parse_instruction("put the red mug on the plate, then put the other one next to it"))
    assert 'mug_2 = locate("other mug", exclude=[mug])' in program
    assert "place(mug_2, next_to(mug))" in program
    assert steps("put the red mug next to the green one") == [("red mug", "next_to", "green mug", None)]


def test_plural_and_both_use_locate_all() -> None:
    assert 'locate_all("both mugs")' in to_program(parse_instruction("put both mugs on the tray"))
    assert 'locate_all("books")' in to_program(parse_instruction("put the books on the shelf"))


def test_a_repeated_mention_reuses_the_variable() -> None:
    program = to_program(parse_instruction("put the red mug on the plate, then move the mug next to the bowl"))
    assert program.count("locate(") == 3
    assert program.endswith("place(mug, next_to(bowl))")


@pytest.mark.parametrize(
    "text, problem",
    [
        ("", "invalid-instruction"),
        ("hello", "invalid-instruction"),
        ("put the mug", "invalid-instruction"),
        ("pick up the mug", "invalid-instruction"),
        ("put it on the plate", "invalid-instruction"),
        ("put the mug under the table", "placement-infeasible"),
        ("put the milk between the bowl", "invalid-instruction"),  # "between" names two objects
        ("word " * 200, "invalid-instruction"),
    ],
)
def test_meaningless_or_unsupported(text: str, problem: str) -> None:
    with pytest.raises(FavorError) as e:
        to_program(parse_instruction(text))
    assert e.value.type == problem
