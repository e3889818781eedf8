"""The one unit-suffix rule of the typed configs, and its checker.

The rule (docs/development.md#configuration-units): a config field that holds a quantity with a unit ends
in that unit's suffix (:data:`SUFFIXES`: ``_m``, ``_mm``, ``_m2``, ``_cm3``, ``_s``, ``_rad``, ``_deg``, ``_m_s``,
``_rad_s``) and is annotated with the matching type below (``contact_radius_m: Metres = 0.03``; a tuple of
them, ``tuple[Metres, ...]``, for a list of values).  A field without a suffix is dimensionless — a weight,
a count, a fraction or ratio, a learning rate, a flag, a name — and is a plain ``float``, ``int``, ``bool``
or ``str``; its docstring does not state a unit (it may say what a weight is *per* — "per metre" — and
give quantities as examples — "3 cm").

:func:`unit_violations` checks one dataclass; ``tests/unit/test_config_units.py`` runs it on every config
dataclass of the keyframes and the motion.  Hand-written: the rule is ours, and pint / astropy units would
put unit objects into arithmetic that runs per frame; an ``Annotated`` marker costs nothing at run time.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import itertools
import re
import textwrap
import typing
from dataclasses import dataclass
from typing import Annotated, Any


@dataclass(frozen=True)
class Unit:
    """The unit of an ``Annotated`` float: its field-name suffix (without the underscore)."""

    suffix: str


Metres = Annotated[float, Unit("m")]
Millimetres = Annotated[float, Unit("mm")]
SquareMetres = Annotated[float, Unit("m2")]
CubicCentimetres = Annotated[float, Unit("cm3")]
Seconds = Annotated[float, Unit("s")]
Radians = Annotated[float, Unit("rad")]
Degrees = Annotated[float, Unit("deg")]
MetresPerSecond = Annotated[float, Unit("m_s")]
RadiansPerSecond = Annotated[float, Unit("rad_s")]

SUFFIXES = ("m_s", "rad_s", "cm3", "mm", "m2", "m", "s", "rad", "deg")
"""Unit suffixes of field names, longest match first (``_m_s`` before ``_s``)."""

_UNIT_WORDS = re.compile(
    r"\b(metres?|meters?|millimetres?|millimeters?|centimetres?|seconds?|radians?|degrees?|m/s|mm|cm)\b",
    re.IGNORECASE,
)
_NOT_THE_FIELDS = re.compile(
    r"\bper\s+(square\s+|unit\s+of\s+)?\w+|(\b(a|an|one)|\d)\s*(?=[a-z/]+\b)[a-z/]+", re.IGNORECASE
)
"""What a weight is per ("per metre") and quantities given as examples ("3 cm", "a degree")."""


def name_suffix(name: str) -> str | None:
    """The unit suffix that ``name`` ends in, or None."""
    return next((s for s in SUFFIXES if name.endswith("_" + s)), None)


def annotated_unit(hint: Any) -> str | None:
    """The :class:`Unit` suffix an annotation carries (itself or inside a tuple / optional), or None."""
    for meta in getattr(hint, "__metadata__", ()):
        if isinstance(meta, Unit):
            return meta.suffix
    units = {u for arg in typing.get_args(hint) if (u := annotated_unit(arg)) is not None}
    return units.pop() if len(units) == 1 else None


def field_docstrings(cls: type) -> dict[str, str]:
    """The attribute docstrings (the string right after a field) of a dataclass, from its source."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body if isinstance(tree.body[0], ast.ClassDef) else []
    docs: dict[str, str] = {}
    for stmt, nxt in itertools.pairwise(body):
        if (
            isinstance(stmt, ast.AnnAssign)
            and isinstance(stmt.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[stmt.target.id] = nxt.value.value
    return docs


def unit_violations(cls: type) -> list[str]:
    """Every field of dataclass ``cls`` that breaks the unit-suffix rule, as messages (empty: it follows it)."""
    hints = typing.get_type_hints(cls, include_extras=True)
    docs = field_docstrings(cls)
    problems = []
    for f in dataclasses.fields(cls):
        suffix, unit = name_suffix(f.name), annotated_unit(hints[f.name])
        where = f"{cls.__qualname__}.{f.name}"
        if suffix != unit:
            problems.append(f"{where}: name suffix {suffix!r} but annotated unit {unit!r}")
        elif unit is None:
            stated = _UNIT_WORDS.search(_NOT_THE_FIELDS.sub("", docs.get(f.name, "")))
            if stated:
                problems.append(f"{where}: dimensionless by name but its docstring states {stated.group(0)!r}")
    return problems


def config_classes(*roots: type) -> list[type]:
    """The dataclasses reachable from ``roots`` through their fields' types (the roots included)."""
    seen: list[type] = []
    todo = list(roots)
    while todo:
        cls = todo.pop()
        if cls in seen:
            continue
        seen.append(cls)
        for hint in typing.get_type_hints(cls).values():
            todo.extend(
                t for t in (hint, *typing.get_args(hint)) if isinstance(t, type) and dataclasses.is_dataclass(t)
            )
    return seen
