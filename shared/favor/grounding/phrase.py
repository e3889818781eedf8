"""Noun phrases and region phrases of tabletop language, parsed from tokens.

A noun phrase names one object (or a group): determiners and quantifiers,
attributes before the head noun (colour, material, size, spatial words), the
head noun itself, and qualifiers after it ("on the left", "near the plate",
"that is red").  :func:`parse_np` returns ``None`` for token runs that are not
a noun phrase (they contain a verb, a destination preposition, a
conjunction), which the rule parser uses to find where the object ends and
the destination begins.

A region phrase names part of a support: "on the left side of the table",
"in the centre", "at the front edge", "in the back right corner".
"""

from __future__ import annotations

from dataclasses import dataclass, field

from favor.grounding import lexicon as lx

# Tokens a noun phrase never contains (outside the qualifier phrases that use them).
_NP_BLOCKERS = frozenset(
    {
        "and",
        ",",
        "then",
        "onto",
        "into",
        "toward",
        "towards",
        "so",
        "put",
        "place",
        "move",
        "bring",
        "carry",
        "transfer",
        "relocate",
        "grab",
        "pick",
        "lift",
        "fetch",
        "take",
        "drop",
        "push",
        "slide",
        "please",
        "should",
        "must",
        "will",
        "would",
        "could",
        "goes",
        "go",
        "belongs",
        "ends",
        "end",
        "under",
        "between",
        "beneath",
        "underneath",
        "below",
        "above",
        "upon",
        "atop",
    }
    | lx.BOUNDARY_PUNCT
)
# Verbs that can also be nouns ("the stand"): they only block a phrase they start ("be on the plate").
_VERB_STARTS = frozenset(
    {
        "be",
        "is",
        "are",
        "was",
        "were",
        "been",
        "being",
        "stand",
        "sit",
        "rest",
        "end",
        "stay",
        "land",
        "lie",
        "sits",
        "stands",
        "rests",
        "stays",
        "lies",
        "get",
        "gets",
        "make",
    }
)
_RELATIVE = (
    ("that", "is"),
    ("which", "is"),
    ("that", "are"),
    ("which", "are"),
    ("that",),
    ("which",),
    ("who", "is"),
    ("currently",),
    ("sitting",),
    ("standing",),
    ("lying",),
    ("resting",),
    ("located",),
    ("placed",),
    ("positioned",),
)
# Words a relative clause may contain that say nothing ("the mug that is very red", "made of glass").
_POST_FILLER = frozenset(
    {
        "very",
        "really",
        "quite",
        "made",
        "coloured",
        "colored",
        "color",
        "colour",
        "one",
        "kind",
        "sort",
        "bit",
        "little",
        "of",
        "mostly",
        "all",
        "looking",
        "ish",
    }
)
_COLOUR_TALK = frozenset(lx.COLOR_WORDS) | frozenset(lx.COLOR_CANON) | {"colour", "color"} | lx.COLOR_SHADES
_TRAILING_FILLER = frozenset({"there", "here", "please", "now", "again", "too", "over"})
_SELF_PHRASES = {("me",), ("you",), ("yourself",), ("us",), ("myself",), ("the", "person"), ("the", "user")}


_DANGLING = frozenset({"at", "on", "in", "to", "of", "from", "with", "by", "near", "into", "onto", "between"})


@dataclass
class NounPhrase:
    """What a noun phrase asks for; words are lemmas."""

    text: str
    head: str | None = None
    """Head noun (lemma), or None for "the red one", "it"."""
    words: list[str] = field(default_factory=list)
    """Other content words before the head ("wine" in "wine bottle")."""
    colors: list[str] = field(default_factory=list)
    materials: list[str] = field(default_factory=list)
    sizes: list[tuple[str, int]] = field(default_factory=list)
    spatial: list[str] = field(default_factory=list)
    qualifiers: list[tuple[str, NounPhrase]] = field(default_factory=list)
    other: bool = False
    quantity: str = "one"
    """``one``, ``both`` (exactly two) or ``all``."""
    pronoun: str | None = None
    self_ref: bool = False
    ordinal: int | None = None
    post: bool = False
    """Whether words follow the head ("the mug on the left", "the cup that is red")."""
    between: tuple[NounPhrase, NounPhrase] | None = None
    """ "the bowl between the plate and the ramekin": the two objects it stands between."""

    @property
    def bare(self) -> bool:
        """Only a head noun: "the mug"."""
        return not (
            self.words
            or self.colors
            or self.materials
            or self.sizes
            or self.spatial
            or self.qualifiers
            or self.other
            or self.ordinal is not None
        )


def match_at(tokens: list[str], i: int, phrases: tuple[tuple[str, ...], ...]) -> tuple[str, ...] | None:
    """The longest phrase of ``phrases`` (sorted longest first) starting at ``tokens[i]``."""
    for p in phrases:
        if tuple(tokens[i : i + len(p)]) == p:
            return p
    return None


def match_pair_at(
    tokens: list[str], i: int, pairs: tuple[tuple[tuple[str, ...], str], ...]
) -> tuple[tuple[str, ...], str] | None:
    """Like :func:`match_at` over ``(phrase, label)`` pairs; returns the pair."""
    for p, label in pairs:
        if tuple(tokens[i : i + len(p)]) == p:
            return p, label
    return None


def _strip_front(tokens: list[str], np: NounPhrase) -> list[str]:
    changed = True
    while changed and tokens:
        changed = False
        t = tokens[0]
        if t in ("both", "all", "each", "every") and len(tokens) > 1:
            np.quantity = "both" if t == "both" else "all"
            tokens = tokens[1:]
            changed = True
        elif t in ("of",) and np.quantity != "one":
            tokens = tokens[1:]
            changed = True
        elif t in ("one", "any") and len(tokens) > 2 and tokens[1] == "of":
            tokens = tokens[2:]
            changed = True
        elif t == "two" and len(tokens) > 1:
            np.quantity = "both"
            tokens = tokens[1:]
            changed = True
        elif t in lx.DETERMINERS and len(tokens) > 1:
            tokens = tokens[1:]
            changed = True
    return tokens


def _spatial_post(tokens: list[str]) -> tuple[str, int] | None:
    """ "on the left", "to your right", "in the middle", "at the front", "closest to me" → (word, length)."""
    i = 0
    if i < len(tokens) and tokens[i] in (
        "on",
        "to",
        "in",
        "at",
        "towards",
        "toward",
        "over",
        "nearest",
        "closest",
        "farthest",
        "furthest",
        "near",
        "far",
        "close",
    ):
        first = tokens[i]
        i += 1
        if first in ("nearest", "closest", "near", "close") or first in ("farthest", "furthest", "far"):
            word = "near" if first in ("nearest", "closest", "near", "close") else "far"
            rest = tokens[i:]
            for self_p in (
                ("to", "me"),
                ("to", "you"),
                ("me",),
                ("you",),
                ("from", "me"),
                ("from", "you"),
                ("to", "us"),
                ("to", "the", "person"),
            ):
                if tuple(rest[: len(self_p)]) == self_p:
                    return word, i + len(self_p)
            return None
        while i < len(tokens) and tokens[i] in ("the", "your", "my", "its", "far", "very"):
            i += 1
        if i < len(tokens) and tokens[i] in lx.SPATIAL_WORDS:
            word = lx.SPATIAL_WORDS[tokens[i]]
            i += 1
            while i < len(tokens) and tokens[i] in ("side", "hand", "one", "end", "part"):
                i += 1
            if i < len(tokens) and tokens[i] == "of":
                return None  # "on the left of the plate" is a locative qualifier, not a bare spatial word
            return word, i
    return None


_GENERIC_HEADS = {
    "one": False,
    "ones": True,
    "thing": False,
    "things": True,
    "object": False,
    "objects": True,
    "item": False,
    "items": True,
}
"""Nouns that name no kind ("the one nearest to me", "the thing on the left"), → plural."""


def _attribute(t: str) -> bool:
    """A colour or material word: "yellow and white mug" coordinates attributes of one object."""
    return t in lx.COLOR_WORDS or t in lx.COLOR_CANON or t in lx.MATERIALS


def parse_np(tokens: list[str], depth: int = 0) -> NounPhrase | None:
    """Parse one noun phrase; ``None`` if the tokens are not one."""
    np = NounPhrase(text=" ".join(tokens))
    toks = [t for t in tokens]
    while toks and toks[-1] in _TRAILING_FILLER:
        toks = toks[:-1]
    if tuple(toks) in _SELF_PHRASES:
        np.self_ref = True
        return np
    first = toks[0] if toks else ""
    if toks and toks[-1] in _DANGLING:
        return None  # "the bowl at": a preposition needs its object
    toks = _strip_front(toks, np)
    if not toks:
        return None
    if len(toks) == 1 and toks[0] in lx.OBJECT_PRONOUNS:
        np.pronoun = toks[0]
        if toks[0] in ("them", "they", "these", "those"):
            np.quantity = "all"
        return np
    # find where the qualifiers start (never at position 0)
    q = len(toks)
    for i in range(1, len(toks)):
        if (
            match_pair_at(toks, i, lx.LOCATIVE_QUALIFIERS)
            or toks[i] in ("that", "which", "who", "of", "between", "among", "amongst")
            or (toks[i] in ("sitting", "standing", "lying", "resting", "located", "currently", "placed"))
            or _spatial_post(toks[i:])
        ):
            q = i
            break
    pre, post = toks[:q], toks[q:]
    pre = [t for k, t in enumerate(pre) if not (t == "and" and 0 < k < len(pre) - 1 and _attribute(pre[k - 1]))]
    if any(t in _NP_BLOCKERS for t in pre) or first in _VERB_STARTS:
        return None
    if not _parse_pre(pre, np):
        return None
    if post and not _parse_post(post, np, depth):
        return None
    np.post = bool(post)
    return np


def _parse_pre(pre: list[str], np: NounPhrase) -> bool:
    content: list[str] = []
    for k, t in enumerate(pre):
        last = k == len(pre) - 1
        if t in lx.OTHER_WORDS:
            np.other = True
        elif t in lx.ORDINALS and not last:
            np.ordinal = lx.ORDINALS[t]
        elif t in lx.COLOR_CANON:
            np.colors.append(lx.COLOR_CANON[t])
        elif t in lx.COLOR_WORDS and not (last and t in lx.COLOR_NOUNS):
            np.colors.append(t)
        elif t in lx.COLOR_SHADES and not last:
            continue
        elif t in lx.MATERIALS and not last:
            np.materials.append(lx.MATERIALS[t])
            content.append(t)  # also a word the description may contain ("glass jar")
        elif t in lx.SIZE_WORDS and not last:
            np.sizes.append(lx.SIZE_WORDS[t])
        elif t in lx.SPATIAL_WORDS and not last and t not in ("center", "centre"):
            np.spatial.append(lx.SPATIAL_WORDS[t])
        elif t in _GENERIC_HEADS:
            if not last:
                if t in ("one", "ones"):
                    return False
                continue  # "the object box": not a head here
            if _GENERIC_HEADS[t]:
                np.quantity = "all" if np.quantity == "one" else np.quantity
        elif t in lx.STOPWORDS or t in lx.DETERMINERS or t.isdigit():
            continue
        elif t in lx.SPATIAL_WORDS:
            np.spatial.append(lx.SPATIAL_WORDS[t])  # "the left" alone is a region, not an object
        else:
            content.append(t)
    if content:
        head_word = content[-1]
        np.head = lx.lemma(head_word)
        if lx.is_plural(head_word) and np.quantity == "one":
            np.quantity = "all"
        np.words = [lx.lemma(w) for w in content[:-1]]
    # a noun phrase needs a noun: "the red one" and "the other" are fine, "the left" is a region
    return bool(np.head) or (bool(pre) and pre[-1] in _GENERIC_HEADS) or (pre[-1:] == ["other"] and len(pre) >= 1)


def _parse_post(post: list[str], np: NounPhrase, depth: int) -> bool:
    i = 0
    while i < len(post):
        rest = post[i:]
        rel = match_at(rest, 0, _RELATIVE)
        if rel:
            i += len(rel)
            if i >= len(post):
                return False  # a dangling "that is"
            continue
        if rest[0] == "of":
            # "bottle of wine", "one of the two": the words after "of" describe the head
            tail = [t for t in rest[1:] if t not in lx.DETERMINERS and t not in ("two", "them", "those", "these")]
            if any(t in _NP_BLOCKERS for t in tail):
                return False
            if any(match_pair_at(tail, k, lx.LOCATIVE_QUALIFIERS) for k in range(len(tail))):
                return False
            for t in tail:
                if t in lx.COLOR_WORDS:
                    np.colors.append(t)
                elif np.head is None:
                    np.head = lx.lemma(t)
                else:
                    np.words.append(lx.lemma(t))
            return True
        sp = _spatial_post(rest)
        if sp:
            np.spatial.append(sp[0])
            i += sp[1]
            continue
        if depth == 0 and (pair := between_pair(rest)) is not None:
            np.between = pair  # "the bowl between the plate and the ramekin"
            return True
        if (words := region_qualifier(rest)) is not None:
            np.spatial.extend(words)  # "the bowl from the table center", "the mug at the middle of the table"
            return True
        loc_pair = match_pair_at(rest, 0, lx.LOCATIVE_QUALIFIERS)
        if loc_pair:
            loc, kind = loc_pair
            sub_tokens = rest[len(loc) :]
            if not sub_tokens or depth >= 1:
                return False
            if kind in ("nearest", "farthest") and sub_tokens and sub_tokens[0] in ("to", "from"):
                sub_tokens = sub_tokens[1:]
            if kind == "with" and all(t in _COLOUR_TALK or t in lx.DETERMINERS for t in sub_tokens):
                np.colors.extend(
                    lx.COLOR_CANON.get(t, t) for t in sub_tokens if t in _COLOUR_TALK and t not in ("colour", "color")
                )  # "the mug with the red colour"
                return True
            sub = parse_np(sub_tokens, depth + 1)
            if sub is None:
                return False
            if sub.self_ref:
                if kind in ("nearest", "next_to"):
                    np.spatial.append("near")
                elif kind == "farthest":
                    np.spatial.append("far")
                else:
                    return False
            elif kind == "with":
                np.words.extend([sub.head] if sub.head else [])
                np.words.extend(sub.words)
                np.colors.extend(sub.colors)
            else:
                np.qualifiers.append((kind, sub))
            return True
        # adjectives of a relative clause: "the mug that is red", "which is the biggest"
        word = rest[0]
        if word in lx.COLOR_WORDS or word in lx.COLOR_CANON:
            np.colors.append(lx.COLOR_CANON.get(word, word))
        elif word in lx.MATERIALS:
            np.materials.append(lx.MATERIALS[word])
            np.words.append(word)
        elif word in lx.SIZE_WORDS:
            np.sizes.append(lx.SIZE_WORDS[word])
        elif word in lx.SPATIAL_WORDS:
            np.spatial.append(lx.SPATIAL_WORDS[word])
        elif word in _POST_FILLER or word in lx.DETERMINERS:
            pass
        else:
            return False
        i += 1
    return True


_BETWEEN_LEAD = (("in", "between"), ("right", "between"), ("between",), ("among",), ("amongst",))


def split_pair(tokens: list[str], depth: int = 1) -> tuple[NounPhrase, NounPhrase] | None:
    """ "the plate and the ramekin" → two noun phrases (exactly two, each naming one object)."""
    cuts = [k for k, t in enumerate(tokens) if t == "and"]
    for k in cuts:
        a, b = parse_np(tokens[:k], depth), parse_np(tokens[k + 1 :], depth)
        if (
            a is not None
            and b is not None
            and a.quantity == b.quantity == "one"
            and (a.head or a.pronoun or a.colors)
            and (b.head or b.pronoun or b.colors)
        ):
            return a, b
    return None


def between_pair(tokens: list[str]) -> tuple[NounPhrase, NounPhrase] | None:
    """ "[in] between X and Y" → (X, Y)."""
    lead = match_at(tokens, 0, _BETWEEN_LEAD)
    if lead is None:
        return None
    return split_pair(tokens[len(lead) :])


_REGION_QUALIFIER_PREPS = frozenset({"on", "in", "at", "from", "off", "near", "towards", "toward", "by", "along"})
_REGION_SPATIAL = {"left": ["left"], "right": ["right"], "front": ["front"], "back": ["back"], "center": ["middle"]}


def region_spatial_words(region: str) -> list[str]:
    """A region name → the spatial words that pick the object standing there ("front_left" → front, left)."""
    out: list[str] = []
    for part in region.replace("_edge", "").split("_"):
        out.extend(_REGION_SPATIAL.get(part, []))
    return out


def region_qualifier(tokens: list[str]) -> list[str] | None:
    """ "from the table center", "at the middle of the table", "in the left part of the counter" → spatial words.

    Only for the table (or another main support / surface word) or no support at all: a region of a
    small object ("on the left side of the plate") stays a locative qualifier.
    """
    if not tokens or tokens[0] not in _REGION_QUALIFIER_PREPS or len(tokens) < 3:
        return None
    body = tokens[1:]
    reg = parse_region(body if body[0] in ("the", "your", "my") else ["the", *body])
    support: list[str] | None = None
    if reg is not None:
        support = reg.support
        region = reg.region
    else:
        k = next((k for k in range(1, len(body)) if body[k] in lx.REGION_WORDS), None)
        if k is None:
            return None
        tail = parse_region(["the", *body[k:]])
        if tail is None or tail.support is not None:
            return None
        region, support = tail.region, body[:k]
    if support is not None:
        sup = [t for t in support if t not in lx.DETERMINERS]
        if not sup or lx.lemma(sup[-1]) not in lx.MAIN_SUPPORT_WORDS | lx.SURFACE_WORDS:
            return None
    words = region_spatial_words(region)
    return words or None


@dataclass
class RegionPhrase:
    region: str
    support: list[str] | None
    """Tokens of the support's noun phrase ("the table"), or None for the object's current support."""


_REGION_LEAD = frozenset({"the", "your", "my", "its", "very", "far", "near", "other"})


def parse_region(tokens: list[str]) -> RegionPhrase | None:
    """Parse "[prep] the left side [of the table]" → region ``left`` on "the table"."""
    i = 0
    prep = match_at(tokens, 0, lx.REGION_PREPOSITIONS)
    if prep:
        i = len(prep)
    if i < len(tokens) and tokens[i] in ("the", "your", "my", "its"):
        i += 1
    dirs: list[str] = []
    kinds: list[str] = []
    start = i
    while i < len(tokens) and (tokens[i] in lx.REGION_WORDS or tokens[i] in lx.REGION_KINDS or tokens[i] == "most"):
        if tokens[i] in lx.REGION_WORDS:
            dirs.append(lx.REGION_WORDS[tokens[i]])
        elif tokens[i] in lx.REGION_KINDS:
            kinds.append(tokens[i])
        i += 1
    if i == start or (not prep and start == 0 and tokens[:1] != ["the"] and not dirs):
        return None
    region = _region_name(dirs, kinds)
    if region is None:
        return None
    support: list[str] | None = None
    rest = tokens[i:]
    if rest and rest[0] == "of":
        support = rest[1:]
        if not support:
            return None
    elif rest:
        return None
    return RegionPhrase(region, support)


def _region_name(dirs: list[str], kinds: list[str]) -> str | None:
    d = set(dirs)
    if "center" in d and len(d) > 1:
        d.discard("center")
    if {"left", "right"} <= d or {"front", "back"} <= d:
        return None
    edge = any(k in ("edge", "border", "rim") for k in kinds)
    corner = "corner" in kinds
    if not d:
        if corner:
            return "corner"
        if edge:
            return "edge"
        if "side" in kinds or "end" in kinds:
            return "side"
        return None
    if d == {"center"}:
        return "center"
    if len(d) == 2:
        fb = "front" if "front" in d else "back"
        lr = "left" if "left" in d else "right"
        return f"{fb}_{lr}"
    (one,) = d
    if corner:
        return f"corner_{one}"
    return f"{one}_edge" if edge else one
