"""The locate() program grammar: what is accepted, what is refused, and in which order it runs."""

from __future__ import annotations

import pytest

from favor.errors import FavorError
from favor.grounding.program import MAX_PROGRAM_CHARS, Locate, Place, parse_program, run_program

pytestmark = pytest.mark.unit


def test_paper_example_parses_to_locates_and_a_place() -> None:
    p = parse_program('bottle = locate("wine bottle"); rack = locate("rack"); place(bottle, on(rack))')
    assert p.statements == [Locate("bottle", "wine bottle"), Locate("rack", "rack"), Place("bottle", "on", "rack")]


def test_every_relation_and_region_form() -> None:
    text = "\n".join(
        [
            'a = locate("mug")',
            'b = locate("plate")',
            'c = locate_all("books")',
            't = locate("table")',
            "place(a, inside(b))",
            "place(a, in_(b))",
            "place(a, next_to(b))",
            "place(a, left_of(b))",
            "place(a, right_of(b))",
            "place(a, in_front_of(b))",
            "place(a, behind(b))",
            'place(a, at(t, "front edge"))',
            'place(c, at("centre"))',
            'o = locate("mug", exclude=[a])',
        ]
    )
    p = parse_program(text)
    rels = [(s.relation, s.region) for s in p.steps]
    assert rels == [
        ("in", None),
        ("in", None),
        ("next_to", None),
        ("left_of", None),
        ("right_of", None),
        ("in_front_of", None),
        ("behind", None),
        ("at", "front_edge"),
        ("at", "center"),
    ]
    assert p.statements[-1] == Locate("o", "mug", False, ("a",))
    assert p.statements[2] == Locate("c", "books", True)


@pytest.mark.parametrize(
    "text, why",
    [
        ("import os\nplace(a, on(b))", "imports"),
        ('a = locate("mug")\nb = a.__class__\nplace(a, on(b))', "locate()"),
        ('a = locate("mug")\na.__class__.__bases__\n', "attribute"),
        ('a = locate("mug")\nplace(a, on(__import__("os")))', "variable"),
        ('a = locate("mug")\nplace(a, on(eval("1")))', "variable"),
        ("a = (lambda: 1)()\n", "permitted function"),
        ('a = locate("mug")\nb = locate("plate")\nplace(a, on(b)) if True else 0', "statement"),
        ('a = locate("mug")\nb = locate("plate")\nplace(a, on(b[0]))', "variable"),
        ('a = locate("mug")\nplace(a, on(plate))', "not assigned"),
        ("a = locate(x)\n", "string literal"),
        ('a = locate("mug" + "x")\n', "string literal"),
        ('a = locate(f"{1}")\n', "string literal"),
        ('a = locate("mug")\nb = locate("plate")\nplace(a, under(b))', "unknown relation"),
        ('a = locate("mug")\nplace(a, at("somewhere"))', "unknown region"),
        ('a = locate("mug")\nplace(a, next_to(a))', "itself"),
        ('a = locate("mug")\n', "places nothing"),
        ("def f():\n    pass\n", "FunctionDef"),
        ("while True:\n    pass\n", "While"),
        ('place = locate("mug")\n', "cannot be used"),
        ('a = locate("mug", near="plate")\n', "exclude"),
        ("", "empty"),
        ("place(a, on(b)", "syntax"),
        ("x = " + "(" * 300 + "1" + ")" * 300, "syntax"),
    ],
)
def test_hostile_or_malformed_programs_are_refused(text: str, why: str) -> None:
    with pytest.raises(FavorError) as e:
        parse_program(text)
    assert e.value.type == "invalid-instruction"
    assert why.lower() in e.value.detail.lower()


def test_size_limits() -> None:
    with pytest.raises(FavorError, match="longer than"):
        parse_program("a = 1\n" * (MAX_PROGRAM_CHARS // 5))
    many = "\n".join(f'a{i} = locate("mug")' for i in range(70)) + "\nplace(a1, on(a2))"
    with pytest.raises(FavorError, match="statements"):
        parse_program(many)
    steps = 'a = locate("mug")\nb = locate("plate")\n' + "place(a, on(b))\n" * 17
    with pytest.raises(FavorError, match="steps"):
        parse_program(steps)


class _Recorder:
    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def locate(self, var: str, phrase: str, all_matches: bool, exclude: list[str]) -> list[str]:
        self.calls.append(("locate", var, phrase, all_matches, tuple(exclude)))
        return ["m1", "m2"] if all_matches else [phrase.replace(" ", "_")]

    def place(self, obj: str, relation: str, reference: str | None, region: str | None) -> None:
        self.calls.append(("place", obj, relation, reference, region))


def test_run_program_interleaves_locate_and_place_in_order_and_expands_groups() -> None:
    rec = _Recorder()
    p = parse_program(
        'a = locate("mug")\nb = locate("plate")\nplace(a, on(b))\n'
        'c = locate_all("cups", exclude=[a])\nplace(c, at(b, "left"))'
    )
    run_program(p, rec)
    assert rec.calls == [
        ("locate", "a", "mug", False, ()),
        ("locate", "b", "plate", False, ()),
        ("place", "mug", "on", "plate", None),
        ("locate", "c", "cups", True, ("mug",)),
        ("place", "m1", "at", "plate", "left"),
        ("place", "m2", "at", "plate", "left"),
    ]
