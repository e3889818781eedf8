"""The built-in asset library: procedural tabletop objects named by ``asset`` shapes.

Every asset is one watertight solid in its object frame: metres, z up, the
origin at the centre of the bottom of its bounding box (docs/contracts.md#scene), extents
exactly :attr:`AssetSpec.size` at scale 1.  Containers (``is_container``) are
open vessels with a floor and walls; :func:`container_floor_z` says where
their floor is.  Meshes are built on first use and cached.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache, lru_cache

import numpy as np
import trimesh

from favor.geometry.asset_builders import BUILDERS, drawer_unit_layout

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class AssetPart:
    """A named part of an asset (scale 1, object frame): a box that supports ``in`` or ``on``.

    The scene contract's ``parts`` (:class:`favor.schemas.scene.ObjectPart`) in library form; names
    say where the part is in the asset's own frame, seen from its front (local -y): the left
    compartment is at -x, the top shelf highest.
    """

    name: str
    relation: str
    center: Vec3
    """Bottom centre of the box, metres."""
    size: Vec3
    """x, y, z extents of the box, metres."""


@dataclass(frozen=True)
class AssetSpec:
    """What the library knows about one asset (object frame, scale 1)."""

    name: str
    size: Vec3
    """Bounding-box extents x, y, z in metres."""
    color: Vec3
    """Default RGB in [0, 1]."""
    synonyms: tuple[str, ...] = ()
    """Other noun phrases that mean this asset (lower case)."""
    is_container: bool = False
    """Things can be put *in* it: it has a floor and walls."""
    graspable: bool = True
    """A hand can pick it up (furniture and appliances cannot)."""
    typical_support: tuple[str, ...] = ("table",)
    """Where it usually rests."""
    cavity_xy: tuple[float, float] = (0.0, 0.0)
    """For containers: an x, y (metres) over the floor of the (first) compartment."""
    parts: tuple[AssetPart, ...] = ()
    """Named compartments and shelves (what "the left compartment", "the top shelf" name)."""


def _a(name: str, size: Vec3, color: Vec3, synonyms: str = "", **flags: object) -> AssetSpec:
    return AssetSpec(name, size, color, tuple(s.strip() for s in synonyms.split(",") if s.strip()), **flags)  # type: ignore[arg-type]


_FURNITURE = {"graspable": False, "typical_support": ("table", "counter", "floor")}


def _compartments(sx: float, sy: float, wall_h: float, wall: float, divider: float) -> tuple[AssetPart, ...]:
    """Two compartments either side of a divider along y at x = 0 (the caddy)."""
    w = sx / 2 - wall - divider / 2
    x = divider / 2 + w / 2
    return tuple(
        AssetPart(f"{side} compartment", "in", (sign * x, 0.0, 0.0), (w, sy - 2 * wall, wall_h))
        for side, sign in (("left", -1.0), ("right", 1.0))
    )


def _shelves(sx: float, sy: float, boards: tuple[float, ...], above: float) -> tuple[AssetPart, ...]:
    """One ``on`` part per board: from the board's bottom to the next board's bottom (``above`` over the top one)."""
    names = ("bottom shelf", "middle shelf", "top shelf") if len(boards) == 3 else ("bottom shelf", "top shelf")
    parts = []
    for k, z0 in enumerate(boards):
        z1 = boards[k + 1] if k + 1 < len(boards) else z0 + above
        parts.append(AssetPart(names[k], "on", (0.0, 0.0, z0), (sx, sy, z1 - z0)))
    return tuple(parts)


def _drawers(sx: float, sy: float, sz: float) -> tuple[AssetPart, ...]:
    """The drawer unit's three drawers, as ``in`` parts over the open strip of each (bottom, middle, top)."""
    names = ("bottom drawer", "middle drawer", "top drawer")
    return tuple(
        AssetPart(name, "in", c, e) for name, (c, e) in zip(names, drawer_unit_layout(sx, sy, sz)["open"], strict=True)
    )


SPECS: dict[str, AssetSpec] = {
    s.name: s
    for s in [
        _a("bottle", (0.07, 0.07, 0.25), (0.55, 0.75, 0.9), "water bottle, plastic bottle, soda bottle, flask"),
        _a(
            "wine_bottle",
            (0.075, 0.075, 0.30),
            (0.1, 0.35, 0.15),
            "wine bottle, wine, bottle of wine, champagne bottle",
        ),
        _a("mug", (0.12, 0.085, 0.095), (0.85, 0.85, 0.8), "coffee mug, tea mug", is_container=True),
        _a("cup", (0.08, 0.08, 0.10), (0.95, 0.95, 0.92), "paper cup, coffee cup, teacup", is_container=True),
        _a("glass", (0.07, 0.07, 0.12), (0.8, 0.9, 0.95), "drinking glass, tumbler, water glass", is_container=True),
        _a("bowl", (0.16, 0.16, 0.07), (0.9, 0.85, 0.75), "salad bowl, soup bowl, cereal bowl", is_container=True),
        _a("plate", (0.26, 0.26, 0.022), (0.95, 0.95, 0.95), "dish, dinner plate, saucer"),
        _a("can", (0.066, 0.066, 0.122), (0.8, 0.1, 0.1), "soda can, tin, tin can, coke can, beer can"),
        _a("jar", (0.09, 0.09, 0.12), (0.85, 0.6, 0.3), "jam jar, mason jar, honey jar"),
        _a("box", (0.30, 0.22, 0.15), (0.7, 0.55, 0.35), "storage box, cardboard box, bin, crate", is_container=True),
        _a("cereal_box", (0.19, 0.07, 0.28), (0.9, 0.7, 0.2), "cereal box, cereal, cereal packet, cracker box"),
        _a("milk_carton", (0.07, 0.07, 0.24), (0.95, 0.95, 0.98), "milk carton, milk, juice carton, carton"),
        _a(
            "book", (0.15, 0.22, 0.03), (0.2, 0.3, 0.6), "notebook, novel, textbook", typical_support=("table", "shelf")
        ),
        _a("laptop", (0.33, 0.29, 0.235), (0.3, 0.3, 0.32), "notebook computer, computer, macbook"),
        _a("keyboard", (0.44, 0.14, 0.03), (0.15, 0.15, 0.15), "computer keyboard"),
        _a("phone", (0.075, 0.155, 0.01), (0.1, 0.1, 0.12), "cell phone, mobile phone, smartphone, cellphone"),
        _a("remote", (0.05, 0.18, 0.025), (0.2, 0.2, 0.2), "remote control, tv remote, controller, clicker"),
        _a("microwave", (0.48, 0.36, 0.28), (0.85, 0.85, 0.85), "microwave oven", **_FURNITURE),
        _a("toaster", (0.28, 0.17, 0.19), (0.75, 0.75, 0.78), "bread toaster"),
        _a("kettle", (0.24, 0.16, 0.24), (0.7, 0.72, 0.75), "electric kettle, water kettle"),
        _a(
            "pot",
            (0.28, 0.20, 0.14),
            (0.5, 0.5, 0.55),
            "cooking pot, saucepan, stock pot, casserole",
            is_container=True,
        ),
        _a("pan", (0.45, 0.26, 0.05), (0.2, 0.2, 0.22), "frying pan, skillet, wok", is_container=True),
        _a("cutting_board", (0.35, 0.25, 0.02), (0.75, 0.55, 0.35), "cutting board, chopping board, board"),
        _a("tray", (0.40, 0.30, 0.04), (0.6, 0.4, 0.25), "serving tray, platter", is_container=True),
        _a("basket", (0.32, 0.24, 0.16), (0.7, 0.5, 0.3), "fruit basket, wicker basket, hamper", is_container=True),
        _a(
            "caddy",
            (0.30, 0.18, 0.20),
            (0.3, 0.5, 0.7),
            "utensil caddy, cutlery caddy, organizer, tool caddy",
            is_container=True,
            cavity_xy=(0.075, 0.0),
            parts=_compartments(0.30, 0.18, 0.10, 0.006, 0.008),
        ),
        _a(
            "rack",
            (0.40, 0.25, 0.30),
            (0.55, 0.4, 0.25),
            "wine rack, dish rack, bottle rack, stand",
            parts=_shelves(0.40 - 0.03, 0.25 - 0.03, (0.0, 0.144, 0.288), 0.3),
            **_FURNITURE,
        ),
        _a(
            "shelf",
            (0.60, 0.25, 0.50),
            (0.6, 0.45, 0.3),
            "bookshelf, shelves, shelving, bookcase",
            parts=_shelves(0.60 - 0.036, 0.25 - 0.008, (0.0, 0.241, 0.482), 0.35),
            **_FURNITURE,
        ),
        _a(
            "drawer_unit",
            (0.36, 0.56, 0.30),
            (0.85, 0.8, 0.7),
            "drawer unit, chest of drawers, set of drawers, drawer organizer, drawer cabinet, drawers",
            is_container=True,
            cavity_xy=drawer_unit_layout(0.36, 0.56, 0.30)["open"][0][0][:2],
            parts=_drawers(0.36, 0.56, 0.30),
            **_FURNITURE,
        ),
        _a("vase", (0.12, 0.12, 0.25), (0.3, 0.45, 0.7), "flower vase"),
        _a("lamp", (0.18, 0.18, 0.40), (0.9, 0.85, 0.6), "desk lamp, table lamp, light"),
        _a("apple", (0.08, 0.08, 0.085), (0.75, 0.1, 0.1), "red apple, green apple"),
        _a("orange", (0.075, 0.075, 0.072), (1.0, 0.55, 0.0), "tangerine, mandarin, clementine"),
        _a("banana", (0.19, 0.075, 0.036), (0.95, 0.85, 0.2), "bananas"),
        _a("bread", (0.25, 0.12, 0.10), (0.8, 0.55, 0.25), "loaf, loaf of bread, baguette"),
        _a("spoon", (0.16, 0.04, 0.015), (0.75, 0.75, 0.78), "teaspoon, tablespoon"),
        _a("fork", (0.18, 0.025, 0.015), (0.75, 0.75, 0.78), "dinner fork"),
        _a("knife", (0.22, 0.025, 0.015), (0.75, 0.75, 0.78), "table knife, kitchen knife, butter knife"),
        _a("teapot", (0.24, 0.15, 0.16), (0.9, 0.9, 0.88), "tea pot"),
        _a("sponge", (0.10, 0.07, 0.03), (0.95, 0.85, 0.2), "dish sponge, scrubber"),
        _a("stapler", (0.04, 0.16, 0.05), (0.15, 0.15, 0.15), "office stapler"),
        _a("mouse", (0.065, 0.11, 0.038), (0.2, 0.2, 0.2), "computer mouse"),
        _a("monitor", (0.55, 0.18, 0.42), (0.1, 0.1, 0.1), "screen, display, computer monitor", **_FURNITURE),
        _a("plant_pot", (0.14, 0.14, 0.13), (0.75, 0.4, 0.25), "plant pot, flower pot, planter", is_container=True),
    ]
}


# collision proxies: a few boxes (centre, extents) in the builder's frame, for assets one box would misrepresent;
# the thicknesses repeat the builders' (asset_builders.py)

_ProxyFn = Callable[[float, float, float], list[tuple[tuple[float, float, float], tuple[float, float, float]]]]
PROXIES: dict[str, _ProxyFn] = {}


def _open_box_proxies(sx: float, sy: float, sz: float, wall: float, floor: float) -> list:
    return [
        ((0.0, 0.0, floor / 2), (sx, sy, floor)),
        ((sx / 2 - wall / 2, 0.0, sz / 2), (wall, sy, sz)),
        ((-sx / 2 + wall / 2, 0.0, sz / 2), (wall, sy, sz)),
        ((0.0, sy / 2 - wall / 2, sz / 2), (sx, wall, sz)),
        ((0.0, -sy / 2 + wall / 2, sz / 2), (sx, wall, sz)),
    ]


_ROUND_VESSELS: dict[str, tuple[Callable[[float, float, float], float], float, float]] = {
    # name: (rim radius from the nominal size, wall, floor), as the builders make them
    "mug": (lambda sx, sy, sz: sy / 2, 0.004, 0.006),
    "cup": (lambda sx, sy, sz: sx / 2, 0.003, 0.005),
    "glass": (lambda sx, sy, sz: sx / 2, 0.0025, 0.012),
    "bowl": (lambda sx, sy, sz: sx / 2, 0.004, 0.007),
    "pot": (lambda sx, sy, sz: sy / 2, 0.004, 0.006),
    "pan": (lambda sx, sy, sz: sy / 2, 0.004, 0.005),
    "plant_pot": (lambda sx, sy, sz: sx / 2, 0.006, 0.01),
}


def _round_vessel(name: str) -> _ProxyFn:
    """A round vessel about the builder's z axis: its floor and four walls at the rim radius (handles left out)."""
    radius, wall, floor = _ROUND_VESSELS[name]
    return lambda sx, sy, sz: _open_box_proxies(2 * radius(sx, sy, sz), 2 * radius(sx, sy, sz), sz, wall, floor)


PROXIES.update({name: _round_vessel(name) for name in _ROUND_VESSELS})
PROXIES["box"] = lambda sx, sy, sz: _open_box_proxies(sx, sy, sz, 0.006, 0.006)
PROXIES["basket"] = lambda sx, sy, sz: _open_box_proxies(sx, sy, sz, 0.008, 0.008)
PROXIES["tray"] = lambda sx, sy, sz: _open_box_proxies(sx, sy, sz, 0.006, 0.005)
PROXIES["caddy"] = lambda sx, sy, sz: [
    *_open_box_proxies(sx, sy, 0.5 * sz, 0.006, 0.006),
    ((0.0, 0.0, sz / 2), (0.008, sy - 0.006, sz)),
]
PROXIES["rack"] = lambda sx, sy, sz: [
    *[((0.0, 0.0, z + 0.006), (sx, sy, 0.012)) for z in (0.0, (sz - 0.012) / 2, sz - 0.012)],
    *[
        ((x, y, sz / 2), (0.015, 0.015, sz))
        for x in (-sx / 2 + 0.0075, sx / 2 - 0.0075)
        for y in (-sy / 2 + 0.0075, sy / 2 - 0.0075)
    ],
]
PROXIES["shelf"] = lambda sx, sy, sz: [
    *[((s * (sx / 2 - 0.009), 0.0, sz / 2), (0.018, sy, sz)) for s in (1, -1)],
    ((0.0, sy / 2 - 0.004, sz / 2), (sx, 0.008, sz)),
    *[((0.0, 0.0, z + 0.009), (sx, sy, 0.018)) for z in (0.0, sz / 2 - 0.009, sz - 0.018)],
]

PROXIES["drawer_unit"] = lambda sx, sy, sz: [
    ((c[0], c[1], c[2] + e[2] / 2), e)
    for c, e in drawer_unit_layout(sx, sy, sz)["carcass"] + drawer_unit_layout(sx, sy, sz)["drawers"]
]


def asset_names() -> frozenset[str]:
    """Canonical asset names (what an ``asset`` shape's ``name`` must be)."""
    return frozenset(SPECS)


def asset_spec(name: str) -> AssetSpec:
    """The spec of a canonical asset name; ``KeyError`` lists the valid names."""
    try:
        return SPECS[name]
    except KeyError:
        raise KeyError(f"unknown asset {name!r}; the library has: {', '.join(sorted(SPECS))}") from None


def _norm(text: str) -> str:
    return " ".join(re.sub(r"[_\-]+", " ", text.lower()).split())


@lru_cache(maxsize=1)
def _phrases() -> list[tuple[str, str]]:
    pairs = [(_norm(n), n) for n in SPECS] + [(_norm(s), n) for n, spec in SPECS.items() for s in spec.synonyms]
    return sorted(pairs, key=lambda p: -len(p[0]))


def find_asset(phrase: str) -> str | None:
    """The asset a noun phrase names ("Wine bottle", "the green glass bottle" → ``bottle``), or ``None``.

    An exact name or synonym wins; otherwise the longest name or synonym the phrase ends with.
    """
    text = _norm(phrase)
    for key, name in _phrases():
        if text == key:
            return name
    for key, name in _phrases():
        if text.endswith(" " + key):
            return name
    return None


def _scale3(scale: float | tuple[float, ...] | list[float]) -> tuple[float, float, float]:
    s = np.broadcast_to(np.asarray(scale, dtype=np.float64), (3,))
    return (float(s[0]), float(s[1]), float(s[2]))


@cache
def _unit(name: str) -> tuple[trimesh.Trimesh, tuple[np.ndarray, np.ndarray]]:
    """The asset at scale 1 (centred, bottom at z = 0, fitted to its size) and the normalisation (shift, scale)."""
    spec = asset_spec(name)
    mesh = BUILDERS[name](*spec.size)
    lo, hi = mesh.bounds
    shift = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    fit = np.asarray(spec.size) / (hi - lo)
    mesh.apply_translation(shift)
    mesh.apply_transform(np.diag([*fit, 1.0]))
    mesh.metadata["name"] = name
    return mesh, (shift, fit)


@lru_cache(maxsize=256)
def _scaled(name: str, scale: tuple[float, float, float]) -> trimesh.Trimesh:
    mesh = _unit(name)[0].copy()
    if scale != (1.0, 1.0, 1.0):
        mesh.apply_transform(np.diag([*scale, 1.0]))
    return mesh


def asset_mesh(name: str, scale: float | tuple[float, ...] | list[float] = 1.0) -> trimesh.Trimesh:
    """The asset's watertight mesh in its object frame (metres), scaled per axis; a copy the caller owns."""
    return _scaled(name, _scale3(scale)).copy()


def asset_raw_extents(name: str) -> np.ndarray:
    """Extents ``(3,)`` of the builder's mesh before it is fitted to :attr:`AssetSpec.size` (a builder check)."""
    spec = asset_spec(name)
    return np.asarray(spec.size) / _unit(name)[1][1]


def asset_collision_boxes(
    name: str, scale: float | tuple[float, ...] | list[float] = 1.0
) -> list[tuple[np.ndarray, np.ndarray]]:
    """A few object-frame boxes ``[(centre (3,), extents (3,)), …]`` approximating the asset, metres.

    Containers and tiered furniture get their floor, walls, boards and posts (round vessels: a
    square of walls at the rim radius, handles left out); every other asset its bounding box.
    """
    s = np.asarray(_scale3(scale))
    spec = asset_spec(name)
    if name not in PROXIES:
        size = np.asarray(spec.size)
        return [(np.array([0.0, 0.0, size[2] / 2]) * s, size * s)]
    shift, fit = _unit(name)[1]
    return [((np.asarray(c) + shift) * fit * s, np.asarray(e) * fit * s) for c, e in PROXIES[name](*spec.size)]


def container_floor_z(name: str, scale: float | tuple[float, ...] | list[float] = 1.0) -> float | None:
    """Height (metres, object frame) of a container's floor under :attr:`AssetSpec.cavity_xy`.

    ``None`` for an asset that is not a container.
    """
    return _floor_z(name, _scale3(scale))


@lru_cache(maxsize=256)
def _floor_z(name: str, scale: tuple[float, float, float]) -> float | None:
    spec = asset_spec(name)
    if not spec.is_container:
        return None
    mesh = _scaled(name, scale)
    origin = np.array([[spec.cavity_xy[0] * scale[0], spec.cavity_xy[1] * scale[1], mesh.bounds[1, 2] + 0.01]])
    hits, _, _ = mesh.ray.intersects_location(origin, np.array([[0.0, 0.0, -1.0]]))
    return float(hits[:, 2].max()) if len(hits) else None
