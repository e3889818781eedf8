"""Noun phrase → scene objects: category, description, colour, material, synonyms, size, place.

Each object gets a score; the phrase's head noun must match (exactly, by a
synonym, a general word, or — when nothing matches by words — by text
embeddings), attributes add to it or rule an object out (a "blue mug" is not
the white one), and relative words (left/right/front/back, big/small, "near
the plate") compare the remaining candidates in the avatar's frame.

Scores (documented in docs/grounding.md): head 1.0 (category noun), 0.95
(another name word), 0.8 (synonym), 0.6 (general word), 0.5 (generic "thing" /
"one"); +0.3 per other matching word, −0.15 per unmatched one; +0.5 per
matching colour, +0.4 per matching material; up to +0.6 for each relative
word; +0.1 for a movable object when the phrase names what to move.  Two
candidates within :data:`AMBIGUITY_MARGIN` → ``ambiguous-reference``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Protocol

import numpy as np

from favor.errors import FavorError
from favor.grounding import lexicon as lx
from favor.grounding.parts import PART_KINDS
from favor.grounding.phrase import NounPhrase, parse_np
from favor.grounding.solids import Solid, World

AMBIGUITY_MARGIN = 0.1
EXTRA_COLOUR_PENALTY = 0.2
"""Per colour the object's words name that the phrase does not (best match instead of refusal)."""
SUPERLATIVE_BONUS = 0.15
"""For the candidate clearly furthest along a spatial word (3 cm ahead of the next)."""
BETWEEN_WEIGHT = 0.8
"""Up to this much for the candidate nearest the segment between the two references."""
REJECT = -1e9
RELATIVE_WEIGHT = 0.6
EMBEDDING_THRESHOLD = 0.55
EMBEDDING_MARGIN = 0.08


class Embedder(Protocol):
    def similarities(self, query: str, texts: list[str]) -> np.ndarray: ...


def _same_colour(colours: set[str]) -> set[str]:
    """Spellings of the same colour ("grey" ~ "gray", "gold" ~ "golden")."""
    out: set[str] = set()
    for group in ({"grey", "gray"}, {"gold", "golden"}, {"clear", "transparent"}):
        if colours & group:
            out |= group
    return out


def _words(text: str | None) -> list[str]:
    return [lx.lemma(t) for t in lx.tokenize(text or "") if t not in lx.BOUNDARY_PUNCT and t != ","]


def color_names(rgb: list[float]) -> set[str]:
    """Colour words that describe an RGB colour: the nearest prototypes (within 0.15 of the best)."""
    c = np.asarray(rgb[:3], dtype=np.float64)
    d = {
        name: float(np.linalg.norm(c - np.asarray(p)))
        for name, p in lx.COLOR_WORDS.items()
        if name not in ("clear", "transparent")
    }
    best = min(d.values())
    names = {n for n, v in d.items() if v <= best + 0.15 or v <= 0.2}
    if {"grey", "gray", "silver"} & names:
        names |= {"grey", "gray", "silver"}
    if "gold" in names or "golden" in names:
        names |= {"gold", "golden"}
    return names


@dataclass
class Profile:
    """The words an object answers to."""

    solid: Solid

    @cached_property
    def category(self) -> list[str]:
        return _words(self.solid.obj.category)

    @cached_property
    def description(self) -> list[str]:
        return _words(self.solid.obj.description)

    @cached_property
    def id_words(self) -> list[str]:
        return [w for w in _words(re.sub(r"\d+", " ", self.solid.id))]

    @cached_property
    def asset_words(self) -> set[str]:
        shape = self.solid.obj.shape
        if shape.type != "asset":
            return set()
        try:
            from favor.geometry.assets import asset_spec

            spec = asset_spec(shape.name)
        except (ImportError, KeyError):
            return set(_words(shape.name))
        return set(_words(spec.name)) | {w for s in spec.synonyms for w in _words(s)}

    @cached_property
    def description_head(self) -> str | None:
        """The noun a description ends with ("glossy magazine" → magazine, "jar with lid" → jar)."""
        words: list[str] = []
        for w in self.description:
            if w in ("with", "of", "for", "and", "from", "that", "which"):
                break
            words.append(w)
        nouns = [
            w
            for w in words
            if w not in lx.COLOR_WORDS and w not in lx.MATERIALS and w not in lx.SIZE_WORDS and w not in lx.STOPWORDS
        ]
        return nouns[-1] if nouns else None

    @cached_property
    def nouns(self) -> set[str]:
        """Words that can be the head noun: category, id, asset names, the description's noun."""
        head = {self.description_head} if self.description_head else set()
        return set(self.category) | set(self.id_words) | self.asset_words | head

    @cached_property
    def all_words(self) -> set[str]:
        return set(self.category) | set(self.description) | set(self.id_words) | self.asset_words

    @cached_property
    def colors(self) -> set[str] | None:
        named = {w for w in self.all_words if w in lx.COLOR_WORDS}
        if self.solid.obj.color is not None:
            named |= color_names(self.solid.obj.color)
        elif self.solid.obj.shape.type == "asset" and self.asset_words:
            try:
                from favor.geometry.assets import asset_spec

                named |= color_names(list(asset_spec(self.solid.obj.shape.name).color))
            except (ImportError, KeyError):
                pass
        if {"clear", "transparent", "glass"} & self.all_words:
            named |= {"clear", "transparent"}
        return named or None

    @cached_property
    def named_colors(self) -> set[str]:
        """Colour words the object's category, description or id says ("yellow and white" → both)."""
        return {lx.COLOR_CANON.get(w, w) for w in self.all_words if w in lx.COLOR_WORDS or w in lx.COLOR_CANON}

    @cached_property
    def materials(self) -> set[str]:
        return {lx.MATERIALS[w] for w in self.all_words if w in lx.MATERIALS}

    @cached_property
    def text(self) -> str:
        return " ".join(x for x in (self.solid.obj.description, self.solid.obj.category) if x)


@lru_cache(maxsize=1)
def known_nouns() -> frozenset[str]:
    """Every object noun of the lexicon and the asset library."""
    words: set[str] = set().union(*lx.SYNONYMS)
    words |= set(lx.HYPERNYMS) | {w for v in lx.HYPERNYMS.values() for w in v}
    words |= lx.CONTAINER_WORDS | lx.NON_OBJECTS | lx.MAIN_SUPPORT_WORDS | lx.SURFACE_WORDS
    try:
        from favor.geometry.assets import SPECS
    except ImportError:
        return frozenset(words)
    for name, spec in SPECS.items():
        words |= set(_words(name))
        words |= {_words(syn)[-1] for syn in spec.synonyms if _words(syn)}
    return frozenset(words)


def head_score(head: str, p: Profile, is_main_support: bool) -> float:
    cat_head = p.category[-1] if p.category else ""
    if head == cat_head:
        return 1.0
    if head in p.nouns:
        return 0.95
    syn = lx.synonyms_of(head)
    if cat_head in syn:
        return 0.8
    if syn & p.nouns:
        return 0.75
    if head in lx.HYPERNYMS and lx.HYPERNYMS[head] & (p.nouns | {w for n in p.nouns for w in lx.synonyms_of(n)}):
        return 0.6
    if head in lx.MAIN_SUPPORT_WORDS and is_main_support:
        return 0.7
    if head in p.all_words and head not in lx.COLOR_WORDS and head not in lx.MATERIALS:
        return 0.55  # a description word used as a noun: "the coffee" for a "paper coffee cup"
    if head in lx.GENERIC_NOUNS:
        return 0.5
    return 0.0


def not_found(detail: str) -> FavorError:
    return FavorError("object-not-found", detail, 422, "Object not found")


class Matcher:
    """Resolves noun phrases against the current :class:`World`."""

    def __init__(self, world: World, embedder: Embedder | None = None) -> None:
        self.world = world
        self.embedder = embedder
        self._profiles: dict[str, Profile] = {}

    def profile(self, oid: str) -> Profile:
        p = self._profiles.get(oid)
        if p is None or p.solid is not self.world[oid]:
            p = self._profiles[oid] = Profile(self.world[oid])
        return p

    def locate(
        self,
        phrase: str,
        all_matches: bool = False,
        exclude: list[str] | None = None,
        movable: bool = False,
        located: list[str] | None = None,
    ) -> list[str]:
        """Object ids the phrase names (one, or every match with ``all_matches``)."""
        exclude = list(exclude or [])
        if phrase in self.world.solids:
            return [phrase]
        toks = lx.tokenize(phrase)
        if toks and toks[0] not in lx.DETERMINERS and toks[0] not in lx.QUANTIFIERS and toks[0] not in lx.PRONOUNS:
            toks = ["the", *toks]  # a program's phrase usually drops the article: "stand" is the noun here
        np_ = parse_np(toks)
        if np_ is None:
            raise FavorError(
                "invalid-instruction", f"'{phrase}' is not a noun phrase naming an object", 422, "Invalid instruction"
            )
        if np_.self_ref:
            raise FavorError(
                "invalid-instruction", f"'{phrase}' names the avatar, not an object", 422, "Invalid instruction"
            )
        if np_.pronoun:
            if located:
                return [located[-1]]
            raise FavorError(
                "invalid-instruction", f"'{phrase}' refers to nothing located before", 422, "Invalid instruction"
            )
        if np_.other and not exclude:
            exclude = list(located or [])
        return self.resolve(np_, all_matches or np_.quantity != "one", exclude, movable)

    def scores(self, np_: NounPhrase, exclude: list[str], movable: bool) -> dict[str, float]:
        main = self.world.main_support().id
        out: dict[str, float] = {}
        for solid in self.world:
            if solid.id in exclude:
                continue
            p = self.profile(solid.id)
            if np_.head is None and movable and solid.obj.static:
                continue  # "the one nearest to me" (what to move): furniture is never it
            h = head_score(np_.head, p, solid.id == main) if np_.head else 0.5
            if (
                h <= 0
                and np_.head
                and np_.head in PART_KINDS
                and any(wp.kind == PART_KINDS[np_.head] for wp in solid.parts)
            ):
                h = 0.9  # "the second drawer": the object whose parts are drawers
            out[solid.id] = h if h > 0 else REJECT
        if np_.head and max(out.values(), default=REJECT) < 0.5 and np_.head not in known_nouns():
            # a noun the lexicon knows ("banana") names a thing that is not here; embeddings are for
            # the words it does not know ("cellular", "lantern")
            self._embedding_heads(np_, out)
        for oid, base in list(out.items()):
            if base <= REJECT:
                continue
            p = self.profile(oid)
            s = base
            for w in np_.words:
                if w in lx.MATERIALS or w in lx.COLOR_WORDS:
                    continue
                s += 0.3 if (w in p.all_words or lx.synonyms_of(w) & p.all_words) else -0.15
            for c in np_.colors:
                if p.colors is not None:
                    s = s + 0.5 if c in p.colors else REJECT
            if np_.colors:
                # best match: "the white mug" is the white one rather than the yellow-and-white one
                asked = set(np_.colors)
                s -= EXTRA_COLOUR_PENALTY * len(p.named_colors - asked - _same_colour(asked))
            for m in np_.materials:
                if p.materials:
                    s = s + 0.4 if m in p.materials else REJECT
            if movable and not self.world[oid].obj.static:
                s += 0.1
            out[oid] = s
        return {k: v for k, v in out.items() if v > REJECT / 2}

    def _embedding_heads(self, np_: NounPhrase, out: dict[str, float]) -> None:
        """When no word matches: the one movable object whose text is clearly the most similar.

        Furniture is left out (short names like "desk" sit close to every furniture word), and the
        winner must beat every other object by :data:`EMBEDDING_MARGIN`, so a vague word finds nothing.
        """
        if self.embedder is None:
            return
        ids = list(out)
        query = " ".join([*np_.colors, *np_.words, np_.head or ""]).strip()
        sims = np.asarray(self.embedder.similarities(query, [self.profile(i).text for i in ids]), dtype=float)
        if len(ids) == 0:
            return
        order = np.argsort(-sims)
        best = int(order[0])
        second = float(sims[order[1]]) if len(ids) > 1 else -1.0
        if (
            sims[best] >= EMBEDDING_THRESHOLD
            and sims[best] - second >= EMBEDDING_MARGIN
            and not self.world[ids[best]].obj.static
        ):
            out[ids[best]] = min(0.7, float(sims[best]))

    def resolve(self, np_: NounPhrase, all_matches: bool, exclude: list[str], movable: bool) -> list[str]:
        if np_.head in lx.NON_OBJECTS and np_.head not in {w for s in self.world for w in self.profile(s.id).nouns}:
            raise not_found(f"'{np_.text}' is not an object of the scene; things can only rest on the scene's objects")
        pool = self.scores(np_, exclude, movable)
        if not pool:
            names = ", ".join(f"{s.id} ({s.obj.category})" for s in self.world)
            raise not_found(f"nothing in the scene matches '{np_.text}'; the scene has {names}")
        self._relative(np_, pool)
        ranked = sorted(pool.items(), key=lambda kv: -kv[1])
        best = ranked[0][1]
        if all_matches:
            chosen = [oid for oid, s in ranked if s >= best - 0.35]
            if np_.quantity == "both" and len(chosen) != 2:
                if len(chosen) < 2:
                    raise not_found(f"'{np_.text}' asks for two objects; the scene has {len(chosen)}")
                raise FavorError(
                    "ambiguous-reference",
                    f"'{np_.text}' asks for two objects but {len(chosen)} match",
                    422,
                    "Ambiguous reference",
                    extra={"candidates": chosen},
                )
            return chosen
        tied = [oid for oid, s in ranked if s >= best - AMBIGUITY_MARGIN]
        if len(tied) > 1:
            raise FavorError(
                "ambiguous-reference",
                f"'{np_.text}' could mean {', '.join(tied)}: add a colour, a description or where it is "
                "(e.g. 'the one on the left')",
                422,
                "Ambiguous reference",
                extra={"candidates": tied},
            )
        return [ranked[0][0]]

    def _relative(self, np_: NounPhrase, pool: dict[str, float]) -> None:
        """Scores that compare the candidates: size, position, relation to another object."""
        ids = list(pool)
        if len(ids) < 2:
            return
        for dim, sign in np_.sizes:
            vals = np.array([self._measure(i, dim) for i in ids])
            self._add(pool, ids, sign * vals, rel_tol=0.12)
        uv = self.world.avatar.uv(np.array([self.world[i].centroid for i in ids]))
        for word in np_.spatial:
            if word == "left":
                v = -uv[:, 0]
            elif word == "right":
                v = uv[:, 0]
            elif word in ("front", "near"):
                v = -np.linalg.norm(uv, axis=1) if word == "near" else -uv[:, 1]
            elif word in ("back", "far"):
                v = uv[:, 1] if word == "back" else np.linalg.norm(uv, axis=1)
            else:  # middle: of the candidates, and of the table they stand on
                v = self._middle(ids, uv)
            self._add(pool, ids, v, abs_tol=0.03)
            top2 = np.sort(v)[-2:]
            if top2[1] - top2[0] > 0.03:  # a clear "-est" (the nearest, the leftmost): it wins over a close second
                pool[ids[int(np.argmax(v))]] += SUPERLATIVE_BONUS
        if np_.ordinal is not None:
            order = np.argsort(uv[:, 0])
            k = order[np_.ordinal] if -len(ids) <= np_.ordinal < len(ids) else None
            if k is not None:
                pool[ids[int(k)]] += RELATIVE_WEIGHT
        for kind, sub in np_.qualifiers:
            self._qualifier(kind, sub, pool, ids)
        if np_.between is not None:
            self._between(np_.between, pool, ids)

    def _middle(self, ids: list[str], uv: np.ndarray) -> np.ndarray:
        """Higher for the candidate nearest the middle: of the candidates (their median point along the
        direction they spread in) and, half as much, of the top they stand on (the table centre)."""
        spread = np.ptp(uv, axis=0)
        axis = int(np.argmax(spread))
        v = -np.abs(uv[:, axis] - np.median(uv[:, axis]))
        if len(ids) > 2:
            v = v - 0.5 * np.abs(uv[:, 1 - axis] - np.median(uv[:, 1 - axis]))
        centres = []
        for i in ids:
            sup = self.world.support_of(i)
            table = sup if sup is not None and sup.obj.static else self.world.main_support()
            centres.append(table.centroid)
        table_uv = self.world.avatar.uv(np.asarray(centres))
        return v - 0.5 * np.linalg.norm(uv - table_uv, axis=1)

    def _between(self, pair: tuple[NounPhrase, NounPhrase], pool: dict[str, float], ids: list[str]) -> None:
        """ "the bowl between the plate and the ramekin": nearest the segment between the two, inside it."""
        refs = []
        for sub in pair:
            found = self.resolve(sub, False, [], False) if sub.head or sub.colors else []
            if not found:
                return
            refs.append(found[0])
        a, b = (self.world[r].centroid for r in refs)
        d = b - a
        length2 = float(d @ d)
        cands = [i for i in ids if i not in refs]
        if not cands or length2 < 1e-6:
            return
        pts = np.array([self.world[i].centroid for i in cands])
        t = np.clip(((pts - a) @ d) / length2, 0.0, 1.0)
        dist = np.linalg.norm(pts - (a + t[:, None] * d), axis=1)
        inside = ((pts - a) @ d > 0) & ((pts - b) @ d < 0)
        v = -dist - 0.5 * (~inside)
        lo, hi = float(v.min()), float(v.max())
        if hi - lo <= 0.02:
            return
        for i, x in zip(cands, v, strict=True):
            pool[i] += BETWEEN_WEIGHT * (float(x) - lo) / (hi - lo)
        for r in refs:
            if r in pool:
                pool[r] -= BETWEEN_WEIGHT  # neither reference is between itself and the other

    def _qualifier(self, kind: str, sub: NounPhrase, pool: dict[str, float], ids: list[str]) -> None:
        refs = self.resolve(sub, sub.quantity != "one", [], False) if sub.head or sub.colors else []
        if not refs:
            return
        ref = self.world[refs[0]]
        if kind in ("on", "in"):
            for i in ids:
                sup = self.world.support_of(i)
                pool[i] += 0.5 if sup is not None and sup.id in refs else -0.5
            return
        if kind == "under":
            for i in ids:
                pool[i] += 0.5 if any(self.world.support_of(r) is self.world[i] for r in refs) else -0.5
            return
        cands = [i for i in ids if i not in refs]
        if not cands:
            return
        if kind in ("next_to", "nearest", "farthest"):
            d = np.array([self.world[i].footprint.distance(ref.footprint) for i in cands])
            v = d if kind == "farthest" else -d
            self._add(pool, cands, v, abs_tol=0.02)
            top2 = np.sort(v)[-2:]
            if len(v) > 1 and top2[1] - top2[0] > 0.02:  # clearly the nearest (farthest) one
                pool[cands[int(np.argmax(v))]] += SUPERLATIVE_BONUS
            return
        direction = {"left_of": "left", "right_of": "right", "in_front_of": "front", "behind": "back"}.get(kind)
        if direction:
            axis = self.world.avatar.direction(direction)
            off = np.array([self.world[i].centroid - ref.centroid for i in cands]) @ axis
            self._add(pool, cands, off, abs_tol=0.02)

    @staticmethod
    def _add(
        pool: dict[str, float], ids: list[str], values: np.ndarray, abs_tol: float = 0.0, rel_tol: float = 0.0
    ) -> None:
        lo, hi = float(values.min()), float(values.max())
        spread = hi - lo
        if spread <= abs_tol or (rel_tol and spread <= rel_tol * max(abs(hi), abs(lo), 1e-9)):
            return  # the word does not tell these candidates apart
        for i, v in zip(ids, values, strict=True):
            pool[i] += RELATIVE_WEIGHT * (float(v) - lo) / spread

    def _measure(self, oid: str, dim: str) -> float:
        s = self.world[oid]
        if dim == "height":
            return s.z_max - s.z_min
        b = s.footprint.bounds
        ext = sorted([b[2] - b[0], b[3] - b[1]])
        if dim == "length":
            return ext[1]
        if dim == "width":
            return ext[0]
        if dim == "thickness":
            return min(ext[0], s.z_max - s.z_min)
        return s.volume
