"""Support surfaces: top heights and footprints in world x, y; shelf tiers and container floors."""

from __future__ import annotations

import numpy as np
import pytest

from favor.geometry.assets import asset_spec, container_floor_z
from favor.geometry.support import horizontal_surfaces, object_extent, object_footprint, top_surfaces
from favor.schemas.scene import Scene

pytestmark = pytest.mark.unit

S = np.sqrt(0.5)
SCENE = Scene.model_validate({
    "schema": "favor.scene/v1",
    "objects": [
        {"id": "table", "category": "table", "static": True, "shape": {"type": "box", "size": [1.4, 0.8, 0.75]},
         "position": [0, 0, 0], "rotation": [S, 0, 0, S]},
        {"id": "shelf", "category": "shelf", "static": True, "shape": {"type": "asset", "name": "shelf"},
         "position": [0.0, 0.2, 0.75]},
        {"id": "basket", "category": "basket", "shape": {"type": "asset", "name": "basket"},
         "position": [0.1, -0.4, 0.75]},
        {"id": "ball", "category": "ball", "shape": {"type": "sphere", "radius": 0.05}, "position": [0, -0.5, 0.75]},
    ],
})  # fmt: skip


def test_table_top_and_turned_footprint():
    table = SCENE.objects[0]
    ext = object_extent(table)
    assert ext.top_z == pytest.approx(0.75) and ext.bottom_z == pytest.approx(0.0)
    np.testing.assert_allclose(object_footprint(table).bounds, [-0.4, -0.7, 0.4, 0.7], atol=1e-9)  # turned 90°
    top = horizontal_surfaces(table)[0]
    assert top.z == pytest.approx(0.75) and top.area == pytest.approx(1.12, rel=1e-6)


def test_shelf_has_three_tiers():
    zs = [s.z for s in horizontal_surfaces(SCENE.objects[1])]
    h = asset_spec("shelf").size[2]
    np.testing.assert_allclose(zs, [0.75 + h, 0.75 + h / 2 + 0.009, 0.75 + 0.018], atol=2e-3)


def test_container_floor_is_a_surface():
    surfaces = horizontal_surfaces(SCENE.objects[2])
    floor = 0.75 + container_floor_z("basket")
    assert any(abs(s.z - floor) < 1e-3 and s.area > 0.04 for s in surfaces)
    assert surfaces[0].z == pytest.approx(0.75 + asset_spec("basket").size[2], abs=1e-3)  # the rim
    assert surfaces[0].polygon.contains(surfaces[0].polygon.centroid) is False  # a ring, not a lid


def test_top_surfaces_cover_every_object_and_static_only():
    tops = top_surfaces(SCENE)
    assert [t.object_id for t in tops] == ["table", "shelf", "basket", "ball"]
    assert tops[3].z == pytest.approx(0.85, abs=1e-3)
    assert [t.object_id for t in top_surfaces(SCENE, static_only=True)] == ["table", "shelf"]
