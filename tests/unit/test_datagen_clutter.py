"""Clutter enrichment: voxel occupancy, free space along the path, objects placed there without overlap."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import LineString

from favor.datagen.clutter import CELL_M, CORRIDOR_M, KEEP_OUT_M, enrich, free_path_cells, occupancy
from favor.datagen.scenes import GAP_M, asset_object, footprint
from favor.datagen.settle import settle_scene
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit


def _scene() -> dict:
    support = {"id": "support", "category": "table", "static": True, "shape": {"type": "box", "size": [1.4, 0.8, 0.75]},
               "position": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0]}  # fmt: skip
    objects = [
        support,
        asset_object("mug", "mug_0", -0.35, -0.15, 0.75, 0.0, 1.0, False),
        asset_object("plate", "plate_0", 0.4, 0.2, 0.75, 0.0, 1.0, False),
        asset_object("book", "book_0", 0.0, 0.3, 0.75, 0.0, 1.0, False),
    ]
    return {"schema": "favor.scene/v1", "name": "c", "human": {"position": [0.0, -0.85], "yaw": math.pi / 2},
            "objects": objects}  # fmt: skip


def test_occupancy_marks_the_objects_above_the_top():
    scene = _scene()
    occ, origin = occupancy(scene, scene["objects"][0])
    assert occ.shape == (70, 40, 15) and origin[2] == 0.75
    i, j = int((-0.35 - origin[0]) / CELL_M), int((-0.15 - origin[1]) / CELL_M)
    assert occ[i, j, :4].any() and not occ[i, j, 6:].any()  # a 9.5 cm mug fills the lowest layers only
    assert occ.sum() < 0.05 * occ.size


def test_clutter_lies_on_the_path_and_keeps_start_and_target_free():
    scene = _scene()
    target = [0.3, -0.1]
    hits = 0
    for seed in range(6):
        res = enrich(scene, "mug_0", target, np.random.default_rng(seed), max_objects=3)
        assert res.free_cells > 0 and res.filled_cells <= 0.5 * res.free_cells + 40
        Scene.model_validate(res.scene)
        path = LineString([(0.0, -0.4), (-0.35, -0.15), tuple(target)])
        keep = [footprint("mug", 1.0, -0.35, -0.15, 0.0), footprint("mug", 1.0, *target, 0.0)]
        placed = [o for o in res.scene["objects"] if o["id"].startswith("clutter_")]
        assert [o["id"] for o in placed] == res.added
        others = [o for o in res.scene["objects"][1:]]
        for o in placed:
            q = o["rotation"]
            fp = footprint(o["shape"]["name"], o["shape"]["scale"], *o["position"][:2], 2 * math.atan2(q[3], q[0]))
            assert path.distance(fp.centroid) <= CORRIDOR_M + CELL_M
            assert all(k.distance(fp) > KEEP_OUT_M - 2 * CELL_M for k in keep)
            for other in others:
                if other is o:
                    continue
                oq = other["rotation"]
                ofp = footprint(other["shape"]["name"], other["shape"]["scale"], *other["position"][:2],
                                2 * math.atan2(oq[3], oq[0]))  # fmt: skip
                assert fp.distance(ofp) >= GAP_M - CELL_M, (o["id"], other["id"])
        hits += len(placed)
        settle_scene(res.scene)  # clutter rests
    assert hits >= 6


def test_no_free_space_means_no_clutter():
    scene = _scene()
    free, _ = free_path_cells(scene, np.array([-0.35, -0.15]), np.array([-0.35, -0.15]), [])
    assert free.any()
    crowded = _scene()
    for k, x in enumerate(np.arange(-0.62, 0.63, 0.12)):
        for m, y in enumerate(np.arange(-0.32, 0.33, 0.12)):
            crowded["objects"].append(asset_object("can", f"can_{k}_{m}", float(x), float(y), 0.75, 0.0, 1.0, False))
    res = enrich(crowded, "mug_0", [0.3, -0.1], np.random.default_rng(0))
    assert res.added == []
