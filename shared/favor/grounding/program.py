"""The locate() program: the artefact every LLM backend writes, checked and run without eval.

Grammar (a tiny subset of Python, parsed with :mod:`ast`)::

    mug = locate("red mug")                      # one object, by a noun phrase
    rest = locate("mug", exclude=[mug])          # not these
    books = locate_all("book")                   # every match ("both", "all", plurals)
    place(mug, on(plate))                        # one step per object placed
    place(books, inside(tray))
    place(mug, at(table, "left"))                # a region of a support
    place(mug, at("center"))                     # a region of the object's current support
    place(bowl, between(plate, ramekin))         # centred between two references
    place(fork, inside(caddy, "back compartment"))   # a named part of the reference
    place(book, on(shelf, "top shelf"))

Relations: ``on``, ``inside`` (also ``in_``), ``next_to``, ``left_of``, ``right_of``,
``in_front_of``, ``behind``, ``at``, ``between``.  Regions: see
:data:`favor.grounding.lexicon.REGION_NAMES`.  ``on`` and ``inside`` take an optional part phrase.

The steps run in the program's order, with one planning rule (the order of steps is the planner's
choice, the final state must satisfy every relation): when a step moves an object that an earlier
step of the program stacked something on (``on`` / ``inside``), the stacked object is taken off
again, the base is moved, and the stacked step is redone on the base where it now is; a group
placement ("place them in the tray") that holds both leaves the stacked one to ride on its base.

Anything else — attribute access, subscripts, imports, lambdas, comprehensions,
arithmetic, unknown names, programs over the size limits — is refused with
``invalid-instruction`` before anything runs.  :func:`run_program` walks the
checked statements in order and calls an :class:`Executor`, so that each
``locate`` sees the scene as the previous ``place`` calls left it.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass, field
from typing import Protocol

from favor.errors import FavorError
from favor.grounding.lexicon import REGION_ALIASES, REGION_NAMES

MAX_PROGRAM_CHARS = 4000
MAX_STATEMENTS = 64
MAX_STEPS = 16
MAX_PHRASE_CHARS = 200
RELATION_FUNCTIONS = {
    "on": "on",
    "inside": "in",
    "in_": "in",
    "next_to": "next_to",
    "left_of": "left_of",
    "right_of": "right_of",
    "in_front_of": "in_front_of",
    "behind": "behind",
    "at": "at",
    "between": "between",
}
PART_RELATIONS = ("on", "in")
_RESERVED = {"locate", "locate_all", "place", *RELATION_FUNCTIONS}
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,31}$")


def invalid_program(detail: str) -> FavorError:
    return FavorError("invalid-instruction", f"the locate() program was refused: {detail}", 422, "Invalid instruction")


@dataclass(frozen=True)
class Locate:
    """``var = locate(phrase, exclude=[...])`` or ``locate_all``."""

    var: str
    phrase: str
    all: bool = False
    exclude: tuple[str, ...] = ()


@dataclass(frozen=True)
class Place:
    """``place(obj, relation(reference[, region]))``."""

    obj: str
    relation: str
    reference: str | None = None
    region: str | None = None
    second: str | None = None
    """The second reference of ``between``."""
    part: str | None = None
    """The reference's part (``on`` / ``in``): "back compartment", "top shelf"."""


Statement = Locate | Place


@dataclass
class Program:
    text: str
    statements: list[Statement] = field(default_factory=list)

    @property
    def steps(self) -> list[Place]:
        return [s for s in self.statements if isinstance(s, Place)]


def _where(node: ast.AST) -> str:
    return f"line {getattr(node, 'lineno', '?')}"


def _string(node: ast.expr, what: str) -> str:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        if not node.value.strip():
            raise invalid_program(f"{_where(node)}: {what} is empty")
        if len(node.value) > MAX_PHRASE_CHARS:
            raise invalid_program(f"{_where(node)}: {what} is longer than {MAX_PHRASE_CHARS} characters")
        return node.value
    raise invalid_program(f"{_where(node)}: {what} must be a string literal")


def _var(node: ast.expr, bound: set[str], what: str) -> str:
    if isinstance(node, ast.Name):
        if node.id not in bound:
            raise invalid_program(f"{_where(node)}: {what} '{node.id}' is not assigned by an earlier locate()")
        return node.id
    raise invalid_program(f"{_where(node)}: {what} must be a variable assigned by locate()")


def _call(node: ast.AST, what: str) -> tuple[str, ast.Call]:
    if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Name):
        kind = type(node).__name__
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            kind = "attribute access"
        raise invalid_program(f"{_where(node)}: {what} must be a call of a permitted function, found {kind}")
    return node.func.id, node


def _region(node: ast.expr) -> str:
    raw = _string(node, "the region").strip().lower().replace(" ", "_").replace("-", "_")
    region = REGION_ALIASES.get(raw, raw)
    if region not in REGION_NAMES and not region.startswith("corner_"):
        raise invalid_program(f"{_where(node)}: unknown region '{raw}'; regions are {', '.join(REGION_NAMES)}")
    return region


def _locate(target: str, call: ast.Call, bound: set[str], fn: str) -> Locate:
    if len(call.args) != 1:
        raise invalid_program(f"{_where(call)}: {fn}() takes exactly one noun phrase")
    phrase = _string(call.args[0], "the noun phrase")
    exclude: list[str] = []
    for kw in call.keywords:
        if kw.arg != "exclude":
            raise invalid_program(f"{_where(call)}: {fn}() accepts only the keyword 'exclude'")
        value = kw.value
        items = value.elts if isinstance(value, ast.List | ast.Tuple) else [value]
        if len(items) > MAX_STATEMENTS:
            raise invalid_program(f"{_where(call)}: exclude list is too long")
        exclude.extend(_var(e, bound, "an excluded object") for e in items)
    return Locate(target, phrase, fn == "locate_all", tuple(exclude))


def _place(call: ast.Call, bound: set[str]) -> Place:
    if len(call.args) != 2 or call.keywords:
        raise invalid_program(f"{_where(call)}: place() takes an object and a relation, e.g. place(mug, on(plate))")
    obj = _var(call.args[0], bound, "the object")
    fn, rel = _call(call.args[1], "the relation")
    if fn not in RELATION_FUNCTIONS:
        raise invalid_program(
            f"{_where(rel)}: unknown relation '{fn}'; relations are "
            f"{', '.join(sorted(set(RELATION_FUNCTIONS) - {'in_'}))}"
        )
    if rel.keywords:
        raise invalid_program(f"{_where(rel)}: {fn}() takes no keywords")
    relation = RELATION_FUNCTIONS[fn]
    if relation == "at":
        if len(rel.args) == 1:
            return Place(obj, "at", None, _region(rel.args[0]))
        if len(rel.args) == 2:
            return Place(obj, "at", _var(rel.args[0], bound, "the support"), _region(rel.args[1]))
        raise invalid_program(f"{_where(rel)}: at() takes a region, or a support and a region")
    if relation == "between":
        if len(rel.args) != 2:
            raise invalid_program(f"{_where(rel)}: between() takes exactly two reference objects")
        a, b = (_var(x, bound, "a reference") for x in rel.args)
        if obj in (a, b):
            raise invalid_program(f"{_where(rel)}: an object cannot be placed relative to itself")
        if a == b:
            raise invalid_program(f"{_where(rel)}: between() needs two different references")
        return Place(obj, relation, a, second=b)
    if relation in PART_RELATIONS and len(rel.args) == 2:
        ref = _var(rel.args[0], bound, "the reference")
        if ref == obj:
            raise invalid_program(f"{_where(rel)}: an object cannot be placed relative to itself")
        return Place(obj, relation, ref, part=_string(rel.args[1], "the part").strip())
    if len(rel.args) != 1:
        extra = " (and, for on / inside, a part)" if relation in PART_RELATIONS else ""
        raise invalid_program(f"{_where(rel)}: {fn}() takes exactly one reference object{extra}")
    ref = _var(rel.args[0], bound, "the reference")
    if ref == obj:
        raise invalid_program(f"{_where(rel)}: an object cannot be placed relative to itself")
    return Place(obj, relation, ref)


def parse_program(text: str) -> Program:
    """Check ``text`` against the grammar; raises ``invalid-instruction`` with the first violation."""
    if not isinstance(text, str) or not text.strip():
        raise invalid_program("the program is empty")
    if len(text) > MAX_PROGRAM_CHARS:
        raise invalid_program(f"the program is longer than {MAX_PROGRAM_CHARS} characters")
    try:
        tree = ast.parse(text, mode="exec")
    except (SyntaxError, ValueError, RecursionError, MemoryError) as e:
        raise invalid_program(f"it is not valid program syntax ({type(e).__name__}: {e})") from e
    if len(tree.body) > MAX_STATEMENTS:
        raise invalid_program(f"more than {MAX_STATEMENTS} statements")
    bound: set[str] = set()
    program = Program(text)
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign):
            if len(stmt.targets) != 1 or not isinstance(stmt.targets[0], ast.Name):
                raise invalid_program(f"{_where(stmt)}: only 'name = locate(...)' assignments are allowed")
            target = stmt.targets[0].id
            if not _NAME.match(target) or target in _RESERVED:
                raise invalid_program(f"{_where(stmt)}: '{target}' cannot be used as a variable name")
            fn, call = _call(stmt.value, "the assigned value")
            if fn not in ("locate", "locate_all"):
                raise invalid_program(f"{_where(stmt)}: only locate() and locate_all() may be assigned, not {fn}()")
            program.statements.append(_locate(target, call, bound, fn))
            bound.add(target)
        elif isinstance(stmt, ast.Expr):
            fn, call = _call(stmt.value, "a statement")
            if fn != "place":
                raise invalid_program(f"{_where(stmt)}: a statement must be place(...), not {fn}()")
            program.statements.append(_place(call, bound))
        elif isinstance(stmt, ast.Import | ast.ImportFrom):
            raise invalid_program(f"{_where(stmt)}: imports are not allowed")
        else:
            raise invalid_program(f"{_where(stmt)}: {type(stmt).__name__} statements are not allowed")
    if not program.steps:
        raise invalid_program("it places nothing (no place() call)")
    if len(program.steps) > MAX_STEPS:
        raise invalid_program(f"more than {MAX_STEPS} place() steps")
    return program


class Executor(Protocol):
    """What a program runs against: ``locate`` returns object ids, ``place`` performs one step.

    ``place`` gets ``second`` (between's second reference) and ``part`` as keywords only when the
    step has them, so a first-version executor keeps working on first-version programs.  An
    executor that can undo a step (:meth:`unplace`, optional) gets the stacking rule of the module
    docstring.
    """

    def locate(self, var: str, phrase: str, all_matches: bool, exclude: list[str]) -> list[str]: ...

    def place(self, obj: str, relation: str, reference: str | None, region: str | None) -> None: ...


def _one(env: dict[str, list[str]], var: str | None) -> str | None:
    refs = env[var] if var else [None]
    if len(refs) != 1:
        raise FavorError(
            "ambiguous-reference",
            f"the reference '{var}' names {len(refs)} objects; a relation needs exactly one",
            422,
            "Ambiguous reference",
            extra={"candidates": list(refs)},
        )
    return refs[0]


def run_program(program: Program, executor: Executor) -> None:
    """Run the checked statements in order against ``executor`` (with the stacking rule)."""
    env: dict[str, list[str]] = {}
    stacked: dict[str, tuple[str, str, str | None, str | None, dict[str, str]]] = {}
    """object → (base, relation, reference, region, extra) of the step that put it on / in a base."""
    can_undo = callable(getattr(executor, "unplace", None))
    for stmt in program.statements:
        if isinstance(stmt, Locate):
            excluded = [oid for var in stmt.exclude for oid in env[var]]
            env[stmt.var] = executor.locate(stmt.var, stmt.phrase, stmt.all, excluded)
            continue
        ref = _one(env, stmt.reference)
        extra: dict[str, str] = {}
        if stmt.second is not None:
            second = _one(env, stmt.second)
            if second is not None:
                extra["second"] = second
        if stmt.part is not None:
            extra["part"] = stmt.part
        group = env[stmt.obj]
        for oid in group:
            on = stacked.get(oid)
            if on is not None and on[0] in group and len(group) > 1:
                continue  # "place them in the tray": it rides on its base, which this step moves
            riders = [o for o, s in stacked.items() if s[0] == oid] if can_undo else []
            for rider in riders:
                executor.unplace(rider)  # type: ignore[attr-defined]
            executor.place(oid, stmt.relation, ref, stmt.region, **extra)
            stacked.pop(oid, None)
            if stmt.relation in PART_RELATIONS and ref is not None:
                stacked[oid] = (ref, stmt.relation, ref, stmt.region, dict(extra))
            for rider in riders:
                _, relation, r, region, rextra = stacked[rider]
                executor.place(rider, relation, r, region, **rextra)


def quote(phrase: str) -> str:
    """A phrase as a program string literal."""
    return '"' + phrase.replace("\\", " ").replace('"', "'") + '"'
