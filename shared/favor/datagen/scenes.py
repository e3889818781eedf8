"""Random tabletop scenes from the asset library, with the task (object, relation, reference) they pose.

A scene is a table or a kitchen counter (a static box), 0-2 pieces of furniture at its back, and
2-8 small assets on its top with non-overlapping footprints (at least :data:`GAP_M` apart), each
at a random yaw and a scale near 1.  The avatar stands in front of the support, facing it.  The
relation is drawn first (uniformly over the relations of docs/contracts.md#relations) and the scene is made so that it
can hold: a flat object for ``on``, a container for ``in``, another object for the directional
ones, a region of the support for ``at``.  Everything is then settled with MuJoCo
(:mod:`favor.datagen.settle`) and the moved object must be reachable from a standing spot
(:func:`favor.keyframes.standing.ranked_standing_spots`).

All randomness comes from the ``numpy.random.Generator`` passed in, so a sample is a function of
its seed alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry import Polygon, box
from shapely.geometry.base import BaseGeometry

from favor.errors import FavorError
from favor.geometry.assets import SPECS
from favor.schemas.motion import SINGLE_REFERENCE_RELATIONS as RELATIONS  # the generator makes one-reference tasks
from favor.schemas.scene import Scene

MOVABLE = (
    "bottle", "wine_bottle", "mug", "cup", "glass", "can", "jar", "cereal_box", "milk_carton", "apple",
    "orange", "sponge", "vase", "mouse", "remote", "teapot", "bread", "banana",
)  # fmt: skip
"""Assets the task may move (graspable, hand-sized)."""
FLAT_REFERENCES = ("cutting_board", "book")
"""References for ``on``: flat tops (a plate's rim makes most things unstable on it: placement-infeasible)."""
CONTAINERS = ("bowl", "basket", "box", "tray")
"""References for ``in``."""
FURNITURE = ("microwave", "rack", "shelf", "monitor")
"""Static assets at the back of the support."""
DISTRACTORS = tuple(
    n for n, s in SPECS.items() if s.graspable and n not in (*FLAT_REFERENCES, *CONTAINERS) and n not in FURNITURE
)
THIN = ("spoon", "fork", "knife", "phone", "keyboard", "remote")
"""Too thin or flat to be a good reference for a directional relation."""
REGIONS = ("left", "right", "front", "back", "center")
GAP_M = 0.03
"""Minimum distance between two footprints on the support."""
EDGE_M = 0.04
"""Footprints stay this far inside the support's top."""
AVATAR_GAP_M = 0.45
"""The avatar's start: this far in front of the support's front edge."""
PLACE_TRIES = 60
REFERENCE_SPAN_M = 0.5
"""The reference's centre is at most this far (x, metres) from the moved object's: one spot reaches both."""
AT_SPAN_M = 0.4
"""For ``at`` the moved object starts within this of the support's centre line (x, metres)."""


@dataclass(frozen=True)
class Task:
    """What the instruction will ask: move ``object`` (an id) ``relation`` ``reference`` (an id) or ``region``."""

    object: str
    relation: str
    reference: str | None
    region: str | None


@dataclass(frozen=True)
class ScenePlan:
    """A generated scene (``favor.scene/v1`` dict, validated) and its task."""

    scene: dict
    task: Task

    @property
    def model(self) -> Scene:
        return Scene.model_validate(self.scene)

    def category(self, oid: str) -> str:
        return next(o["category"] for o in self.scene["objects"] if o["id"] == oid)


def category_of(asset: str) -> str:
    return asset.replace("_", " ")


def footprint(asset: str, scale: float, x: float, y: float, yaw: float) -> Polygon:
    """The asset's bounding-box footprint on the floor plane (metres) at ``(x, y)`` turned by ``yaw``."""
    sx, sy, _ = SPECS[asset].size
    hx, hy = sx * scale / 2, sy * scale / 2
    c, s = math.cos(yaw), math.sin(yaw)
    corners = [(x + c * px - s * py, y + s * px + c * py) for px, py in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))]
    return Polygon(corners)


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _support(rng: np.random.Generator) -> dict:
    if rng.random() < 0.7:
        size = [rng.uniform(1.0, 1.8), rng.uniform(0.6, 1.0), rng.uniform(0.70, 0.78)]
        category = "table"
    else:
        size = [rng.uniform(1.6, 2.4), rng.uniform(0.55, 0.7), rng.uniform(0.88, 0.94)]
        category = "counter"
    size = [round(float(v), 3) for v in size]
    return {"id": "support", "category": category, "static": True, "color": [0.7, 0.55, 0.4],
            "shape": {"type": "box", "size": size}, "position": [0.0, 0.0, 0.0],
            "rotation": [1.0, 0.0, 0.0, 0.0]}  # fmt: skip


def asset_object(asset: str, oid: str, x: float, y: float, z: float, yaw: float, scale: float, static: bool) -> dict:
    spec = SPECS[asset]
    return {
        "id": oid, "category": category_of(asset), "static": static, "color": [round(c, 3) for c in spec.color],
        "shape": {"type": "asset", "name": asset, "scale": round(scale, 3)},
        "position": [round(x, 4), round(y, 4), round(z, 4)], "rotation": [round(q, 6) for q in _yaw_quat(yaw)],
    }  # fmt: skip


class _Placer:
    """Rejection sampling of free footprints on the support's top."""

    def __init__(self, rng: np.random.Generator, size: list[float]) -> None:
        self.rng = rng
        w, d, self.top = size
        self.area: BaseGeometry = box(-w / 2, -d / 2, w / 2, d / 2).buffer(-EDGE_M)
        self.taken: list[Polygon] = []

    def place(
        self,
        asset: str,
        scale: float,
        y_range: tuple[float, float] | None = None,
        yaw: float | None = None,
        x_range: tuple[float, float] | None = None,
    ) -> tuple[float, float, float]:
        """A free ``(x, y, yaw)`` for the asset (``x_range``/``y_range``: bounds; ``yaw`` fixed when given)."""
        lo_x, lo_y, hi_x, hi_y = self.area.bounds
        if x_range is not None:
            lo_x, hi_x = max(lo_x, x_range[0]), min(hi_x, x_range[1])
        if y_range is not None:
            lo_y, hi_y = max(lo_y, y_range[0]), min(hi_y, y_range[1])
        for _ in range(PLACE_TRIES):
            x, y = float(self.rng.uniform(lo_x, hi_x)), float(self.rng.uniform(lo_y, hi_y))
            turn = float(self.rng.choice([0.0, math.pi / 2])) + float(self.rng.uniform(-0.4, 0.4))
            a = turn if yaw is None else yaw
            fp = footprint(asset, scale, x, y, a)
            if self.area.contains(fp) and all(fp.distance(t) >= GAP_M for t in self.taken):
                self.taken.append(fp)
                return x, y, a
        raise FavorError("scene-generation-failed", f"no free spot for a {asset} on the support")


def head_noun(asset: str) -> str:
    """The last word of an asset's category ("wine bottle" -> "bottle"); a non-asset name as it is."""
    return asset.split("_")[-1]


def _words(asset: str) -> set[str]:
    spec = SPECS.get(asset)
    phrases = [category_of(asset), *(spec.synonyms if spec else ())]
    return {w for p in phrases for w in p.split()}


def distinct_names(names: tuple[str, ...] | list[str], used: set[str]) -> list[str]:
    """``names`` no used name could be confused with: neither's head noun is a word of the other's phrases.

    So "the bottle" never also means the wine bottle, nor "the table" the table lamp, nor "the bread"
    the bread toaster.  ``used`` holds asset names (and plain categories such as ``table``).
    """
    out = []
    for n in names:
        if n in used:
            continue
        words = _words(n)
        if any(head_noun(u) in words or head_noun(n) in _words(u) for u in used):
            continue
        out.append(n)
    return out


def _pick(rng: np.random.Generator, names: tuple[str, ...], used: set[str]) -> str:
    left = distinct_names(names, used)
    if not left:
        raise FavorError("scene-generation-failed", "the asset library ran out of distinct categories")
    name = str(rng.choice(left))
    used.add(name)
    return name


def _fits(moved: str, container: str, scale_m: float, scale_c: float) -> bool:
    """Whether the moved asset's footprint fits well inside the container's (60 % of its box each way)."""
    mx, my, _ = SPECS[moved].size
    cx, cy, _ = SPECS[container].size
    m, c = sorted((mx * scale_m, my * scale_m)), sorted((cx * scale_c, cy * scale_c))
    return m[0] < 0.6 * c[0] and m[1] < 0.6 * c[1]  # a vessel's floor is narrower than its rim


def random_layout(rng: np.random.Generator, name: str, relation: str | None = None) -> ScenePlan:
    """One unsettled scene and its task (see the module docstring); ``relation`` forces the relation."""
    relation = relation or str(rng.choice(RELATIONS))
    if relation not in RELATIONS:
        raise FavorError("invalid-request", f"unknown relation {relation!r}; relations are {', '.join(RELATIONS)}")
    support = _support(rng)
    w, d, top = support["shape"]["size"]
    placer = _Placer(rng, [w, d, top])
    used: set[str] = {support["category"]}
    objects = [support]
    for k in range(int(rng.integers(0, 3))):
        asset = _pick(rng, FURNITURE, used)
        sy = SPECS[asset].size[1]
        x, y, _ = placer.place(asset, 1.0, (d / 2 - EDGE_M - sy / 2 - 0.01, d / 2 - EDGE_M - sy / 2), yaw=0.0)
        objects.append(asset_object(asset, f"{asset}_{k}", x, y, top, 0.0, 1.0, True))
    count = int(rng.integers(2, 9))
    moved = _pick(rng, MOVABLE, used)
    scale_m = float(rng.uniform(0.9, 1.1))
    reference_asset: str | None = None
    if relation == "on":
        reference_asset = _pick(rng, FLAT_REFERENCES, used)
    elif relation == "in":
        fitting = tuple(c for c in CONTAINERS if _fits(moved, c, scale_m, 1.0))
        if not fitting:
            used.discard(moved)
            moved = _pick(rng, ("apple", "orange", "can", "sponge", "cup"), used)
            scale_m = 1.0
            fitting = tuple(c for c in CONTAINERS if _fits(moved, c, scale_m, 1.0))
        reference_asset = _pick(rng, fitting, used)
    elif relation != "at":
        reference_asset = _pick(rng, tuple(n for n in (*DISTRACTORS, *FLAT_REFERENCES) if n not in THIN), used)
    # the moved object sits in the front half (reachable), the rest anywhere
    # an "at" region of a long counter is reachable from the middle, not from the far end
    x_span = (-AT_SPAN_M, AT_SPAN_M) if relation == "at" else None
    fx, fy, fyaw = placer.place(moved, scale_m, (-d / 2, d / 4), x_range=x_span)
    objects.append(asset_object(moved, f"{moved}_0", fx, fy, top, fyaw, scale_m, False))
    reference: str | None = None
    if reference_asset is not None:
        scale_r = float(rng.uniform(0.95, 1.1))
        # within reach, and for the directional relations with room around it (not against an edge);
        # "behind" puts the target further back, so its reference stays nearer the front
        band = {"on": (-d / 2, d / 5), "in": (-d / 2, d / 5), "behind": (-d / 3, 0.0)}.get(relation, (-d / 5, d / 5))
        near = (fx - REFERENCE_SPAN_M, fx + REFERENCE_SPAN_M)  # grasp and place from one standing spot
        x, y, yaw = placer.place(reference_asset, scale_r, band, x_range=near)
        reference = f"{reference_asset}_0"
        objects.append(asset_object(reference_asset, reference, x, y, top, yaw, scale_r, False))
    while len(objects) - 1 - sum(o["static"] for o in objects[1:]) < count:
        asset = _pick(rng, DISTRACTORS, used)
        scale = float(rng.uniform(0.9, 1.1))
        try:
            x, y, yaw = placer.place(asset, scale)
        except FavorError:
            break  # the top is full: fewer distractors
        objects.append(asset_object(asset, f"{asset}_0", x, y, top, yaw, scale, False))
    if relation == "at":
        region: str | None = str(rng.choice(REGIONS))
        reference = "support"
    else:
        region = None
    human = {"position": [round(float(rng.uniform(-0.15, 0.15)) * w, 3), round(-(d / 2 + AVATAR_GAP_M), 3)],
             "yaw": round(math.pi / 2, 6), "betas": [0.0] * 10}  # fmt: skip
    scene = {"schema": "favor.scene/v1", "name": name, "human": human, "objects": objects}
    Scene.model_validate(scene)
    return ScenePlan(scene, Task(f"{moved}_0", relation, reference, region))


def reaches(scene: Scene, points: list[np.ndarray]) -> bool:
    """Whether one standing spot reaches every point (:func:`~favor.keyframes.standing.ranked_standing_spots`)."""
    from favor.keyframes.standing import ranked_standing_spots

    try:
        ranked_standing_spots(scene, points, "auto")
    except FavorError:
        return False
    return True


def object_centre(plan: ScenePlan, oid: str, position: list[float] | None = None) -> np.ndarray:
    """The centre (metres) of asset object ``oid``'s box, at ``position`` (its origin) when given."""
    obj = next(o for o in plan.scene["objects"] if o["id"] == oid)
    height = SPECS[obj["shape"]["name"]].size[2] * float(obj["shape"]["scale"])
    origin = np.asarray(position if position is not None else obj["position"], dtype=np.float64)
    return origin + np.array([0.0, 0.0, height / 2])


def is_reachable(plan: ScenePlan) -> bool:
    """Whether some standing spot reaches the moved object's centre."""
    return reaches(plan.model, [object_centre(plan, plan.task.object)])
