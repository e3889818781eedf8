"""Named parts of objects: "the back compartment of the caddy", "the top shelf", "the second drawer".

An object's parts come from the scene (``SceneObject.parts``, docs/contracts.md#scene, second version) or, when
the scene declares none, from its library asset (:attr:`favor.geometry.assets.AssetSpec.parts`).
Each is a box in the object's frame with the relation it supports (``in`` or ``on``); here it
becomes a world footprint and height range (:class:`WorldPart`), and its surface is the object's
top surface inside that box (:func:`part_surface`).

A part phrase is resolved in the avatar's frame, like everything else (docs/contracts.md#scene): the kind is its
last noun ("compartment", "shelf", "drawer"; plural and synonyms allowed), position words choose
among the parts of that kind — top / upper / highest and bottom / lower by height; left, right,
front, back, near, far by the avatar's frame (near and far along the floor, or from the avatar's
shoulder for parts right above one another: "the shelf nearest to me" on a bookcase is the one at
shoulder height); middle by both — and ordinals count from the top
for parts stacked one above another (shelves, drawers) and from the left otherwise.  A declared
name is the fallback when no position word decides ("the utensil compartment").  A tie is
``ambiguous-reference`` with the part names as ``candidates``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from favor.errors import FavorError
from favor.grounding import lexicon as lx
from favor.keyframes.standing import SHOULDER_HEIGHT

PART_KINDS: dict[str, str] = {
    "compartment": "compartment",
    "slot": "compartment",
    "cubby": "compartment",
    "cubbyhole": "compartment",
    "pocket": "compartment",
    "partition": "compartment",
    "bay": "compartment",
    "shelf": "shelf",
    "tier": "shelf",
    "level": "shelf",
    "deck": "shelf",
    "layer": "shelf",
    "board": "shelf",
    "drawer": "drawer",
}
"""Words that name a part, → the kind they name."""
VERTICAL_WORDS = {
    "top": 1,
    "upper": 1,
    "uppermost": 1,
    "topmost": 1,
    "highest": 1,
    "high": 1,
    "bottom": -1,
    "lower": -1,
    "lowest": -1,
    "bottommost": -1,
    "low": -1,
}
"""Height words: +1 the highest part, -1 the lowest."""
_POSITION = {**lx.SPATIAL_WORDS, **{k: k for k in VERTICAL_WORDS}}


@dataclass(frozen=True)
class WorldPart:
    """A part in the world: its name, relation, footprint and height range (metres)."""

    name: str
    relation: str
    footprint: Polygon
    z0: float
    z1: float

    @property
    def kind(self) -> str | None:
        words = lx.tokenize(self.name)
        return PART_KINDS.get(lx.lemma(words[-1])) if words else None

    @property
    def centroid(self) -> np.ndarray:
        c = self.footprint.centroid
        return np.array([c.x, c.y])


def _norm(name: str) -> str:
    return " ".join(lx.lemma(t) for t in lx.tokenize(name))


def is_part_phrase(words: list[str]) -> bool:
    """Whether the last word names a part kind ("top shelf", "compartments")."""
    return bool(words) and lx.lemma(words[-1]) in PART_KINDS


def world_parts(obj, R: np.ndarray, scale: np.ndarray) -> list[WorldPart]:
    """The object's parts in the world (declared in the scene, else the library asset's)."""
    declared: list[tuple[str, str, np.ndarray, np.ndarray]] = []
    if obj.parts is not None:
        declared = [(p.name, p.relation, np.asarray(p.center), np.asarray(p.size)) for p in obj.parts]
    elif obj.shape.type == "asset":
        from favor.geometry.assets import asset_spec

        try:
            spec = asset_spec(obj.shape.name)
        except KeyError:
            return []
        declared = [(p.name, p.relation, np.asarray(p.center) * scale, np.asarray(p.size) * scale) for p in spec.parts]
    out = []
    t = np.asarray(obj.position, dtype=np.float64)
    for name, relation, c, size in declared:
        hx, hy = size[0] / 2, size[1] / 2
        corners = np.array(
            [
                [c[0] - hx, c[1] - hy, c[2]],
                [c[0] + hx, c[1] - hy, c[2]],
                [c[0] + hx, c[1] + hy, c[2]],
                [c[0] - hx, c[1] + hy, c[2]],
            ]
        )
        pts = corners @ R.T + t
        top = (np.array([c[0], c[1], c[2] + size[2]]) @ R.T + t)[2]
        z0, z1 = float(min(pts[:, 2].min(), top)), float(max(pts[:, 2].max(), top))
        out.append(WorldPart(name, relation, Polygon(pts[:, :2]).convex_hull, z0, z1))
    return out


def part_surface(tops: list[tuple[float, Polygon]], part: WorldPart) -> tuple[float, Polygon] | None:
    """The object's upward surface inside the part's box: ``(z, polygon)``, or ``None``.

    Of the tops whose height is in the box (1 cm slack at the bottom), the one with the largest area
    inside the part's footprint; the polygon is clipped to the footprint.
    """
    best: tuple[float, Polygon] | None = None
    best_area = 0.0
    for z, poly in tops:
        if not (part.z0 - 0.01 <= z < part.z1 - 1e-3):
            continue
        clipped = poly.intersection(part.footprint)
        if clipped.geom_type == "MultiPolygon":
            clipped = max(clipped.geoms, key=lambda g: g.area)
        if clipped.geom_type != "Polygon" or clipped.is_empty:
            continue
        if clipped.area > best_area + 1e-6:
            best, best_area = (z, clipped), clipped.area
    return best if best is not None and best_area >= 1e-4 else None


def _ambiguous(phrase: str, names: list[str]) -> FavorError:
    return FavorError(
        "ambiguous-reference",
        f"'{phrase}' could mean {', '.join(names)}: say which (e.g. 'the top one', 'the left one')",
        422,
        "Ambiguous reference",
        extra={"candidates": names},
    )


def resolve_part(parts: list[WorldPart], phrase: str, owner: str, avatar) -> WorldPart:
    """The part ``phrase`` names among ``parts`` of ``owner`` (see the module docstring)."""
    words = [lx.lemma(t) for t in lx.tokenize(phrase) if t not in lx.DETERMINERS and t not in ("of", ",")]
    if not parts:
        raise FavorError("object-not-found", f"'{owner}' has no named parts ('{phrase}')", 422, "Object not found")
    key = " ".join(words)
    kind = PART_KINDS.get(words[-1]) if words else None
    pool = [p for p in parts if kind is None or p.kind == kind or _norm(p.name) == key]
    if not pool:
        names = ", ".join(p.name for p in parts)
        raise FavorError(
            "object-not-found",
            f"'{owner}' has no {words[-1] if words else 'such part'}; its parts: {names}",
            422,
            "Object not found",
        )
    positional = [w for w in words[:-1] if w in _POSITION or w in lx.ORDINALS]
    if not positional:
        exact = [p for p in pool if _norm(p.name) == key]
        if len(exact) == 1:
            return exact[0]
        if len(pool) == 1:
            return pool[0]
        raise _ambiguous(phrase, [p.name for p in pool])
    score = np.zeros(len(pool))
    zs = np.array([(p.z0 + p.z1) / 2 for p in pool])
    uv = avatar.uv(np.array([p.centroid for p in pool]))
    vertical = float(np.ptp(zs)) > 0.05
    for w in positional:
        if w in lx.ORDINALS:
            order = np.argsort(-zs) if vertical else np.argsort(uv[:, 0])
            k = lx.ORDINALS[w]
            if not -len(pool) <= k < len(pool):
                raise FavorError(
                    "object-not-found",
                    f"'{owner}' has {len(pool)} {kind or 'part'}s, no {w} one ('{phrase}')",
                    422,
                    "Object not found",
                )
            score[int(order[k])] += 1.0
            continue
        value = VERTICAL_WORDS.get(w)
        if value is not None:
            v = value * zs
        else:
            word = _POSITION[w]
            dist = np.linalg.norm(uv, axis=1)
            if float(np.ptp(dist)) <= 0.02:
                # shelves one above another: nearness is to the avatar's shoulder, not along the floor
                dist = np.hypot(dist, zs - SHOULDER_HEIGHT)
            found = {
                "left": -uv[:, 0],
                "right": uv[:, 0],
                "front": -uv[:, 1],
                "near": -dist,
                "back": uv[:, 1],
                "far": dist,
            }.get(word)
            if found is not None:
                v = found
            elif vertical:  # middle: nearest the parts' centre, in height when they are stacked
                v = -np.abs(zs - np.median(zs))
            else:
                v = -np.linalg.norm(uv - np.median(uv, axis=0), axis=1)
        spread = float(np.ptp(v))
        if spread > 0.02:
            score += (v - v.min()) / spread
    best = float(score.max())
    tied = [p for p, s in zip(pool, score, strict=True) if s >= best - 0.1]
    if len(tied) > 1:
        exact = [p for p in tied if _norm(p.name) == key]
        if len(exact) == 1:
            return exact[0]
        raise _ambiguous(phrase, [p.name for p in tied])
    return tied[0]


def is_top_part(phrase: str) -> bool:
    """ "top shelf", "upper tier", "shelf": a phrase an object without parts satisfies with its top."""
    words = [lx.lemma(t) for t in lx.tokenize(phrase) if t not in lx.DETERMINERS]
    return all(w in PART_KINDS or VERTICAL_WORDS.get(w) == 1 for w in words)


def fits_under(part: WorldPart, surface_z: float, height: float) -> bool:
    """For an ``on`` part (a shelf): whether an object of ``height`` fits between the surface and the box top."""
    return part.relation != "on" or surface_z + height <= part.z1 + 1e-6


def footprint_within(part: WorldPart, polys: np.ndarray) -> np.ndarray:
    """``(N,)`` whether each footprint polygon lies inside the part's footprint (1 mm slack)."""
    return shapely.contains(part.footprint.buffer(1e-3), polys)


__all__ = [
    "PART_KINDS",
    "WorldPart",
    "fits_under",
    "footprint_within",
    "is_part_phrase",
    "is_top_part",
    "part_surface",
    "resolve_part",
    "world_parts",
]
