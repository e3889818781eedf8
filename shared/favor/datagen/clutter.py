"""Clutter enrichment (the paper's "FAVOR Dataset"): small objects in the free space along the avatar's path.

The scene above the support's top is voxelized (:func:`favor.geometry.voxels.voxelize_object` per
object, cells of :data:`CELL_M`, :data:`LAYERS` layers up from the top).  The path is the polyline
from the point of the support's front edge nearest the avatar to the moved object's start and on
to its target; the free cells within :data:`CORRIDOR_M` of it (and at least :data:`CLEAR_M` from
every occupied cell) are the free space.  Cells within :data:`KEEP_OUT_M` of the object's start and
target footprints are left free so that the grasp and the place stay possible.  A random share of
the free space is then populated with small assets whose whole footprint column is free, so the
hand and the carried object have to go around them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import LineString, Point

from favor.datagen.scenes import asset_object, category_of, distinct_names, footprint
from favor.geometry.transforms import T_from_pose
from favor.geometry.voxels import voxelize_object
from favor.schemas.scene import SceneObject

CELL_M = 0.02
LAYERS = 15
"""Voxel layers above the support's top (0.3 m)."""
VOXEL_PITCH_M = 0.01
CORRIDOR_M = 0.14
CLEAR_M = 0.04
KEEP_OUT_M = 0.08
CLUTTER_ASSETS = ("can", "apple", "orange", "sponge", "cup", "jar", "glass", "mouse", "milk_carton", "bottle")


@dataclass(frozen=True)
class ClutterResult:
    """The enriched scene dict and what was done: free cells found, cells filled, ids added."""

    scene: dict
    free_cells: int
    filled_cells: int
    added: list[str] = field(default_factory=list)


def occupancy(scene: dict, support: dict) -> tuple[np.ndarray, np.ndarray]:
    """``(occupied (NX, NY, LAYERS) bool, origin (3,))``: cells over the support's top that some object fills."""
    w, d, top = support["shape"]["size"]
    nx, ny = math.ceil(w / CELL_M), math.ceil(d / CELL_M)
    origin = np.array([support["position"][0] - w / 2, support["position"][1] - d / 2, top])
    occ = np.zeros((nx, ny, LAYERS), dtype=bool)
    for obj in scene["objects"]:
        if obj["id"] == support["id"]:
            continue
        model = SceneObject.model_validate(obj)
        vox = voxelize_object(model, pitch=VOXEL_PITCH_M)
        pts = vox.world_centres(T_from_pose(obj["position"], obj["rotation"]))
        idx = np.floor((np.asarray(pts) - origin) / CELL_M).astype(int)
        ok = (idx >= 0).all(axis=1) & (idx < [nx, ny, LAYERS]).all(axis=1)
        occ[idx[ok, 0], idx[ok, 1], idx[ok, 2]] = True
    return occ, origin


def _dilate(mask: np.ndarray, cells: int) -> np.ndarray:
    """2D dilation of a ``(NX, NY)`` mask by a square of ``2 cells + 1``."""
    out = mask.copy()
    for dx in range(-cells, cells + 1):
        for dy in range(-cells, cells + 1):
            out |= np.roll(np.roll(mask, dx, axis=0), dy, axis=1)
    return out


def free_path_cells(
    scene: dict, start_xy: np.ndarray, target_xy: np.ndarray, keep_out: list, support_id: str = "support"
) -> tuple[np.ndarray, np.ndarray]:
    """``(free (NX, NY) bool, origin (3,))``: free columns along the avatar's path (see the module docstring)."""
    support = next(o for o in scene["objects"] if o["id"] == support_id)
    occ, origin = occupancy(scene, support)
    column: np.ndarray = np.asarray(occ.any(axis=2))
    blocked = _dilate(column, math.ceil(CLEAR_M / CELL_M))
    nx, ny = column.shape
    xs = origin[0] + (np.arange(nx) + 0.5) * CELL_M
    ys = origin[1] + (np.arange(ny) + 0.5) * CELL_M
    human = scene.get("human") or {"position": [0.0, origin[1] - 0.5]}
    hx, hy = human["position"]
    edge = (float(np.clip(hx, xs[0], xs[-1])), float(np.clip(hy, ys[0], ys[-1])))
    path = LineString([edge, tuple(start_xy), tuple(target_xy)])
    near = np.zeros_like(column)
    for i, x in enumerate(xs):
        for j, y in enumerate(ys):
            p = Point(float(x), float(y))
            near[i, j] = path.distance(p) <= CORRIDOR_M and all(k.distance(p) > KEEP_OUT_M for k in keep_out)
    return near & ~blocked, origin


def enrich(
    scene: dict,
    moved: str,
    target_xy: list[float],
    rng: np.random.Generator,
    *,
    max_objects: int = 3,
    share: float = 0.5,
) -> ClutterResult:
    """Add up to ``max_objects`` small assets in the free space along the path of ``moved`` to ``target_xy``.

    ``share`` bounds the part of the free cells the clutter may cover.  Clutter categories are ones
    the scene does not have yet (an instruction's noun never becomes ambiguous); ids are
    ``clutter_<k>``.  The result is unsettled: settle it before use.
    """
    obj = next(o for o in scene["objects"] if o["id"] == moved)
    asset = obj["shape"]["name"]
    scale = float(obj["shape"].get("scale", 1.0))
    q = obj["rotation"]
    yaw = 2 * math.atan2(q[3], q[0])
    start = np.asarray(obj["position"][:2])
    target = np.asarray(target_xy[:2])
    keep = [
        footprint(asset, scale, float(start[0]), float(start[1]), yaw),
        footprint(asset, scale, float(target[0]), float(target[1]), yaw),
    ]
    free, origin = free_path_cells(scene, start, target, keep)
    total = int(free.sum())
    top = float(origin[2])
    present = {o["shape"]["name"] if o["shape"]["type"] == "asset" else o["category"] for o in scene["objects"]}
    choices = [a for a in distinct_names(CLUTTER_ASSETS, present) if category_of(a) not in present]
    out = {**scene, "objects": list(scene["objects"])}
    added: list[str] = []
    filled = 0
    cells = np.argwhere(free)
    order = rng.permutation(len(cells))
    want = int(rng.integers(1, max_objects + 1))
    for k in order:
        if len(added) >= want or not choices or filled >= share * total:
            break
        a = str(rng.choice(choices))
        s = float(rng.uniform(0.9, 1.1))
        turn = float(rng.uniform(-math.pi, math.pi))
        i, j = cells[k]
        x, y = origin[0] + (i + 0.5) * CELL_M, origin[1] + (j + 0.5) * CELL_M
        fp = footprint(a, s, x, y, turn)
        lo = np.floor((np.asarray(fp.bounds[:2]) - origin[:2]) / CELL_M).astype(int)
        hi = np.floor((np.asarray(fp.bounds[2:]) - origin[:2]) / CELL_M).astype(int)
        if (lo < 0).any() or (hi >= free.shape).any() or not free[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1].all():
            continue
        oid = f"clutter_{len(added)}"
        out["objects"].append(asset_object(a, oid, x, y, top, turn, s, False))
        n = int(free[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1].sum())
        pad = math.ceil(CLEAR_M / CELL_M)
        free[max(lo[0] - pad, 0) : hi[0] + pad + 1, max(lo[1] - pad, 0) : hi[1] + pad + 1] = False
        filled += n
        added.append(oid)
        choices.remove(a)
    return ClutterResult(out, total, filled, added)
