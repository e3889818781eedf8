"""The offline rule parser (backend ``rules``): tabletop rearrangement language → locate() program.

Pipeline: tokens → segments (split at "then", ".", ";" always, and at "and" / ","
when both sides parse) → per segment: politeness and the verb stripped, the
destination found (the earliest position where the rest reads as a relation +
reference, or as a region of a support, and the words before it read as one or
more noun phrases) → clauses → program text, with pronouns ("it", "them"),
"the green one", "the other one" and repeated mentions resolved to variables.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, field

from favor.errors import FavorError
from favor.grounding import lexicon as lx
from favor.grounding.llm import LLM, GroundingSettings, register_llm
from favor.grounding.phrase import NounPhrase, match_at, match_pair_at, parse_np, parse_region, split_pair
from favor.grounding.program import quote
from favor.schemas.scene import Scene

MAX_TOKENS = 160
_FORCED = (
    ("and", "then"),
    (",", "then"),
    ("then",),
    ("after", "that"),
    ("afterwards",),
    ("after", "this"),
    ("and", "finally"),
    ("finally",),
    ("lastly",),
    ("and", "also"),
    ("also",),
    ("next", ","),
    ("and", "next"),
)


@dataclass
class Destination:
    relation: str
    ref: NounPhrase | None = None
    region: str | None = None
    second: NounPhrase | None = None
    """The second reference of ``between``."""
    part: str | None = None
    """A named part of the reference ("back compartment", "top shelf")."""


@dataclass
class Clause:
    objects: list[NounPhrase]
    dest: Destination | None
    verb: tuple[str, ...] | None = None
    pick_reading: list[NounPhrase] | None = None
    """For a pick-up verb: the whole clause read as the object ("pick up the bowl on the box"), used when
    the next clause puts "it" somewhere."""


PICK_UP_VERBS = frozenset({"pick", "grab", "lift", "take", "get", "hold", "seize", "collect", "fetch"})


def _invalid(detail: str) -> FavorError:
    return FavorError("invalid-instruction", detail, 422, "Invalid instruction")


def _strip_edges(toks: list[str]) -> tuple[list[str], tuple[str, ...] | None]:
    """Remove politeness at both ends and the leading verb; returns (tokens, verb)."""
    changed = True
    verb: tuple[str, ...] | None = None
    while changed:
        changed = False
        while toks and toks[-1] in (",", "and"):
            toks = toks[:-1]
        while toks and toks[0] in (",",):
            toks = toks[1:]
        p = match_at(toks, 0, lx.POLITE_PREFIXES)
        if p and len(p) < len(toks):
            toks = toks[len(p) :]
            changed = True
        for s in lx.POLITE_SUFFIXES:
            if len(s) < len(toks) and tuple(toks[-len(s) :]) == s:
                toks = toks[: -len(s)]
                changed = True
                break
        if verb is None:
            v = match_at(toks, 0, lx.VERBS)
            if v and len(v) < len(toks):
                verb = v
                toks = toks[len(v) :]
                changed = True
                while toks and toks[0] in lx.PARTICLES:
                    toks = toks[1:]
    return toks, verb


def _strip_linking(toks: list[str]) -> list[str]:
    changed = True
    while changed and toks:
        changed = False
        for s in lx.LINKING_SUFFIXES:
            if len(s) < len(toks) and tuple(toks[-len(s) :]) == s and toks[-len(s) - 1] not in lx.DETERMINERS:
                toks = toks[: -len(s)]
                changed = True
                break
        while toks and toks[-1] in (",", "and"):
            toks = toks[:-1]
            changed = True
    return toks


def _objects(toks: list[str]) -> list[NounPhrase] | None:
    """One noun phrase or a coordination of them ("both the mug and the apple")."""
    toks = _strip_linking(toks)
    if not toks:
        return None
    if any(t in ("between", "among", "amongst") for t in toks):
        whole = parse_np(toks)
        if whole is not None and whole.between is not None:
            return [whole]  # "the bowl between the plate and the ramekin" is one object
    both = toks[:1] == ["both"] and "and" in toks
    if both:
        toks = toks[1:]
    parts: list[list[str]] = [[]]
    for t in toks:
        if t in ("and", ","):
            if parts[-1]:
                parts.append([])
        else:
            parts[-1].append(t)
    parts = _merge_attributes([p for p in parts if p])
    if both and len(parts) < 2:
        return None
    nps = [parse_np(p) for p in parts if p]
    if not nps or any(n is None for n in nps):
        return None
    if len(nps) > 1 and any(n.post for n in nps[:-1] if n is not None):
        return None  # "the mug on the plate and the apple …": the "on" is a destination, split the clause
    return [n for n in nps if n is not None]


def _attribute_only(tokens: list[str]) -> bool:
    """ "yellow", "the yellow", "light blue": attributes with no noun (the first half of "yellow and white mug")."""
    words = [t for t in tokens if t not in lx.DETERMINERS]
    return bool(words) and all(
        t in lx.COLOR_WORDS or t in lx.COLOR_CANON or t in lx.COLOR_SHADES or t in lx.MATERIALS for t in words
    )


def _merge_attributes(parts: list[list[str]]) -> list[list[str]]:
    """Join "the yellow" + "white mug" into "the yellow and white mug": one object with two colours.

    A part with no noun joins the next when that has no article of its own; "the red" + "the blue
    mug" is the red mug and the blue mug.  A colour that is also a noun ("the orange") stays an
    object unless the next part starts with a colour ("the orange and white mug").
    """
    out: list[list[str]] = []
    k = 0
    while k < len(parts):
        cur = parts[k]
        while _attribute_only(cur) and k + 1 < len(parts) and parts[k + 1][0] not in lx.DETERMINERS:
            if _noun_colour(cur) and not _attribute_word(parts[k + 1][0]):
                break
            k += 1
            cur = [*cur, "and", *parts[k]]
        if _attribute_only(cur) and not _noun_colour(cur) and k + 1 < len(parts) and not _attribute_only(parts[k + 1]):
            cur = [*cur, parts[k + 1][-1]]  # "the red and the blue mug": the red mug and the blue mug
        out.append(cur)
        k += 1
    return out


def _attribute_word(t: str) -> bool:
    return t in lx.COLOR_WORDS or t in lx.COLOR_CANON or t in lx.COLOR_SHADES or t in lx.MATERIALS


def _noun_colour(tokens: list[str]) -> bool:
    """ "the orange", "lime": a colour word alone that also names a thing."""
    words = [t for t in tokens if t not in lx.DETERMINERS]
    return len(words) == 1 and words[0] in lx.COLOR_NOUNS


def _part_position_first(toks: list[str], kinds: dict[str, str]) -> list[str]:
    """ "the drawer closest to me", "the compartment that is furthest from you", "the shelf on the left
    of the rack" → "the near drawer", "the far compartment", "the left shelf of the rack": a position
    after the part word moves before it."""
    from favor.grounding.phrase import _spatial_post

    for j, t in enumerate(toks):
        if lx.lemma(t) not in kinds or j == 0:
            continue
        k = j + 1
        while k < len(toks) and toks[k] in ("that", "which", "is", "'s", "sits", "lies"):
            k += 1
        post = _spatial_post(toks[k:])
        if post is None or (k + post[1] < len(toks) and toks[k + post[1]] != "of"):
            return list(toks)
        word, n = post
        return [*toks[:j], word, t, *toks[k + n :]]
    return list(toks)


def _part_destination(relation: str, ref_toks: list[str]) -> Destination | None:
    """ "in the back compartment of the caddy", "on the top shelf", "in the caddy's left compartment"."""
    from favor.grounding.parts import PART_KINDS, VERTICAL_WORDS

    toks = _part_position_first(ref_toks, PART_KINDS)
    owner: list[str] | None = None
    if "of" in toks:
        j = toks.index("of")
        head, owner = toks[:j], toks[j + 1 :]
    else:
        head = toks
    words = [t for t in head if t not in lx.DETERMINERS]
    if not words or lx.lemma(words[-1]) not in PART_KINDS or parse_np(head) is None:
        return None
    position = set(lx.SPATIAL_WORDS) | set(VERTICAL_WORDS) | set(lx.ORDINALS) | {"one"}
    lead = [w for w in words[:-1] if w not in position and w not in lx.STOPWORDS]
    if owner is None and not any(w in position for w in words[:-1]):
        return None  # "the shelf", "the wall shelf": the object itself
    if owner is None and lead and not any(w in lx.COLOR_WORDS or w in lx.MATERIALS for w in lead):
        owner = ["the", *lead]  # "the caddy's left compartment" → owner "the caddy"
        words = [*[w for w in words[:-1] if w not in lead], words[-1]]
    part = " ".join(words)
    owner_np = parse_np(owner) if owner else parse_np(["the", words[-1]])
    if owner_np is None or owner_np.quantity != "one" or owner_np.self_ref:
        return None
    return Destination("in" if relation in ("in", "to") else relation, owner_np, None, part=part)


def _region_tail(ref: list[str]) -> tuple[str, list[str]] | None:
    """ "the table left side" → ("left", ["the", "table"])."""
    for k in range(1, len(ref)):
        reg = parse_region(["the", *ref[k:]])
        if reg and reg.support is None and ref[k] in lx.REGION_WORDS:
            return reg.region, ref[:k]
    return None


def _destination(toks: list[str], i: int) -> Destination | None:
    rest = toks[i:]
    pair = match_pair_at(rest, 0, lx.RELATION_PHRASES)
    if pair and len(pair[0]) >= 3:
        return _relation_dest(pair[1], rest[len(pair[0]) :])
    reg = parse_region(rest)
    if reg is not None and (match_at(rest, 0, lx.REGION_PREPOSITIONS) or i == 0 or rest[0] == "the"):
        if reg.support is None:
            return Destination("at", None, reg.region)
        sup = parse_np(reg.support)
        if sup is not None and not sup.self_ref:
            return Destination("at", sup, reg.region)
    if pair:
        return _relation_dest(pair[1], rest[len(pair[0]) :])
    return None


def _relation_dest(relation: str, ref_toks: list[str]) -> Destination | None:
    if not ref_toks:
        return None
    if relation in lx.UNSUPPORTED_RELATIONS:
        return Destination(relation)
    if relation == "between":
        pair = split_pair(ref_toks, depth=0)
        if pair is None or any(p.self_ref or p.qualifiers for p in pair):
            return None
        return Destination("between", pair[0], second=pair[1])
    if relation in ("on", "in", "to") and (part := _part_destination(relation, ref_toks)) is not None:
        return part
    if relation in ("on", "in", "to") and (tail := _region_tail(ref_toks)):
        sup = parse_np(tail[1])
        if sup is not None and sup.head:
            return Destination("at", sup, tail[0])
    ref = parse_np(ref_toks)
    if ref is None or (ref.quantity != "one" and ref.pronoun is None):
        return None
    side = [(k, q) for k, q in ref.qualifiers if k in ("next_to", "left_of", "right_of", "in_front_of", "behind")]
    if relation in ("on", "to") and len(side) == 1 and ref.head in lx.MAIN_SUPPORT_WORDS | lx.SURFACE_WORDS:
        return Destination(side[0][0], side[0][1])  # "on the table next to the apple" → next to the apple
    if ref.self_ref:
        region = {"left_of": "left", "right_of": "right", "behind": "back"}.get(relation, "front")
        if relation in ("on", "in", "under", "between"):
            return None
        return Destination("at", None, region)
    return Destination(relation, ref)


def parse_segment(toks: list[str]) -> Clause | None:
    """One clause, or None when the tokens are not one."""
    toks, verb = _strip_edges(list(toks))
    if not toks:
        return None
    if verb and verb[0] in ("hand", "bring", "give", "pass", "get", "fetch") and toks[0] in lx.SELF_WORDS:
        objs = _objects(toks[1:]) if len(toks) > 1 else None
        return Clause(objs, Destination("at", None, "front"), verb) if objs else None  # "bring me the mug"
    first: Clause | None = None
    for i in range(1, len(toks)):
        dest = _destination(toks, i)
        if dest is None:
            continue
        objs = _objects(toks[:i])
        if objs and verb and verb[0] == "stack" and any(k == "on" for o in objs for k, _ in o.qualifiers):
            continue  # "stack X on Y and place them …": the first "on" is where X goes
        if objs:
            pick = _objects(toks) if verb and verb[0] in PICK_UP_VERBS else None
            clause = Clause(objs, dest, verb, pick)
            if first is None and (dest.ref is None or not dest.ref.post):
                return clause
            if first is not None and dest.ref is not None and not dest.ref.post:
                return clause
            first = first or clause
            # "put the bowl in the middle of the table on the stove": the place describes the bowl
            # when the rest also reads as object + destination
    if first is not None:
        return first
    objs = _objects(toks)
    if objs and (verb is None or verb[0] in lx.PICK_VERBS):
        return Clause(objs, None, verb)  # "pick up the mug" — the next clause says where it goes
    return None


def _chunks(tokens: list[str]) -> list[list[str]]:
    out: list[list[str]] = [[]]
    i = 0
    while i < len(tokens):
        if tokens[i] in lx.BOUNDARY_PUNCT:
            out.append([])
            i += 1
            continue
        f = match_at(tokens, i, _FORCED)
        if f and not (f == ("next", ",") and i + 1 < len(tokens) and tokens[i + 1] == "to"):
            out.append([])
            i += len(f)
            continue
        out[-1].append(tokens[i])
        i += 1
    return [c for c in out if c]


def _segment(chunk: list[str], final: bool) -> list[Clause] | None:
    """Split a chunk at the fewest "and" / "," so that every part is a clause."""
    cuts = [i for i, t in enumerate(chunk) if t in ("and", ",")][:10]
    for n in range(len(cuts) + 1):
        for chosen in itertools.combinations(cuts, n):
            bounds = [-1, *chosen, len(chunk)]
            parts = [chunk[a + 1 : b] for a, b in itertools.pairwise(bounds)]
            clauses = [parse_segment(p) for p in parts]
            if all(c is not None for c in clauses):
                _pick_up_readings(clauses)  # type: ignore[arg-type]
                if _consistent(clauses, final):  # type: ignore[arg-type]
                    return clauses  # type: ignore[return-value]
    return None


def _pick_up_readings(clauses: list[Clause]) -> None:
    """ "pick up the bowl on the cookie box and put it on the plate": the first clause only picks up."""
    for k, c in enumerate(clauses[:-1]):
        nxt = clauses[k + 1]
        if c.pick_reading and c.dest is not None and nxt.dest is not None and any(o.pronoun for o in nxt.objects):
            c.objects, c.dest, c.pick_reading = c.pick_reading, None, None


def _consistent(clauses: list[Clause], final: bool = True) -> bool:
    """A clause without destination must be picked up by a pronoun in the next clause."""
    for k, c in enumerate(clauses):
        if c.dest is None:
            nxt = clauses[k + 1] if k + 1 < len(clauses) else None
            if nxt is None:
                if final:
                    return False
                continue  # "grab the bottle, then put it …": the next chunk decides
            if nxt.dest is None or not any(o.pronoun for o in nxt.objects):
                return False
    return True


def parse_instruction(text: str) -> list[Clause]:
    tokens = lx.tokenize(text)
    if not [t for t in tokens if t not in lx.BOUNDARY_PUNCT and t != ","]:
        raise _invalid("the instruction is empty")
    if len(tokens) > MAX_TOKENS:
        raise _invalid(f"the instruction is longer than {MAX_TOKENS} words")
    clauses: list[Clause] = []
    chunks = _chunks(tokens)
    for k, chunk in enumerate(chunks):
        parsed = _segment(chunk, final=k == len(chunks) - 1)
        if parsed is None:
            if _strip_edges(chunk)[0] == [] or all(t in lx.STOPWORDS for t in chunk):
                continue  # "thanks!", "okay."
            raise _invalid(_why(chunk))
        clauses.extend(parsed)
    if not clauses:
        raise _invalid(
            f"'{text.strip()[:80]}' asks for no rearrangement: say what to move and where, "
            "e.g. 'put the mug on the plate'"
        )
    _pick_up_readings(clauses)
    if not _consistent(clauses):
        raise _invalid("the instruction says what to pick up but not where to put it")
    for c in clauses:
        if c.dest and c.dest.relation in lx.UNSUPPORTED_RELATIONS:
            raise FavorError(
                "placement-infeasible", lx.UNSUPPORTED_RELATIONS[c.dest.relation], 422, "Placement infeasible"
            )
    return clauses


def _why(chunk: list[str]) -> str:
    toks, _ = _strip_edges(list(chunk))
    text = " ".join(chunk)
    if not any(match_pair_at(toks, i, lx.RELATION_PHRASES) or parse_region(toks[i:]) for i in range(len(toks))):
        return (
            f"'{text}' says no destination: name where the object should go (on, in, next to, left of, "
            "right of, in front of, behind, or a region such as 'the left side of the table')"
        )
    return (
        f"could not understand '{text}': expected '<verb> <object> <relation> <reference>', "
        "e.g. 'put the mug on the plate'"
    )


@dataclass
class _Emitter:
    lines: list[str] = field(default_factory=list)
    mentions: list[tuple[NounPhrase, str]] = field(default_factory=list)
    names: set[str] = field(default_factory=set)
    last_objects: list[str] = field(default_factory=list)
    last_moved: list[str] = field(default_factory=list)
    stacked: dict[str, str] = field(default_factory=dict)
    """var → the var an earlier clause put it on / in ("stack the left bowl on the right bowl")."""

    def _name(self, np: NounPhrase) -> str:
        base = re.sub(r"[^a-z0-9_]", "", (np.head or "obj").replace(" ", "_")) or "obj"
        if base[0].isdigit() or base in ("locate", "locate_all", "place", "on", "inside", "at", "behind", "between"):
            base = "obj_" + base
        name, k = base, 2
        while name in self.names:
            name, k = f"{base}_{k}", k + 1
        self.names.add(name)
        return name

    def var(self, np: NounPhrase, exclude_vars: list[str], reference: bool = False) -> str:
        if np.pronoun:
            # an object pronoun points at what the previous clause handled ("pick up X and put it …");
            # a reference pronoun at the object moved last ("… and the spoon next to it")
            recent = self.last_moved if reference else self.last_objects
            if np.quantity != "one" and not reference:
                # "stack the left bowl on the right bowl and place them in the tray": them = the stack
                bases = [self.stacked[v] for v in recent if v in self.stacked]
                recent = [*recent, *(b for b in bases if b not in recent)]
            candidates = [v for v in recent if v not in exclude_vars] or [
                v for _, v in self.mentions if v not in exclude_vars
            ][-1:]
            if not candidates:
                raise _invalid(f"'{np.text}' refers to nothing mentioned before")
            return candidates[-1] if np.quantity == "one" or len(candidates) == 1 else self._group(candidates)
        if np.head is None:  # "the green one", "the other one": the kind of the last thing named
            by_var = {v: prev for prev, v in self.mentions}
            previous = [by_var[v] for v in self.last_objects if v in by_var and not reference]
            for prev in [*reversed(previous), *(p for p, _ in reversed(self.mentions))]:
                if prev.head:
                    np.head = prev.head
                    np.text = np.text.replace("ones", prev.head + "s").replace("one", prev.head)
                    break
            if np.other and np.head and np.head not in np.text:
                np.text = f"{np.text} {np.head}"
        if not np.other:
            for prev, v in reversed(self.mentions):
                if prev.text == np.text or (
                    np.bare and np.quantity == "one" and prev.head == np.head and prev.quantity == "one"
                ):
                    return v
        excluded = [v for prev, v in self.mentions if np.other and prev.head == np.head]
        name = self._name(np)
        phrase = _phrase_text(np)
        fn = "locate_all" if np.quantity != "one" else "locate"
        ex = f", exclude=[{', '.join(excluded)}]" if excluded else ""
        self.lines.append(f"{name} = {fn}({quote(phrase)}{ex})")
        self.mentions.append((np, name))
        return name

    def _group(self, variables: list[str]) -> str:
        # a pronoun for several objects: place them one by one
        return ",".join(variables)


def _phrase_text(np: NounPhrase) -> str:
    words = np.text.split()
    while words and words[0] in ("the", "a", "an", "this", "that", "my", "your"):
        words = words[1:]
    return " ".join(words) or (np.head or "object")


_CONTAINER = lx.CONTAINER_WORDS


def to_program(clauses: list[Clause]) -> str:
    em = _Emitter()
    for clause in clauses:
        obj_vars: list[str] = []
        for np in clause.objects:
            v = em.var(np, [])
            obj_vars.extend(x for x in v.split(",") if x not in obj_vars)
        em.last_objects = obj_vars
        if clause.dest is None:
            continue
        d = clause.dest
        ref_var = em.var(d.ref, obj_vars, reference=True) if d.ref is not None else None
        if ref_var and "," in ref_var:
            raise _invalid("a relation needs exactly one reference object")
        second_var = em.var(d.second, [*obj_vars, ref_var or ""], reference=True) if d.second is not None else None
        if second_var and "," in second_var:
            raise _invalid("'between' needs exactly two reference objects")
        if second_var is not None and second_var == ref_var:
            raise FavorError(
                "placement-infeasible", "'between' needs two different objects", 422, "Placement infeasible"
            )
        # a stacked object moves with its base: "... and place them in the tray" moves the base only
        movers = [v for v in obj_vars if not (len(obj_vars) > 1 and em.stacked.get(v) in obj_vars)]
        relation = d.relation
        if relation == "to":
            relation = "in" if d.ref is not None and d.ref.head in _CONTAINER else "on"
        for ov in movers:
            if ov in (ref_var, second_var):
                raise FavorError(
                    "placement-infeasible", "an object cannot be placed relative to itself", 422, "Placement infeasible"
                )
            if relation == "at":
                target = f"{ref_var}, {quote(d.region or 'center')}" if ref_var else quote(d.region or "center")
                em.lines.append(f"place({ov}, at({target}))")
            elif relation == "between":
                em.lines.append(f"place({ov}, between({ref_var}, {second_var}))")
            else:
                fn = "inside" if relation == "in" else relation
                part = f", {quote(d.part)}" if d.part and relation in ("on", "in") else ""
                em.lines.append(f"place({ov}, {fn}({ref_var}{part}))")
            em.stacked.pop(ov, None)
            if relation in ("on", "in") and ref_var:
                em.stacked[ov] = ref_var
        em.last_moved = obj_vars
    return "\n".join(em.lines)


@register_llm("rules")
class RulesLLM(LLM):
    """Offline parser; deterministic, no model files."""

    name = "rules"

    def __init__(self, settings: GroundingSettings | None = None) -> None:
        self.settings = settings

    def write_program(self, instruction: str, scene: Scene) -> str:
        return to_program(parse_instruction(instruction))
